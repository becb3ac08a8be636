"""Named linear models (issue 14 item 2): the trim's linearisation as A and B with the names and
units of their states and inputs, checked against the raw Jacobian columns they come from."""
from __future__ import annotations

import numpy as np
import pytest

from models.units import DEG


def test_named_entries_are_the_jacobian_entries(trimmer):
    from envelope.linear import STATES8, LinearModels

    tr = trimmer("rudder-jam:10")
    b = tr.trim_points(np.full(3, 3048.0), np.array([45.0, 55.0, 65.0]), np.zeros(3), np.array([-3, 0, 3]) * DEG)
    X8, G = b.x8.T, b.g.T
    lin = tr.linearise(X8, G, b.h)
    PJ = np.vstack([b.h] + [np.full(3, v) for v in tr._jam])
    A_cols, B_cols = tr.problem.linearise(X8, G, PJ)             # the batched Function: 8 x 8N, 8 x 4N
    assert isinstance(lin, LinearModels) and len(lin) == 3 and lin.states == STATES8
    for k in range(3):
        np.testing.assert_array_equal(lin.A[k], A_cols[:, 8 * k:8 * k + 8])
        np.testing.assert_array_equal(lin.B[k], B_cols[:, 4 * k:4 * k + 4])
    np.testing.assert_array_equal(lin.entry("A", "q", "alpha"), lin.A[:, 4, 1])      # M_alpha
    np.testing.assert_array_equal(lin.entry("B", "q", "elevator"), lin.B[:, 4, 0])   # M_delta_e
    assert lin.state_units[0] == "m/s" and lin.input_units == ("rad", "rad", "rad", "1")
    lost = lin.with_inputs(tr.structure.inputs)                   # the jammed rudder removed
    assert lost.inputs == ("elevator", "aileron", "throttle") and lost.B.shape == (3, 8, 3)
    np.testing.assert_array_equal(lost.entry("B", "p", "aileron"), lin.B[:, 3, 1])
    with pytest.raises(ValueError):                               # negative control: a name it lacks
        lost.entry("B", "r", "rudder")
