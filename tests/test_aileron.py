"""Aileron jams end to end (issue 13 item 3): the shipped aileron estimator is the one a
scenario of that kind gets, it answers the mirror image for a negative jam, and what it calls
inside its envelope the impaired aircraft really trims (the trim is the independent truth)."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import Estimator, EstimatorError, shipped_path
from models.limits import CONTROL_RESERVE

from models.units import DEG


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
    with pytest.raises(EstimatorError, match="shipped: aileron jams at control reserve 0.15"):
        shipped_path(CONTROL_RESERVE, "elevator")
    with pytest.raises(EstimatorError, match="no shipped estimator covers elevator failures"):
        load_estimator(Scenario.load("scenarios/elevator.toml"))         # refused, naming what is shipped


def test_negative_jam_is_the_mirror_image(aileron):
    """The aileron pair jammed at -d (AILR -d, AILL +d) is the mirror image of +d: psidot negated."""
    V, P, ok = aileron.boundary(3000.0, -2 * DEG, 10.0)
    Vm, Pm, okm = aileron.boundary(3000.0, -2 * DEG, -10.0)
    assert bool(ok[0]) and bool(okm[0])
    np.testing.assert_allclose(Vm[0], V[0, ::-1])
    np.testing.assert_allclose(Pm[0], -P[0, ::-1])
    assert not np.allclose(Pm[0], P[0])                   # negative control: the envelope is not symmetric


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


def test_a_one_sided_jam_is_refused_naming_what_is_covered():
    """No shipped estimator learned a one-sided aileron jam: the scenario is refused with the list
    of what is shipped (damage cases are covered now: tests/test_damage.py)."""
    from planner.plan import load_estimator
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    with pytest.raises(EstimatorError, match=r"no shipped estimator covers aileron-left failures.*shipped: "
                                             r"aileron jams at control reserve 0.15"):
        load_estimator(Scenario.from_dict({**MINI, "failure": {"kind": "aileron-left", "degree_deg": 2.0}}))
    load_estimator(Scenario.from_dict({**MINI, "failure": {"kind": "aileron", "degree_deg": 2.0}}))   # control
