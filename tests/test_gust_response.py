"""The closed loop's answer to turbulence (planner.gust_response): the linear covariance and Rice's
crossing rate against analytic truth, the linear prediction against the 6-DoF flight in turbulence,
and the check that refuses at the failure an aircraft that cannot be held in the design turbulence
(NASA's damage case 2, the vertical tail off), with its negative controls."""
from __future__ import annotations

import math

import numpy as np
import pytest

from models.units import DEG


def test_moments_and_crossing_rate_of_a_second_order_system():
    """x'' + 2 zeta w x' + w^2 x = b eta: sigma^2 = b^2 / (4 zeta w^3), sigma_dot^2 = b^2 / (4 zeta w),
    and a level m is crossed upward at (w / 2 pi) exp(-m^2 / 2 sigma^2) (Rice)."""
    from planner.gust_response import crossing_rate, output_moments

    w, zeta, b = 2.0, 0.3, 0.7
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    G = np.array([[0.0], [b]])
    s, sd = output_moments(A, G, np.array([1.0, 0.0]))
    assert s == pytest.approx(b / math.sqrt(4 * zeta * w**3), rel=1e-9)
    assert sd == pytest.approx(b / math.sqrt(4 * zeta * w), rel=1e-9)
    m = 2.5 * s
    assert crossing_rate(s, sd, [m]) == pytest.approx(w / (2 * math.pi) * math.exp(-0.5 * 2.5**2), rel=1e-9)
    assert crossing_rate(s, sd, [m, m]) == pytest.approx(2 * crossing_rate(s, sd, [m]))
    # negative control: the velocity is reached by the noise itself, and has no finite derivative variance
    with pytest.raises(ValueError, match="directly"):
        output_moments(A, G, np.array([0.0, 1.0]))


def _hold(gtm, failure: str, V: float, gamma_deg: float, psidot_degps: float, h: float, duration: float):
    from envelope.trim import Trimmer
    from planner.closedloop import Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, failure, jit=False)
    hold = Hold(V, gamma_deg * DEG, psidot_degps * DEG, duration, 0.0)
    hist = _helix_histories(tr, hold, State(0.0, 0.0, h, 0.0), 0.0, duration, Wind())
    return hold, hist, Schedule.from_histories(tr, hist)


def _response(gtm, failure, V, gamma_deg, psidot_degps, h, level="moderate"):
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Turbulence
    from planner.gust_response import gust_response

    hold, _, sched = _hold(gtm, failure, V, gamma_deg, psidot_degps, h, 60.0)
    return gust_response(ClosedLoop(gtm, failure), sched, hold.u, Turbulence(level))


def test_the_prediction_matches_the_6dof_flight_in_turbulence(gtm):
    """Two methods: the linear prediction of the bank's and alpha's spread, and the nonlinear 6-DoF
    aircraft flying the same hold in moderate Dryden turbulence for 20 minutes (a 10 deg rudder jam,
    the paper's failure, in a level turn: a descent would move the trim and the turbulence with the
    altitude). Measured: 0.606 deg flown against 0.608 predicted, alpha 0.407 against 0.400."""
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Turbulence

    failure, V, h, T = "rudder-jam:10", 60.0, 4000.0, 1260.0
    hold, hist, sched = _hold(gtm, failure, V, 0.0, 0.5, h, T)
    g = _response(gtm, failure, V, 0.0, 0.5, h)
    loop = ClosedLoop(gtm, failure, turbulence=Turbulence("moderate", seed=3))
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    u = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, h, 0.0, x8, u), sched, T, np.random.default_rng(3))
    t = out[out[:, 0] > 60.0, 0]                              # past the start's transient
    late = out[out[:, 0] > 60.0, 1:]
    phi = late[:, 9] - np.interp(t, sched.t, sched.x8[:, 6])  # about the scheduled trim
    alpha = np.arctan2(late[:, 2], late[:, 0]) - np.interp(t, sched.t, sched.x8[:, 1])
    assert g.stationary and g.acceptable
    assert np.std(phi) / DEG == pytest.approx(g.sigma_phi_deg, rel=0.1)
    assert np.std(alpha) / DEG == pytest.approx(g.sigma_alpha_deg, rel=0.1)
    assert g.sigma_phi_deg > 0.3                               # and the flight's spread is not a trivial match
    # negative control: the prediction in light turbulence does not match this flight
    light = _response(gtm, failure, V, 0.0, 0.5, h, level="light")
    assert np.std(phi) / DEG > 1.3 * light.sigma_phi_deg


def test_the_vertical_tail_off_cannot_be_held_in_moderate_turbulence(gtm):
    """NASA's damage case 2 at damage.toml's start (6000 m, 60 m/s): flown from its own hold's trim,
    the 6-DoF aircraft passes 30 deg of bank within seconds in moderate turbulence and holds in
    still air (docs/failures.md). The check says so before any flight; the unimpaired aircraft and
    the rudder jam pass it; with no design turbulence there is nothing to refuse (negative control)."""
    fin_off = _response(gtm, "damage:2", 60.0, -2.0, 1.0, 6000.0)
    assert fin_off.stationary and not fin_off.acceptable
    assert fin_off.sigma_phi_deg > 10.0 and fin_off.probability > 0.99
    assert "bank sigma" in fin_off.reason() and "design_turbulence" in fin_off.reason()
    # what it comes from: the side gusts (an airframe with no fin does not weathercock into them)
    assert fin_off.phi_variance_share[1] > 0.9 and "from the side (v) gusts" in fin_off.reason()
    assert sum(fin_off.phi_variance_share) == pytest.approx(1.0, abs=1e-6)
    for failure in ("none", "rudder-jam:10"):
        g = _response(gtm, failure, 60.0, -2.0, 1.0, 6000.0)
        assert g.acceptable and g.probability < 1e-6 and g.sigma_phi_deg < 3.0
    calm = _response(gtm, "damage:2", 60.0, -2.0, 1.0, 6000.0, level="none")
    assert calm.acceptable and calm.sigma_phi_deg < 1e-9


def test_the_6dof_vertical_tail_off_departs_where_it_is_predicted_to(gtm):
    """The prediction's own check: the fin-less aircraft flown in moderate turbulence from its hold's
    trim passes the bank limit (as the check predicts), and in still air does not."""
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Turbulence

    hold, hist, sched = _hold(gtm, "damage:2", 60.0, -2.0, 1.0, 6000.0, 60.0)
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    u = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]

    def largest_bank_deg(level):
        loop = ClosedLoop(gtm, "damage:2", turbulence=Turbulence(level, seed=0))
        out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 6000.0, 0.0, x8, u), sched, 60.0, np.random.default_rng(0))
        return np.nanmax(np.abs(np.angle(np.exp(1j * out[:, 1 + 9])))) / DEG

    assert largest_bank_deg("moderate") > 30.0
    assert largest_bank_deg("none") < 15.0


def _damage_scenario(case: int, **planner):
    import tomllib
    from pathlib import Path

    from planner.scenario import Scenario

    d = tomllib.loads((Path(__file__).parents[1] / "scenarios" / "damage.toml").read_text())
    d["failure"]["case"] = case
    d["planner"].update(planner)
    return Scenario.from_dict(d)


def test_the_main_job_refuses_the_vertical_tail_off_at_the_failure_and_flies_the_refusal(gtm):
    """damage.toml with case 2: refused at the failure, its cause and its figures in the summary,
    and the minute of the refusal flown in the world's air (still here) recorded."""
    from planner import inflight
    from planner.plan import load_estimator
    from planner.result import NO_SAFE_TRAJECTORY

    sc = _damage_scenario(2)
    res = inflight.fly_from_failure(sc, load_estimator(sc).conservative(), gtm)
    assert res.verdict == NO_SAFE_TRAJECTORY and res.cause == "turbulence"
    assert "moderate turbulence" in res.reason and "bank sigma" in res.reason
    g = res.summary["gust_response"]
    assert g["level"] == "moderate" and not g["acceptable"] and g["sigma_phi_deg"] > 10.0
    assert res.flight.t[-1] >= inflight.REFUSED_FLOWN_S - 1.0 and res.summary["segments"] == 0


@pytest.mark.parametrize("case, planner", [(2, {"design_turbulence": "none"}), (1, {})])
def test_negative_control_the_check_lets_these_through_to_planning(gtm, monkeypatch, case, planner):
    """With no design turbulence the same failure goes on to be planned; so does the rudder off
    (damage case 1, flown safely in the damage campaign) in the default's moderate turbulence. The
    planning itself is stopped at its first call: what is tested is that the check let it through."""
    from planner import inflight
    from planner.plan import load_estimator

    class Planned(Exception):
        pass

    def stop(*a, **k):
        raise Planned

    monkeypatch.setattr(inflight, "rank_runways", stop)
    sc = _damage_scenario(case, **planner)
    with pytest.raises(Planned):
        inflight.fly_from_failure(sc, load_estimator(sc).conservative(), gtm)


def test_design_turbulence_is_validated():
    from planner.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="design_turbulence"):
        _damage_scenario(1, design_turbulence="stormy")


def test_the_check_takes_the_turbulence_of_the_height_above_the_ground(gtm):
    """As the flown loop does (ClosedLoop.height_above_ground): 300 m above a 2700 m plateau is the
    low-altitude model's air (MIL-F-8785C below 1000 ft), not the 3000 m altitude's. Control: the same
    hold over sea-level ground."""
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Turbulence
    from planner.gust_response import gust_response
    from planner.terrain import GaussianTerrain

    hold, _, sched = _hold(gtm, "rudder-jam:10", 60.0, 0.0, 0.5, 3000.0, 60.0)

    def sigma(base_m):
        loop = ClosedLoop(gtm, "rudder-jam:10", terrain=GaussianTerrain((), base=base_m))
        return gust_response(loop, sched, hold.u, Turbulence("moderate")).sigma_phi_deg

    low, high = sigma(2700.0), sigma(0.0)
    assert high == pytest.approx(_response(gtm, "rudder-jam:10", 60.0, 0.0, 0.5, 3000.0).sigma_phi_deg, rel=1e-9)
    assert abs(low - high) > 0.05 * high
