"""The aircraft seam proved with a second, real aircraft: the Stevens & Lewis F-16 trimmed by the
project's own Trimmer against the book's published trims (independent truth).

Stevens, Lewis & Johnson, *Aircraft Control and Simulation*, 3rd ed., Wiley 2016:
- Table 3.6-2: steady wings-level flight at sea level, CG at 0.35 c, over true airspeeds of
  130 .. 800 ft/s: throttle, angle of attack and elevator;
- Table 3.6-3: 502 ft/s at sea level, CG at 0.35, 0.30 and 0.38 c, and a coordinated turn of
  0.3 rad/s (CG 0.30 c).
Two checks per printed trim. (1) The book's figures are a near-root of the project's F-16
equations: rounded as printed they leave at most 1e-3 1/s of residual. (2) The project's root
agrees with every printed figure to one unit in its last digit (the figure's rounding, with
room for the book's own trim, which stops at a small cost rather than a root)."""
from __future__ import annotations

import pytest

from models.units import DEG, FT

# Table 3.6-2 as printed: V [ft/s], throttle, alpha [deg], elevator [deg]
TABLE_3_6_2 = [
    (130, "0.816", "45.6", "20.1"), (140, "0.736", "40.3", "-1.36"), (150, "0.619", "34.6", "0.173"),
    (170, "0.464", "27.2", "0.621"), (200, "0.287", "19.7", "0.723"), (260, "0.148", "11.6", "-0.090"),
    (300, "0.122", "8.49", "-0.591"), (350, "0.107", "5.87", "-0.539"), (400, "0.108", "4.16", "-0.591"),
    (440, "0.113", "3.19", "-0.671"), (500, "0.137", "2.14", "-0.756"), (540, "0.160", "1.63", "-0.798"),
    (600, "0.200", "1.04", "-0.846"), (640, "0.230", "0.742", "-0.871"), (700, "0.282", "0.382", "-0.900"),
    (800, "0.378", "-0.045", "-0.943"),
]


def printed(text: str) -> tuple[float, float]:
    """A printed figure and its tolerance, one unit in its last digit (module docstring)."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return float(text), 10.0 ** -decimals


@pytest.fixture(scope="module")
def trim():
    from envelope.trim import Trimmer
    from models.f16.model import F16

    trimmers = {}

    def trimmer(xcg):
        if xcg not in trimmers:
            trimmers[xcg] = Trimmer(F16(xcg=xcg), "none", jit=False)
        return trimmers[xcg]

    def at(V_ftps, xcg=0.35, psidot=0.0):
        return trimmer(xcg).trim(0.0, V_ftps * FT, 0.0, psidot)
    at.trimmer = trimmer
    return at


@pytest.mark.parametrize("V, throttle, alpha_deg, elevator_deg", TABLE_3_6_2)
def test_level_trims_match_table_3_6_2(trim, V, throttle, alpha_deg, elevator_deg):
    import numpy as np

    r, tr = trim(V), trim.trimmer(0.35)
    assert r.status_name != "not converged" and r.residual < 1e-9
    # (1) the book's point, in the project's equations (unknowns alpha, phi, throttle, surfaces)
    z = np.array([[float(alpha_deg) * DEG], [0.0], [float(throttle)], [float(elevator_deg) * DEG], [0.0], [0.0]])
    (res,) = tr.problem.residual(z, tr._params(np.zeros(1), np.array([V * FT]), np.zeros(1), np.zeros(1)))
    assert np.abs(res).max() < 1e-3
    # (2) the project's root against the book
    for got, text in ((r.throttle, throttle), (r.alpha / DEG, alpha_deg), (r.elevator / DEG, elevator_deg)):
        value, tol = printed(text)
        assert got == pytest.approx(value, abs=tol), text
    assert abs(r.aileron) < 1e-9 and abs(r.rudder) < 1e-9 and abs(r.phi) < 1e-9   # a symmetric aircraft


@pytest.mark.parametrize("xcg, alpha_rad, throttle, elevator_deg", [
    (0.35, 0.03691, 0.1385, -0.7588), (0.30, 0.03936, 0.1485, -1.931), (0.38, 0.03544, 0.1325, -0.05590)])
def test_the_cg_moves_the_trim_as_in_table_3_6_3(trim, xcg, alpha_rad, throttle, elevator_deg):
    r = trim(502, xcg)
    assert r.alpha == pytest.approx(alpha_rad, abs=5e-5)
    assert r.throttle == pytest.approx(throttle, abs=1e-4)
    assert r.elevator / DEG == pytest.approx(elevator_deg, abs=2e-3)


def test_the_coordinated_turn_of_table_3_6_3(trim):
    """0.3 rad/s at 502 ft/s, CG 0.30 c. The book coordinates the turn by its constraint (its
    beta is 4.8e-4 rad); the project's unimpaired trim holds beta = 0, so the surfaces that
    beta moves (aileron, rudder) agree to 0.1 deg, the rest to the printed figures' order."""
    r = trim(502, 0.30, 0.3)
    assert r.residual < 1e-9
    assert r.alpha == pytest.approx(0.2485, abs=1e-3)
    assert r.phi == pytest.approx(1.367, abs=2e-3)
    assert r.theta == pytest.approx(0.05185, abs=5e-4)
    assert (r.p, r.q, r.r) == pytest.approx((-0.01555, 0.2934, 0.06071), abs=5e-4)
    assert r.throttle == pytest.approx(0.8499, abs=5e-3)
    assert r.elevator / DEG == pytest.approx(-6.256, abs=0.05)
    assert r.aileron / DEG == pytest.approx(0.09891, abs=0.1)
    assert r.rudder / DEG == pytest.approx(-0.4218, abs=0.1)


def test_negative_control_a_wrong_cg_or_weight_misses_the_book(trim):
    """The check can fail: the book's 0.35 c trims flown with the CG at 0.30 c miss every elevator,
    and with the 20 500 lbf some listings give (not subroutine F's 20 490.446 lbf) the slow ones."""
    from envelope.trim import Trimmer
    from models.f16.model import F16

    misses = [abs(trim(V, 0.30).elevator / DEG - printed(de)[0]) > printed(de)[1] for V, _, _, de in TABLE_3_6_2]
    assert all(misses)
    heavier = Trimmer(F16(weight_lbf=20500.0), "none", jit=False)
    errors = [abs(heavier.trim(0.0, V * FT, 0.0, 0.0).elevator / DEG - float(de)) for V, _, _, de in TABLE_3_6_2]
    assert max(errors) > 0.1 and errors[0] > printed(TABLE_3_6_2[0][3])[1]


def test_the_model_check_case_of_table_3_5_2():
    """The book's check case of subroutine F (Table 3.5-2; CG 0.40 c): a tumbling state at 500 ft/s,
    10 000 ft, with every table, the inertia coupling and the engine's angular momentum in play.
    Airspeed, flow angles, attitude and position rates agree to 3e-7 relative; the body
    accelerations p', q', r' to 2e-4 (ours 12.62427, 0.9649047, 0.5809157 rad/s^2 against the
    book's 12.62679, 0.9649671, 0.5809759: a moment-coefficient difference of about 1e-5 whose
    source is not identified). The power state of 90 % is reached with the throttle whose
    gearing gives it (the model has no power lag)."""
    import casadi as ca
    import numpy as np

    from models import eom
    from models.f16.model import F16

    x_book = dict(VT=500.0, alpha=0.5, beta=-0.2, phi=-1.0, theta=1.0, psi=-1.0, P=0.7, Q=-0.8, R=0.9, h=10000.0)
    xd_book = np.array([-75.23724, -0.8813491, -0.4759990, 2.505734, 0.3250820, 2.145926,
                        12.62679, 0.9649671, 0.5809759, 342.4439, -266.7707, 248.1241])
    vb = np.array(eom.body_velocity(x_book["VT"] * FT, x_book["alpha"], x_book["beta"])).ravel()
    h = x_book["h"] * FT
    x = np.r_[vb, x_book["P"], x_book["Q"], x_book["R"], 0.0, 0.0, h, x_book["phi"], x_book["theta"], x_book["psi"]]
    throttle_for_90 = (90.0 + 117.38) / 217.38                 # TGEAR^-1(90 %)
    u = np.r_[20 * DEG, -15 * DEG, -20 * DEG, throttle_for_90]
    xd = np.array(F16(xcg=0.4).xdot(x, u)).ravel()
    wind = np.array(ca.evalf(eom.wind_axis_rates(ca.DM(vb), ca.DM(xd[0:3])))).ravel()
    r_nav = eom.R_EARTH_NAV + h                                  # latitude/longitude rates back to ft/s
    got = np.r_[wind[0] / FT, wind[1:3], xd[9:12], xd[3:6], xd[6] * r_nav / FT, xd[7] * r_nav / FT, xd[8] / FT]
    rel = np.abs(got - xd_book) / np.abs(xd_book)
    assert rel[[0, 1, 2, 3, 4, 5, 9, 10, 11]].max() < 3e-7
    assert rel[6:9].max() < 2.5e-4
    # negative control: the engine's angular momentum turned the other way misses q' and r'
    from models.f16 import model as f16model

    orig = f16model.H_ENGINE
    try:
        f16model.H_ENGINE = -orig
        xd_f = np.array(F16(xcg=0.4).xdot(x, u)).ravel()
    finally:
        f16model.H_ENGINE = orig
    assert np.abs(xd_f[4:6] - xd_book[7:9]).max() / np.abs(xd_book[7:9]).max() > 1e-3


@pytest.fixture(scope="module")
def f16_scenario():
    from pathlib import Path

    from planner.plan import load_estimator
    from planner.scenario import Scenario

    sc = Scenario.load(Path(__file__).resolve().parents[1] / "scenarios" / "f16.toml")
    return sc, load_estimator(sc).conservative()


@pytest.mark.slow             # a flight of 60-75 s, with its negative control below (the F-16's trims stay in the default suite)
def test_the_f16_is_flown_from_its_failure_and_judged_by_its_own_limits(f16_scenario):
    """The seam end to end: the F-16's database, its shipped estimator (a 7.5 deg jam it was not
    trained on), the planner in flight and the 6-DoF F-16 from the failure, judged by its own
    limits (alpha 25 deg, bank 60 deg), flown with its own actuators (models.f16.model.ACTUATORS):
    within them all, and within the touchdown box (the clearance: see below).
    Negative control (the slow test below): with no flight margin (0 instead of the scenario's
    0.12) the plan rides on the estimate's eroded edges and the flight exceeds the F-16's alpha and
    bank limits (measured: alpha 28.5 deg, bank 61.8 deg; with the default 0.03, alpha 24.4 deg
    and bank 59.1 deg, just inside; with the normal-shifted boundary of the fifth stop, 0.03
    exceeded them)."""
    from models.f16.model import F16
    from planner.inflight import fly_from_failure

    sc, est = f16_scenario
    res = fly_from_failure(sc, est, F16())
    s = res.summary
    # Measured: flown safely at 640 m (second stop); unsafe at 594 m past a peak's flank (third stop:
    # 40 m of lateral tracking error on the slope, every planned dense point 30 m above the
    # clearance); refused in flight at 873 m (fourth stop, docs/model.md): segment 16 and both
    # recoveries kept the clearance but came 4-5 m inside the 30 m buffer between nodes after their
    # repairs, and so were not flown, the aircraft safe until then (632 m); flown safely at 658 m
    # with the eroded envelope (sixth stop: alpha 16.8 deg, bank 49.4 deg); unsafe by 5.6 m (seventh
    # stop), by 12 m with each solve charged (eighth stop), flown safely at 634 m once the switch state
    # is predicted by the planner's own closed loop (alpha 15.4 deg); refused in flight at 1530 m with
    # the acceleration feedforward (ninth stop: segment 11 and both recoveries locally infeasible, the
    # aircraft 706 m clear until then; either of the two controller changes alone flies it safely at
    # 639-640 m); unsafe at 585 m once a failed planning call's time is flown and a late segment
    # whose re-plan fails is not (ninth stop: the recovery then flew it 25 m under, with up to
    # 295 m of tracking error against the segments' 30 m buffer, which is the GTM's). Tenth stop: the
    # outer loops scaled with the airspeed (the fixed gains' cross-track loop oscillated at 130 m/s),
    # tracking to 47-61 m; the safe tail checked every 2 s; still unsafe at 604 m with the GTM's 30 m
    # buffer, flown safely at 657 m with the F-16's own (tracking_buffer_m = 60). Flown safely, or
    # refused in flight after a safe stretch; anything else (unsafe, a limit, the touchdown) fails.
    if res.verdict == "no safe trajectory":
        assert res.reason.startswith("no safe trajectory: in flight: segment"), res.reason
        assert s["sim_min_clearance_m"] >= 609.6
    else:
        assert res.verdict == "flown safely", res.reason
        assert s["sim_min_clearance_m"] >= 609.6
    if res.verdict != "no safe trajectory":
        assert abs(s["sim_touchdown_error_m"]["along"]) < 150 and abs(s["sim_touchdown_error_m"]["lateral"]) < 50
    assert s["sim_max_alpha_deg"] <= 25.0 and s["sim_max_phi_deg"] <= 60.0


@pytest.mark.slow
def test_without_a_flight_margin_the_f16_exceeds_its_limits(f16_scenario):
    """Negative control of the test above (a second flight, 50 s: in the slow set)."""
    import dataclasses

    from models.f16.model import F16
    from planner.inflight import fly_from_failure

    sc, est = f16_scenario
    tight = dataclasses.replace(sc, options=dataclasses.replace(sc.options, flight_margin=0.0))
    bad = fly_from_failure(tight, est, F16())
    assert bad.verdict == "unsafe" and "limits exceeded" in bad.reason


def test_an_estimator_of_another_aircraft_is_refused(f16_scenario):
    from envelope.estimator import Estimator, EstimatorError, shipped_path
    from planner.plan import check_scenario

    sc, _ = f16_scenario
    with pytest.raises(EstimatorError, match="learned the gtm's envelope, the scenario flies the f16"):
        check_scenario(sc, Estimator.load(shipped_path(0.0)))
    assert Estimator.load(shipped_path(0.0, "rudder", "f16")).aircraft == "f16"
