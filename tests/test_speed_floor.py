"""The stall margin (planner.speed_floor): the trims it admits keep their angle of attack the
margin below the verdict's limit, in a turn as in level flight, and every planning NLP carries
it as a row per node."""
from __future__ import annotations

import numpy as np
import pytest

MARGIN = np.deg2rad(2.0)


@pytest.fixture(scope="module")
def jammed(trimmer):
    from planner.speed_floor import SpeedFloor

    tr = trimmer("rudder-jam:10")
    return tr, SpeedFloor.compute(tr, np.linspace(0.0, 6000.0, 7), (25.0, 80.0), MARGIN)


def _alpha(tr, h, V, psidot) -> float:
    from envelope.trim import CONVERGED

    r = tr.trim(h, V, 0.0, psidot)
    assert r.status == CONVERGED
    return float(r.alpha)


@pytest.mark.parametrize("h, psidot_degps", [(0.0, 0.0), (3000.0, 5.0), (5500.0, 3.0), (1000.0, -6.0)])
def test_the_trim_at_the_floor_has_the_limit_less_the_margin(jammed, h, psidot_degps):
    """Independent truth: the impaired aircraft's own trim at the floor's airspeed, level and in
    turns either way up to 6 deg/s (25 deg of bank at 40 m/s), has alpha = 10.5 - 2 deg to 0.1 deg:
    the lift's scaling with the equivalent airspeed and the turn's load factor holds."""
    tr, floor = jammed
    target = tr.aircraft.trim_limits["alpha"][1] - MARGIN
    pd = np.deg2rad(psidot_degps)
    assert abs(_alpha(tr, h, floor.at(h, pd), pd) - target) < np.deg2rad(0.1)
    assert abs(float(floor.row(h, floor.at(h, pd), pd))) < 1e-9          # the row is 0 on the floor


def test_negative_control_the_level_floor_in_a_turn_eats_the_margin(jammed):
    """The floor that preceded this one: the level-flight airspeed, used in a 6 deg/s turn at 3 km,
    leaves the trim 0.5 deg or more closer to the limit than the margin asks; the row says so."""
    tr, floor = jammed
    target = tr.aircraft.trim_limits["alpha"][1] - MARGIN
    pd = np.deg2rad(6.0)
    level = floor.at(3000.0)
    assert _alpha(tr, 3000.0, level, pd) > target + np.deg2rad(0.5)
    assert float(floor.row(3000.0, level, pd)) < -0.05


def test_the_floor_is_one_equivalent_airspeed_at_every_altitude(jammed):
    """The level trims at the limit less the margin have one equivalent airspeed from sea level to
    6 km (to 0.1 %), so that one number is the floor; its true airspeed grows as 1/sqrt(sigma)."""
    from models.atmosphere import atmosphere

    _, floor = jammed
    assert np.ptp(floor.eas_at) < 1e-3 * floor.eas
    assert floor.at(6000.0) == pytest.approx(floor.eas / float(atmosphere(6000.0).sqrt_sigma))


def test_every_planning_nlp_carries_the_margin_row_by_row(trimmer):
    """A problem with a floor has one stall-margin row per node, equal to SpeedFloor.row at the
    node (control: a node slower than the floor makes its row negative); without a floor, none."""
    import dataclasses

    from envelope.estimator import Estimator
    from planner.collocation import Mesh
    from planner.ocp import OCP, SCALE_T, SCALE_U, SCALE_X
    from planner.plan import problem_for
    from planner.roles import SEGMENT
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    sc = Scenario.from_dict({**MINI, "planner": {**MINI.get("planner", {}), "trim_alpha_margin_deg": 2.0}})
    tr = trimmer(sc.failure_label)
    prob = problem_for(sc, Estimator.load().conservative(), trimmer=tr)[0]
    assert prob.speed_floor is not None and prob.speed_floor.margin == pytest.approx(MARGIN)
    mesh = Mesh.uniform(2, 4)
    n = mesh.n_nodes
    ocp = OCP(prob, mesh, SEGMENT)
    rows = ocp.rows["stall margin"]
    assert rows.stop - rows.start == n and np.all(ocp.lbg[rows] == 0.0) and np.all(np.isinf(ocp.ubg[rows]))
    X = np.tile([0.0, 0.0, 2500.0, 0.0], (n + 1, 1))
    U = np.tile([55.0, -0.05, np.deg2rad(3.0)], (n, 1))
    U[1, 0] = prob.speed_floor.at(2500.0, U[1, 2]) - 1.0                 # one node 1 m/s under the floor
    x = np.r_[(X / SCALE_X).ravel(), (U / SCALE_U).ravel(), 300.0 / SCALE_T]
    g = np.asarray(ocp.solver.get_function("nlp_g")(x, ocp.parameter_vector())).ravel()[rows]
    assert g == pytest.approx([float(prob.speed_floor.row(2500.0, V, p)) for V, _, p in U])
    assert g[1] < 0 < g[0]
    plain = OCP(dataclasses.replace(prob, speed_floor=None), mesh, SEGMENT)
    assert "stall margin" not in plain.rows


def test_the_dense_check_trims_the_plan_against_the_margin(trimmer):
    """The stall margin's second method: the dense check trims the impaired aircraft at every dense
    point and counts those above the limit less the margin (planner.verify). A straight level piece
    at 2500 m flown 2 m/s above the floor passes (its largest trim alpha under 10.5 - 2.5 deg); the
    same piece 1.5 m/s below it is counted at every point (the control); without a margin, not checked."""
    import dataclasses

    from envelope.estimator import Estimator
    from planner.collocation import Mesh
    from planner.ocp import Solution
    from planner.plan import problem_for
    from planner.scenario import Scenario
    from planner.verify import verify
    from tests.test_planner import MINI

    sc = Scenario.from_dict(MINI)                        # the default margin, 2.5 deg
    tr = trimmer(sc.failure_label)
    prob, env, _ = problem_for(sc, Estimator.load().conservative(), trimmer=tr)
    assert prob.speed_floor.margin == pytest.approx(np.deg2rad(2.5))
    floor = prob.speed_floor.at(2500.0)
    mesh = Mesh.uniform(1, 4)

    def piece(V):
        t = (mesh.tau_states + 1) * 50.0
        X = np.column_stack([V * t, np.zeros_like(t), np.full_like(t, 2500.0), np.zeros_like(t)])
        return Solution(mesh, 0.0, 100.0, X, np.tile([V, 0.0, 0.0], (mesh.n_nodes, 1)), 0.0, True, "", 0, 0.0)

    fast, slow = verify(prob, env, [piece(floor + 2.0)], tr), verify(prob, env, [piece(floor - 1.5)], tr)
    assert fast.stall_margin_violations == 0 and fast.max_trim_alpha_deg < 10.5 - 2.5
    assert slow.stall_margin_violations == slow.dense_points and slow.max_trim_alpha_deg > 10.5 - 2.5 + 0.2
    plain = verify(dataclasses.replace(prob, speed_floor=None), env, [piece(floor - 1.5)], tr)
    assert plain.stall_margin_violations is None and plain.max_trim_alpha_deg == pytest.approx(slow.max_trim_alpha_deg)


def test_a_floor_under_the_envelopes_slowest_airspeed_is_found_all_the_same(jammed, monkeypatch):
    """A 10 deg jam's planning envelope starts at 37 m/s, and its 8 deg trim at sea level is at
    33 m/s: the floor from that envelope's airspeed range is the one found from a wide range (to
    0.1 %), at sea level alone too. Controls, seen failing: trims from the envelope's slowest airspeed
    only (V_SLOW = 1) clip the sea-level floor at 37 m/s, 12 % too high at every altitude; with
    higher altitudes beside it, the floor is theirs (the altitudes where the trims cross the target)."""
    import planner.speed_floor as sf

    tr, _ = jammed
    m = np.deg2rad(2.5)
    wide = sf.SpeedFloor.compute(tr, np.linspace(0.0, 6000.0, 7), (25.0, 80.0), m).eas
    for h in (np.linspace(0.0, 6000.0, 7), np.array([0.0])):
        assert sf.SpeedFloor.compute(tr, h, (37.3, 80.0), m).eas == pytest.approx(wide, rel=1e-3)
    monkeypatch.setattr(sf, "V_SLOW", 1.0)
    assert sf.SpeedFloor.compute(tr, np.array([0.0]), (37.3, 80.0), m).eas > 1.1 * wide
    assert sf.SpeedFloor.compute(tr, np.linspace(0.0, 6000.0, 7), (37.3, 80.0), m).eas == pytest.approx(wide, rel=1e-3)
