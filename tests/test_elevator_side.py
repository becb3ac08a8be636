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


def test_the_left_pair_has_its_own_table_and_the_right_is_its_mirror_image():
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    left = load_estimator(Scenario.load("scenarios/elevator-left.toml"))
    assert left.kind == "elevator-left" and left.is_table and not left.mirrors and left.mirror_of is None
    assert left.degree_range == (-20.0, 20.0)
    V, P, ok = left.boundary(3000.0, -2 * DEG, 6.9)
    Vm, Pm, okm = left.boundary(3000.0, -2 * DEG, -6.9)
    assert bool(ok[0]) and bool(okm[0])
    assert not np.allclose(Vm[0], V[0, ::-1], atol=0.5)          # -d answered from its own slices
    right = load_estimator(Scenario.load("scenarios/elevator-right.toml"))
    assert right.kind == "elevator-right" and right.mirror_of == "elevator-left"
    Vr, Pr, _ = right.boundary(3000.0, -2 * DEG, 6.9)
    np.testing.assert_allclose(Vr[0], V[0, ::-1])
    np.testing.assert_allclose(Pr[0], -P[0, ::-1])
    with pytest.raises(EstimatorError, match="does not cover elevator-left failures"):
        right.check_covers("elevator-left", 6.9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_inside_the_table_the_aircraft_trims_with_its_reserve(trimmer, side):
    """At 6.9 deg (between the table's jams), 3500 m and -2.5 deg (between its slices): manoeuvres well
    inside the conservative envelope trim the aircraft with that pair at the jam as reserved-MFE
    members. Negative controls: a manoeuvre far outside does not; the same manoeuvres at a 20 deg TE-up
    jam, where the table has almost no reserved envelope, do not all."""
    from envelope.membership import in_mfe
    from envelope.reserve import keeps_reserve

    est = load_shipped(CONTROL_RESERVE, f"elevator-{side}").conservative()
    h, g = 3500.0, -2.5 * DEG
    bV, bP, ok = est.boundary(h, g, 6.9)
    assert bool(ok[0]) and not est.boundary(h, g, -20.0)[2][0]
    cV, cP = bV[0].mean(), bP[0].mean()
    V, P = cV + 0.6 * (bV[0] - cV)[::8], cP + 0.6 * (bP[0] - cP)[::8]

    def good(failure, V, P):
        tr = trimmer(failure)
        b = tr.trim_points(np.full(V.size, h), V, np.full(V.size, g), P)
        return in_mfe(b.status, b.stable, b.controllable) & keeps_reserve(b.g, tr.structure.free_groups,
                                                                          CONTROL_RESERVE, tr.aircraft.flown_travel)

    inside = good(f"elevator-{side}-jam:6.9", np.r_[V, 95.0], np.r_[P, 15 * DEG])
    assert inside[:-1].all() and not inside[-1]
    assert not good(f"elevator-{side}-jam:-20", V, P).all()
