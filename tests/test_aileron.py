"""Aileron jams end to end (issue 13 item 3): the shipped aileron estimator is the one a
scenario of that kind gets, it answers the mirror image for a negative jam, and what it calls
inside its envelope the impaired aircraft really trims (the trim is the independent truth)."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import Estimator, EstimatorError, shipped_path
from models.limits import CONTROL_RESERVE

from models.units import DEG
from tests.table_checks import assert_mirror_image, assert_one_sided_pair, reserved_members, well_inside


@pytest.fixture(scope="module")
def aileron():
    return Estimator.load(shipped_path(CONTROL_RESERVE, "aileron"))


def test_the_scenario_kind_picks_the_estimator(aileron, tmp_path):
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    assert aileron.kind == "aileron" and aileron.mirrors and aileron.control_reserve == CONTROL_RESERVE
    sc = Scenario.load("scenarios/aileron.toml")
    assert load_estimator(sc).kind == "aileron"
    assert load_estimator(Scenario.load("scenarios/paper.toml")).kind == "rudder"      # control
    with pytest.raises(EstimatorError, match="does not cover aileron failures"):
        Estimator.load(shipped_path(CONTROL_RESERVE)).check_covers("aileron", 10.0)
    with pytest.raises(EstimatorError, match="shipped: .*aileron jams at control reserve 0.15"):
        shipped_path(0.3, "aileron")
    reserve = tmp_path / "reserve.toml"                  # a control reserve no elevator table learned
    reserve.write_text(open("scenarios/elevator.toml").read().replace("[planner]\n",
                                                                      "[planner]\ncontrol_reserve = 0.3\n"))
    with pytest.raises(EstimatorError, match="no shipped estimator covers elevator failures"):
        load_estimator(Scenario.load(reserve))           # refused, naming what is shipped
    assert load_estimator(Scenario.load("scenarios/elevator.toml")).kind == "elevator"      # control


def test_negative_jam_is_the_mirror_image(aileron):
    """The aileron pair jammed at -d (AILR -d, AILL +d) is the mirror image of +d: psidot negated."""
    assert_mirror_image(aileron, 3000.0, -2 * DEG, 10.0)


def test_inside_the_estimate_the_aircraft_trims_with_its_reserve(aileron, trimmer):
    """Points well inside the estimated (conservative) 10-deg envelope at 3000 m trim for the
    aileron-jammed aircraft as MFE members keeping 15 % of every working control's travel; a
    point far outside (fast and in a tight left turn) does not."""
    from envelope.reserve import keeps_reserve
    from envelope.membership import in_mfe

    env = aileron.conservative().envelope(10.0)
    ih, ig = int(np.flatnonzero(env.h == 3000.0)[0]), int(np.argmin(np.abs(env.gamma + 2 * DEG)))
    assert env.exists[ih, ig]
    cV, cP = env.V[ih, ig].mean(), env.psidot[ih, ig].mean()
    V = cV + 0.3 * (env.V[ih, ig] - cV)[::8]
    P = cP + 0.3 * (env.psidot[ih, ig] - cP)[::8]
    assert env.contains(3000.0, V, env.gamma[ig], P).all()
    tr = trimmer("aileron-jam:10")
    b = tr.trim_points(np.full(V.size + 1, 3000.0), np.r_[V, 95.0], np.full(V.size + 1, env.gamma[ig]),
                       np.r_[P, -15 * DEG])
    member = in_mfe(b.status, b.stable, b.controllable)
    kept = keeps_reserve(b.g, tr.structure.free_groups, CONTROL_RESERVE, tr.aircraft.flown_travel)
    assert member[:-1].all() and kept[:-1].all()
    assert not (member[-1] and kept[-1])
    assert np.allclose(np.rad2deg(b.g[:-1, 1]), 10.0)     # the aileron stays at its jam in every trim


def test_a_one_sided_jam_has_its_own_table_and_the_other_side_is_its_mirror_image():
    """The left aileron alone jammed has its own shipped table, of both signs (a one-sided jam is not
    its own mirror image: the mirror of a left jam is a right one). The right aileron alone is
    answered by that mirror: the left table at the same jam, psidot negated."""
    from planner.plan import load_estimator
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    left = load_estimator(Scenario.load("scenarios/aileron-left.toml"))
    right = load_estimator(Scenario.from_dict({**MINI, "failure": {"kind": "aileron-right", "degree_deg": 6.9}}))
    assert left.kind == "aileron-left" and left.degree_range == (-20.0, 20.0) and right.kind == "aileron-right"
    assert load_estimator(Scenario.load("scenarios/aileron-right.toml")).mirror_of == "aileron-left"
    assert_one_sided_pair(left, right, 3000.0, -2 * DEG, 6.9)
    assert_one_sided_pair(left.conservative(), right.conservative(), 3000.0, -2 * DEG, 6.9)
    with pytest.raises(EstimatorError, match="not the mirror image"):
        left.mirror("aileron")
    with pytest.raises(EstimatorError, match="does not cover aileron-left failures"):
        right.check_covers("aileron-left", 6.9)


def test_the_right_aileron_trims_inside_the_mirrored_table(trimmer):
    """The mirror image tested against real trims of the right aileron jammed at 6.9 deg (between
    the table's jams) at 3500 m, -2.5 deg (between its slices): manoeuvres well inside the mirrored
    conservative envelope trim as reserved-MFE members. Negative controls: a manoeuvre far outside
    does not; the same manoeuvres with the right aileron jammed at 18 deg, where the table has no
    reserved envelope, do not. (The one-sided jam's envelope is nearly its own mirror image: at
    6.9 deg the left and right tables differ by 5 of 2210 points of a 1 m/s x 0.25 deg/s grid.)"""
    from envelope.estimator import load_shipped

    right = load_shipped(CONTROL_RESERVE, "aileron-right").conservative()
    h, g = 3500.0, -2.5 * DEG
    assert not right.boundary(h, g, 18.0)[2][0]
    V, P = well_inside(right, h, g, 6.9)
    inside = reserved_members(trimmer, "aileron-right-jam:6.9", h, g, np.r_[V, 95.0], np.r_[P, 15 * DEG])
    assert inside[:-1].all() and not inside[-1]
    assert not reserved_members(trimmer, "aileron-right-jam:18", h, g, V, P).all()


def test_the_planner_takes_the_left_aileron_tables_margin_at_the_jam_it_plans():
    """The left aileron's table is calibrated interval by interval on its midpoints database
    (envelope.slices.margin_by_interval): 0 at 10 deg, where every calibration jam about it is exact to
    0.5 %, and 0.175 from 13.75 to 17.5 deg, where the thrust floor bites. The planner flies the margin of
    the jam it plans (planner.plan.planning_estimator), and of its bounds when told the estimate is
    uncertain; the right aileron, the left's mirror image, the left's at the same jam. Control: without
    the degrees, the estimator erodes by the largest, 0.175, at every jam."""
    from planner.plan import load_estimator, planning_estimator
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    def margin(kind, degree, uncertainty=0.0):
        sc = Scenario.from_dict({**MINI, "failure": {"kind": kind, "degree_deg": degree},
                                 "planner": {**MINI.get("planner", {}), "estimate_uncertainty_deg": uncertainty}})
        return planning_estimator(sc, load_estimator(sc)).margin

    assert margin("aileron-left", 10.0) == 0.0 and margin("aileron-left", -10.0) == 0.0
    assert margin("aileron-left", 15.0) == pytest.approx(0.175) == margin("aileron-right", 15.0)
    assert margin("aileron-left", 12.5, uncertainty=1.5) == pytest.approx(0.175)     # its upper bound's
    sc = Scenario.from_dict({**MINI, "failure": {"kind": "aileron-left", "degree_deg": 10.0}})
    assert load_estimator(sc).conservative().margin == pytest.approx(0.175)         # the control
