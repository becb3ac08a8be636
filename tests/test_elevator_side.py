"""One elevator side jammed (issue 13 item 3: every failure the model has): the left elevator pair
alone jammed, the right still working, has its own shipped slice table of both signs (a one-sided jam
is not its own mirror image), and the right pair alone is answered by its mirror image. What each
table calls inside, the impaired aircraft really trims (the independent truth), the mirror tested
against real trims of the right pair."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import EstimatorError, load_shipped
from models.limits import CONTROL_RESERVE
from models.units import DEG
from tests.table_checks import assert_one_sided_pair, reserved_members, well_inside


def test_the_left_pair_has_its_own_table_and_the_right_is_its_mirror_image():
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    left = load_estimator(Scenario.load("scenarios/elevator-left.toml"))
    right = load_estimator(Scenario.load("scenarios/elevator-right.toml"))
    assert left.kind == "elevator-left" and left.degree_range == (-20.0, 20.0) and right.kind == "elevator-right"
    assert_one_sided_pair(left, right, 3000.0, -2 * DEG, 6.9)
    with pytest.raises(EstimatorError, match="does not cover elevator-left failures"):
        right.check_covers("elevator-left", 6.9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_inside_the_table_the_aircraft_trims_with_its_reserve(trimmer, side):
    """At 6.9 deg (between the table's jams), 3500 m and -2.5 deg (between its slices): manoeuvres well
    inside the conservative envelope trim the aircraft with that pair at the jam as reserved-MFE
    members. Negative controls: a manoeuvre far outside does not; the same manoeuvres at a 20 deg TE-up
    jam, where the table has almost no reserved envelope, do not all."""
    est = load_shipped(CONTROL_RESERVE, f"elevator-{side}").conservative()
    h, g = 3500.0, -2.5 * DEG
    assert not est.boundary(h, g, -20.0)[2][0]
    V, P = well_inside(est, h, g, 6.9)
    inside = reserved_members(trimmer, f"elevator-{side}-jam:6.9", h, g, np.r_[V, 95.0], np.r_[P, 15 * DEG])
    assert inside[:-1].all() and not inside[-1]
    assert not reserved_members(trimmer, f"elevator-{side}-jam:-20", h, g, V, P).all()
