"""Flown as it will be flown (issue 11): the failure transient, the hold, planning latency on
the clock, wind as a moving air mass, Dryden turbulence with its specified intensities."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from planner.disturbances import FT, KT, Turbulence, Wind, dryden_parameters

ROOT = Path(__file__).resolve().parents[1]
from models.units import DEG


def test_flight_starts_at_the_failure_with_the_jam_transient(job_out):
    """t = 0 is the unimpaired trim (rudder near 0); the rudder then runs at its servo rate to
    the jam, reaching 10 deg within a fraction of a second. A flight that started on the plan
    (the old idealised check) would show 10 deg already at t = 0."""
    with h5py.File(job_out / "trajectory.h5") as f:
        t = f["flown/t"][()]
        rudder = f["flown/controls"][()][:, 2]
    assert t[0] == pytest.approx(0.0)
    assert abs(rudder[0]) < 0.5 * DEG
    i = np.searchsorted(t, 0.5)
    assert rudder[i] == pytest.approx(10 * DEG, abs=0.1 * DEG)
    assert np.all(np.diff(rudder[: i + 1]) >= -1e-9)            # monotone run to the jam


def test_a_jam_runs_at_the_rate_of_the_aircrafts_own_servo(gtm):
    """The flown actuators are the aircraft's (models.aircraft.Actuators): a 10 deg rudder jam
    from neutral starts at the rate limit, 300 deg/s on the GTM (SPEC §12), 120 deg/s on the
    F-16 (NASA TP-1538); well inside the limit the servo is first order at its bandwidth.
    Negative control: the F-16's loop does not run at the GTM's rate."""
    import dataclasses

    from models.f16.model import F16
    from planner.closedloop import ClosedLoop

    def jam_rate(aircraft, failure, jam_now):
        loop = ClosedLoop(aircraft, failure)
        st = loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, [60.0, 0.05, 0, 0, 0, 0, 0, 0.05], [0.0, 0, 0, 0.5],
                                jam_now=np.array([jam_now] * loop.nj))
        xd = np.asarray(loop.xdot(st.X, 0.0, np.zeros(loop.xdot.size1_in(2)), np.zeros(4))).ravel()
        return xd[18:18 + loop.nj]

    gtm_rate, f16_rate = jam_rate(gtm, "rudder-jam:10", 0.0), jam_rate(F16(), "rudder-jam:10", 0.0)
    assert np.allclose(gtm_rate, 300 * DEG) and np.allclose(f16_rate, 120 * DEG)
    assert not np.allclose(f16_rate, 300 * DEG)
    near = jam_rate(F16(), "rudder-jam:10", 9.9 * DEG)                 # 0.1 deg off: first order, 20.2 rad/s
    assert np.allclose(near, 20.2 * 0.1 * DEG)
    with pytest.raises(ValueError, match="bandwidth"):
        dataclasses.replace(gtm.actuators, bandwidth={"elevator": 1.0})


def test_the_flight_record_holds_what_the_outer_loops_asked(job_out):
    """trajectory.h5 holds at every flown sample the outer loops' corrections and the bank
    reference the inner loop was given, with units; summary.json's largest bank error is the
    flown bank's largest distance from that reference, read back from the file."""
    s = json.loads((job_out / "summary.json").read_text())
    with h5py.File(job_out / "trajectory.h5") as f:
        n, phi = len(f["flown/t"]), f["flown/phi"][()]
        g = f["flown/outer_loops"]
        assert {k: g[k].attrs["units"] for k in g} == {"d_gamma": "rad", "d_heading": "rad", "d_V": "m s-1",
                                                      "d_phi": "rad", "phi_reference": "rad", "phi_scheduled": "rad"}
        assert all(len(g[k]) == n for k in g)
        err = np.rad2deg(np.abs(np.angle(np.exp(1j * (phi - g["phi_reference"][()])))))
        t_worst = float(f["flown/t"][()][np.nanargmax(err)])
    assert s["sim_max_bank_error_deg"] == pytest.approx(float(np.nanmax(err)), rel=1e-6)
    assert s["sim_max_bank_error_at_s"] == pytest.approx(t_worst)
    assert 0.0 < s["sim_max_bank_error_deg"] < 15.0 and s["sim_bank_correction_clipped_s"] >= 0.0


def test_summary_states_the_air_and_the_clock(job_out):
    s = json.loads((job_out / "summary.json").read_text())
    assert s["failure_time_s"] == 0.0 and s["time_to_first_command_ms"] < 1000.0
    assert s["planning_latency_s"] > 0.0 and s["segment_planning_s"][0] == pytest.approx(s["planning_latency_s"])
    assert s["wind"] == {"speed_mps": 0.0, "from_deg": 0.0, "shear_mps_per_km": 0.0}
    assert s["turbulence"]["level"] == "none" and s["estimate_error_deg"] == 0.0
    assert set(s["sim_min_control_reserve"]) == {"elevator", "aileron", "rudder", "throttle"}
    assert {"sim_touchdown_speed_mps", "sim_touchdown_sink_mps", "sim_touchdown_gamma_deg", "sim_touchdown_bank_deg"} <= set(s)
    ec = s["envelope_constraint"]           # the rudder's slices are star-shaped: the polar form
    assert ec["form"] == "polar" and ec["rows_per_node"] == 1 and 0.0 <= ec["polar_excess"] <= ec["polar_tolerance"]


@pytest.fixture(scope="module")
def hold_flight(gtm):
    """A 10 deg rudder jam holding a steady manoeuvre for 120 s, in calm air and in a wind."""
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hold = Hold(60.0, -2 * DEG, 0.5 * DEG, 120.0, 0.0)
    start = State(0.0, 0.0, 3000.0, 0.0)

    def fly(wind, turbulence=Turbulence()):
        hist = _helix_histories(tr, hold, start, 0.0, 240.0, wind)
        sched = Schedule.from_histories(tr, hist)
        loop = ClosedLoop(gtm, "rudder-jam:10", wind, turbulence)
        x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
        g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
        st = loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, x8, g)
        out = loop.fly(st, sched, 120.0 if turbulence.level == "none" else 240.0, np.random.default_rng(1))
        return out, sched

    return fly


def test_wind_carries_the_aircraft_with_the_air(hold_flight):
    """A steady uniform wind is a moving frame: with the reference drifting with the air as
    the planner's ground-relative kinematics say, the airspeed history is the calm one and the
    ground track is shifted by W t."""
    calm, _ = hold_flight(Wind())
    windy, _ = hold_flight(Wind(10.0, 270.0))                    # from the west: the air moves east
    Vc, Vw = np.linalg.norm(calm[:, 1:4], axis=1), np.linalg.norm(windy[:, 1:4], axis=1)
    assert np.max(np.abs(Vc - Vw)) < 0.3
    shift = windy[-1, 13:15] - calm[-1, 13:15]                    # north, east after 120 s
    assert shift == pytest.approx([0.0, 10.0 * 120.0], abs=5.0)
    assert np.hypot(*(calm[-1, 13:15] - calm[0, 13:15])) > 1000.0   # control: it did fly


def test_dryden_parameters_follow_mil_f_8785c():
    su, sv, sw, Lu, Lv, Lw = dryden_parameters(500 * FT, "moderate")       # low altitude forms
    assert sw == pytest.approx(0.1 * 30 * KT)
    k = 0.177 + 0.000823 * 500
    assert su == pytest.approx(sw / k**0.4) and sv == su
    assert Lw == pytest.approx(500 * FT) and Lu == pytest.approx(500 * FT / k**1.2)
    hi = dryden_parameters(15000 * FT, "severe")                           # medium/high altitude
    assert hi[3:] == pytest.approx((1750 * FT,) * 3) and hi[0] == pytest.approx(22.1 * FT)
    mid = dryden_parameters(1500 * FT, "light")                            # linear between
    lo, up = dryden_parameters(1000 * FT, "light"), dryden_parameters(2000 * FT, "light")
    assert mid[2] == pytest.approx((lo[2] + up[2]) / 2)
    assert dryden_parameters(3000.0, "none")[:3] == (0.0, 0.0, 0.0)
    assert dryden_parameters(3000.0, "light")[0] < dryden_parameters(3000.0, "moderate")[0] \
        < dryden_parameters(3000.0, "severe")[0]


def test_turbulence_has_its_specified_intensity(hold_flight):
    """The longitudinal gust filter state over 240 s of moderate turbulence at 3000 m has the
    specified standard deviation (within the sampling error of ~27 correlation times)."""
    out, _ = hold_flight(Wind(), Turbulence("moderate", 1, "none"))
    from planner.closedloop import N_INT, N_TURB

    ug = out[:, -(N_TURB + N_INT)]                                         # the first Dryden state: u
    su = dryden_parameters(3000.0, "moderate")[0]
    assert np.std(ug) == pytest.approx(su, rel=0.35)
    calm, _ = hold_flight(Wind())
    assert np.all(calm[:, -(N_TURB + N_INT)] == 0.0)                                 # control: no turbulence, no gust


@pytest.mark.parametrize("floor", [1.0, 0.0])
def test_turbulence_near_the_ground_stays_physical(gtm, monkeypatch, floor):
    """3 m above the ground the Froude-scaled Dryden w filter has L_w = 10 ft x 0.055 (its 10 ft
    floor), a 3 ms time constant: under RK4 at 20 ms it blew up, and touchdowns in turbulence
    were judged stalled (alpha 32 deg in the last 0.2 s of a flight that was fine; the windy
    campaign's cases 3, 7 and 10). With the filters' time constants floored at the step the
    aircraft flies on at its trim, its gusts of the specified size. The negative control is the
    floor removed (``floor`` 0): the same flight diverges."""
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    monkeypatch.setattr("planner.closedloop.TAU_MIN_STEPS", floor)
    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hist = _helix_histories(tr, Hold(50.0, 0.0, 0.0, 20.0, 0.0), State(0.0, 0.0, 3.0, 0.0), 0.0, 40.0, Wind())
    loop = ClosedLoop(gtm, "rudder-jam:10", Wind(), Turbulence("moderate", 1))
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    st = loop.trimmed_state(0.0, 0.0, 0.0, 3.0, 0.0, x8, g)
    with np.errstate(all="ignore"):
        out = loop.fly(st, Schedule.from_histories(tr, hist), 10.0, np.random.default_rng(1))
        V = np.linalg.norm(out[:, 1:4], axis=1)
    calm = bool(np.all(np.isfinite(V)) and np.all(np.abs(V - 50.0) < 5.0))
    assert calm == (floor > 0)


def test_turbulence_takes_its_height_above_the_ground(gtm):
    """MIL-F-8785C's low-altitude forms are of the height above ground level: at 3000 m over a
    2900 m plateau the loop's turbulence is that of 100 m (L_w = 100 m, full scale), not of 3000 m.
    Negative control: the loop without terrain takes the altitude."""
    from planner.closedloop import ClosedLoop
    from planner.terrain import GaussianTerrain

    X = np.zeros(40)
    X[8], X[12], X[13] = 3000.0, 100.0, -50.0
    over = ClosedLoop(gtm, "rudder-jam:10", Wind(), Turbulence("moderate", scaling="none"),
                      terrain=GaussianTerrain((), base=2900.0))
    assert over.height_above_ground(X) == pytest.approx(100.0)
    assert over.turbulence.parameters(over.height_above_ground(X), 1.0)[5] == pytest.approx(100.0)
    assert ClosedLoop(gtm, "rudder-jam:10").height_above_ground(X) == 3000.0


def test_dynamic_scaling_of_the_turbulence(gtm):
    """Froude similarity for the 5.5 % model: intensities times sqrt(0.055), lengths times 0.055;
    a full-size aircraft (the F-16) meets the specification's turbulence."""
    from models.f16.model import F16

    assert gtm.dynamic_scale == 0.055
    full = Turbulence("moderate", scaling="none").parameters(3000.0, gtm.dynamic_scale)
    scaled = Turbulence("moderate").parameters(3000.0, gtm.dynamic_scale)
    assert scaled[0] == pytest.approx(full[0] * 0.055**0.5) and scaled[3] == pytest.approx(full[3] * 0.055)
    assert full == dryden_parameters(3000.0, "moderate")
    assert Turbulence("moderate").parameters(3000.0, F16().dynamic_scale) == full


def _first_segment_only(monkeypatch) -> None:
    """End the flight after its first segment (made the last): the tests of the first plan's
    clock judge nothing after it, and the rest of the flight is most of its cost."""
    from dataclasses import replace

    from planner.piecewise import Piecewise

    real_stream = Piecewise.stream

    def stream(self, *a, **k):
        yield replace(next(real_stream(self, *a, **k)), final=True)

    monkeypatch.setattr(Piecewise, "stream", stream)


def test_planning_latency_is_flown(gtm, monkeypatch):
    """A planner slower than the hold's horizon makes the aircraft hold longer: the first
    segment begins later and from further along, counted as a replan. The lead before the first
    plan is made to expect one solve (FIRST_PLAN_SOLVES = 1), where the plan takes two or more."""
    from envelope.estimator import Estimator
    import planner.inflight as inflight

    from planner.scenario import Scenario
    from tests.test_planner import MINI

    monkeypatch.setattr(inflight, "FIRST_PLAN_SOLVES", 1)
    _first_segment_only(monkeypatch)
    # the small world of tests/test_planner.py (15 s here; paper.toml took 250 s for the same checks)
    d = {**MINI, "flight": {"planning_latency_s": 12.0, "hold_s": 5.0}}
    res = inflight.fly_from_failure(Scenario.from_dict(d), Estimator.load().conservative(), gtm)
    assert res.summary["replans"] >= 1
    # each NLP a planning call solves is charged 12 s: the first plan solves the guide and the first
    # segment at least (negative control: the former charge, 12 s a call, is too small)
    lead, first = 12.0 + inflight.FIXED_FIRST_COMMAND_S, inflight.FIXED_FIRST_COMMAND_S
    charge = res.summary["planning_latency_s"]
    solves = charge / 12.0
    assert solves >= 2 and solves == pytest.approx(round(solves), abs=1e-9)
    # the first command (charged a fixed 0.5 s in a fixed-latency run, so that its clock repeats:
    # not its measured time) and the first try are ready after its switch at 12.5 s; each later try
    # plans from as far along as the last took, plus 12 s; the clock advances by whole solves
    def whole(x):
        return x / 12.0 == pytest.approx(round(x / 12.0), abs=1e-9)

    ready, start = res.summary["time_to_first_segment_s"], res.segments[0].start_s
    assert ready - first >= 2 * 24.0 and whole(ready - first)      # two tries at least, of two solves each
    assert res.summary["time_to_first_command_ms"] / 1e3 < first
    assert lead < start and ready <= start and whole(start - lead)
    # the second try plans from 24.5 + 24 + 12 = 60.5 s, past the 60 s for which the hold was checked
    # terrain-clear (max(SAFE_TAIL_S, 4 leads)): a hold is chosen anew from where the aircraft is
    assert res.summary["rechecked_holds"] >= 1


def test_negative_control_a_hold_checked_long_enough_is_kept(gtm, monkeypatch):
    """The same late first plan with the hold checked terrain-clear for 200 s: it is not chosen anew."""
    from envelope.estimator import Estimator
    import planner.inflight as inflight
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    monkeypatch.setattr(inflight, "FIRST_PLAN_SOLVES", 1)
    monkeypatch.setattr(inflight, "SAFE_TAIL_S", 200.0)
    _first_segment_only(monkeypatch)
    d = {**MINI, "flight": {"planning_latency_s": 12.0, "hold_s": 5.0}}
    res = inflight.fly_from_failure(Scenario.from_dict(d), Estimator.load().conservative(), gtm)
    assert res.summary["replans"] >= 1 and res.summary["rechecked_holds"] == 0


@pytest.fixture(scope="module")
def job_out(paper_job):
    p, out = paper_job
    assert p.returncode in (0, 3), p.stderr[-2000:]
    return out


def test_flight_ends_where_it_meets_the_ground(gtm):
    """A flight that descends into the terrain 10 km short of the runway ends there (and is
    judged as hitting the terrain), instead of integrating on below the ground."""
    from planner.simulate import assess, flight_from_samples
    from planner.terrain import Clearance, GaussianTerrain

    k = 200
    S = np.zeros((k, 1 + 26))
    S[:, 0] = np.arange(k) * 1.0
    S[:, 1] = 50.0                                  # u
    S[:, 1 + 12] = 50.0 * S[:, 0] - 20000.0        # north, 20 km short of the runway at 0
    S[:, 1 + 8] = 300.0 - 2.0 * S[:, 0]            # h, through the 100 m plain at t = 100 s
    ter = GaussianTerrain((), base=100.0)
    fl = flight_from_samples(S, None, (0.0, 0.0, 0.0), None, ter)
    assert fl.t[-1] == pytest.approx(101.0) and fl.h[-1] < 100.0 - 1.0
    assert "terrain" in assess(fl, ter, Clearance(0.0, (0.0, 0.0), 1000.0), gtm)["verdict"]
    whole = flight_from_samples(S, None, (0.0, 0.0, 0.0), None, None)          # control: no terrain given
    assert whole.t[-1] == pytest.approx(k - 1.0)


def test_an_unsafe_verdict_names_the_first_thing_that_went_wrong_and_when(gtm):
    """A departure (bank past the limit at 50 s) that ends in a diverged integration (airspeed past
    the speed of sound at 60 s, positions absurd) is reported as the departure, when it began,
    then the divergence; no figure is taken from the diverged part. The negative control is a
    flight that first flies too low: its verdict begins with the clearance."""
    from planner.simulate import Flight, assess
    from planner.terrain import Clearance, GaussianTerrain

    t = np.arange(0.0, 80.0, 0.5)
    n = len(t)
    phi = np.where(t >= 50.0, np.deg2rad(40.0 + (t - 50.0) * 10), 0.0)
    V = np.where(t >= 60.0, 1e6, 50.0)
    h = np.where(t >= 60.0, -1e20, 3000.0 - 10 * t)
    fl = Flight(t=t, x=50.0 * t, y=np.zeros(n), h=h, V=V, alpha=np.full(n, 0.05), beta=np.zeros(n), phi=phi,
                theta=np.zeros(n), psi=np.zeros(n), controls=np.tile([0.0, 0.0, 0.0, 0.5], (n, 1)),
                tracking_error=np.where(t >= 60.0, 1e25, 10.0), sim_s=0.0)
    ter, cl = GaussianTerrain((), base=0.0), Clearance(600.0, (1e6, 0.0), 1000.0)
    a = assess(fl, ter, cl, gtm)
    assert a["verdict"].startswith("limits exceeded: |phi| > 30 deg from t = 50.0 s")
    assert a["verdict"].endswith("then the simulation diverged at t = 60.0 s (loss of control)")
    assert a["sim_diverged_at_s"] == 60.0 and a["sim_max_tracking_error_m"] == 10.0
    assert a["sim_min_clearance_m"] == pytest.approx(3000.0 - 10 * 59.5)          # before the divergence
    low = Flight(**{**fl.__dict__, "h": np.where(t >= 20.0, 500.0, h)})             # control: too low first
    assert assess(low, ter, cl, gtm)["verdict"].startswith("terrain clearance flown 500 m < 600.0 m")


def test_a_refusal_after_the_aircraft_flew_unsafely_is_unsafe():
    """An in-flight refusal is an honest answer only if the flight had been safe until then: a
    flight that went below its clearance at 1293 s and was refused at 1303 s is unsafe (the windy
    campaign's case 1). Controls: refused before anything went wrong stays a refusal; no refusal
    and nothing wrong is flown safely."""
    from planner.inflight import verdict_of
    from planner.result import FLOWN_SAFELY, NO_SAFE_TRAJECTORY, UNSAFE

    low = {"verdict": "terrain clearance flown 582 m < 609.6 m outside the approach zone (below it from t = "
                      "1293.5 s)", "sim_first_event_s": 1293.5}
    klass, why = verdict_of(NO_SAFE_TRAJECTORY, "no safe trajectory: in flight, segment 30", low, 1303.0, str)
    assert klass == UNSAFE and why.startswith("terrain clearance") and why.endswith("segment 30")
    assert verdict_of(NO_SAFE_TRAJECTORY, "refused", low, 1200.0, str) == (NO_SAFE_TRAJECTORY, "refused")
    fine = {"verdict": "flyable", "sim_first_event_s": None}
    assert verdict_of(None, None, fine, 2000.0, lambda: "margins") == (FLOWN_SAFELY, "margins")
    assert verdict_of(None, None, low, 2000.0, str) == (UNSAFE, low["verdict"])


def _second_segment_fails(monkeypatch) -> dict:
    """Make the second segment of a flight fail, and every hold after the first be refused; with
    ``calls["fail_again"]`` the recovery's own plans fail too, else the flight ends after the
    recovery's first segment (made the last: nothing later is judged). Returns the call counts."""
    from dataclasses import replace

    import planner.inflight as inflight
    from planner.hold import NoHold
    from planner.piecewise import Piecewise
    from planner.refusal import NoSafeTrajectory

    real_stream, real_hold = Piecewise.stream, inflight.choose_hold
    calls = {"stream": 0, "hold": 0, "fail_again": False}

    def stream(self, *a, **k):
        calls["stream"] += 1
        gen = real_stream(self, *a, **k)
        if calls["stream"] > 1 and not calls["fail_again"]:          # the recovery's stream: the real one
            return (replace(x, final=True) for x in [next(gen)])

        def flaky(first: bool):
            if first:
                yield next(gen)
                raise NoSafeTrajectory("segment 2 failed (made to fail by the test)")
            raise NoSafeTrajectory("the recovery's plan failed (made to fail by the test)")
            yield
        return flaky(calls["stream"] == 1)

    def hold(*a, **k):
        calls["hold"] += 1
        if calls["hold"] > 1:
            raise NoHold("refused by the test")
        return real_hold(*a, **k)

    monkeypatch.setattr(Piecewise, "stream", stream)
    monkeypatch.setattr(inflight, "choose_hold", hold)
    return calls


def test_a_failed_segment_with_no_hold_to_recover_in_is_planned_from_along_the_current_plan(gtm, monkeypatch):
    """Low near the terrain no steady manoeuvre may be safe to hold for a minute (the windy
    campaign's case 1 at 985 m): a segment that fails there is re-planned from along the plan
    being flown (its steady tail beyond, checked terrain-clear for a minute past its end),
    instead of giving up. The second segment of this flight is made to fail and every hold after
    the first is refused: the flight recovers once, with no escape flown, and flies the recovery's
    plan. Negative control: with the recovery's own plans failing too, it is refused, naming
    what it tried."""
    import planner.inflight as inflight
    from envelope.estimator import Estimator
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    calls = _second_segment_fails(monkeypatch)
    sc = Scenario.from_dict({**MINI, "flight": {"planning_latency_s": 1.0}})
    est = Estimator.load().conservative()
    res = inflight.fly_from_failure(sc, est, gtm)
    assert res.summary["recoveries"] == 1 and calls["hold"] == 2 and calls["stream"] == 2
    assert res.verdict != "no safe trajectory", res.reason
    assert max(res.summary["segment_prediction_error_m"][1:]) < 20.0   # planned from along the plan flown
    assert res.summary["escapes"] == []                  # the plan's checked tail covered the recovery
    calls.update(stream=0, hold=0, fail_again=True)
    bad = inflight.fly_from_failure(sc, est, gtm)
    assert bad.verdict == "no safe trajectory" and "no hold to recover in: refused by the test" in bad.reason
    assert bad.cause == "in-flight"
    assert "recovery 2: the recovery's plan failed" in bad.reason
    # the stream's refusal names its segment once, by its index in the flight (not "in flight,
    # segment 1: segment 2 failed", two counts that disagreed after a recovery)
    assert "in flight: segment 2 failed (made to fail by the test)" in bad.reason
    assert "the escape flown from" not in bad.reason      # its plan checked up to the recovery's start


def test_past_the_checked_tail_a_recovery_with_no_hold_flies_the_escape(gtm, monkeypatch):
    """A recovery with no hold flies on along its plan only while the plan is checked
    terrain-clear up to where the recovery's plan starts; past that, the escape
    (planner.hold.escape_hold): the steady manoeuvre, climbs included, that keeps the aircraft
    highest above the terrain. Here the plans' checked tail is made to end at their end
    (SAFE_TAIL_S = 0: the recovery's plan would start past it), in the refused flight of the test
    above: its recovery flies the escape, recorded with its least margin and named in the reason,
    and the minute the refusal is flown on is an escape too, the last command. Negative controls:
    the same flights with the tail checked fly none (the test above); a refusal where a spiral
    checked all the way down begins flies none (tests/test_deadlines.py). A plan made from a hold
    flown in recovery is what the late-segment test below flies."""
    import planner.inflight as inflight
    from envelope.estimator import Estimator
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    calls = _second_segment_fails(monkeypatch)
    calls["fail_again"] = True
    monkeypatch.setattr(inflight, "SAFE_TAIL_S", 0.0)
    sc = Scenario.from_dict({**MINI, "flight": {"planning_latency_s": 1.0}})
    bad = inflight.fly_from_failure(sc, Estimator.load().conservative(), gtm)
    assert bad.verdict == "no safe trajectory" and "the escape flown from" in bad.reason, bad.reason
    escapes = bad.summary["escapes"]
    assert escapes and escapes[0]["least_margin_m"] >= 0.0   # high over the mini world: it keeps the clearance
    last = escapes[-1]
    assert bad.histories.V[-1] == pytest.approx(last["V_mps"])
    assert np.rad2deg(bad.histories.psidot[-1]) == pytest.approx(last["psidot_degps"])


def test_a_replan_between_nodes_starts_from_the_manoeuvre_flown_then():
    """An early replan starts between two nodes of the plan being flown. The controller flies the
    two nodes' manoeuvres interpolated in time (planner.closedloop.Schedule), so the prediction
    carries that manoeuvre to the next plan. Negative control: the next node's manoeuvre, which
    the prediction took before, is 15 m/s away a quarter of the way into this interval (the 0-deg
    jam of the sweep began a segment at 51 m/s while flying 39 and flew 60 m low after it)."""
    from types import SimpleNamespace

    from planner.closedloop import FlownState
    from planner.inflight import _predicted

    full = SimpleNamespace(t=np.array([0.0, 20.0, 40.0]), V=np.array([40.0, 60.0, 60.0]),
                           gamma=np.array([0.0, -4.0, -4.0]) * DEG, psidot=np.array([0.0, 2.0, 2.0]) * DEG,
                           psi=np.zeros(3))
    sched = SimpleNamespace(position=lambda t: np.zeros((np.size(t), 3)))
    X = np.zeros(22)
    X[0] = 40.0                                        # body-axis u: flying north, wings level
    state = FlownState(0.0, X)
    V, gamma, psidot = _predicted(state, sched, full, 5.0)[4:7]
    assert V == pytest.approx(45.0) and gamma == pytest.approx(-1 * DEG) and psidot == pytest.approx(0.5 * DEG)
    assert abs(V - full.V[1]) > 10.0                   # the next node's manoeuvre is not the one flown
    assert _predicted(state, sched, full, 20.0)[4] == pytest.approx(60.0)   # at a node, its own
    assert _predicted(state, sched, full, 90.0)[4] == pytest.approx(60.0)   # beyond the end, the last


def test_a_spiral_down_keeps_near_the_airspeed_flown():
    """paper.toml's envelope at 4000 m: the descent hold flown from 50 m/s and the one flown from
    78 m/s each stay within 10 m/s of it, as steep as the envelope allows there. Negative control:
    the two differ (the choice ignoring the airspeed flown was one manoeuvre for both, and going
    from one spiral to the next slowed 25 m/s at once, alpha 11.5 deg past its 10.5 deg limit)."""
    from planner.hold import descent_hold
    from planner.ocp import State
    from planner.plan import envelope_for, load_estimator
    from planner.scenario import Scenario

    sc = Scenario.load(ROOT / "scenarios" / "paper.toml")
    env = envelope_for(sc, load_estimator(sc).conservative())
    start = State(sc.start.x, sc.start.y, 4000.0, sc.start.psi)
    slow, fast = (descent_hold(env, sc.terrain, sc.clearance, start, 1000.0, V0, sc.wind) for V0 in (50.0, 78.0))
    assert abs(slow.V - 50.0) <= 10.0 and abs(fast.V - 78.0) <= 10.0
    assert fast.V - slow.V > 10.0
    assert slow.gamma < 0 and fast.gamma < 0


def _joins(job_out):
    """The commanded histories of a flight and, for every segment after the first, the index of
    its first node (at its start, ``segment_start_s``)."""
    with h5py.File(job_out / "trajectory.h5") as f:
        p = {k: f[f"planned/{k}"][()] for k in ("t", "V", "gamma", "psidot")}
    starts = json.loads((job_out / "summary.json").read_text())["segment_start_s"][1:]
    idx = np.searchsorted(p["t"], np.asarray(starts) + 1e-6) - 1     # the last node at the start: the new piece's
    assert np.allclose(p["t"][idx], starts, atol=1e-6)             # each piece begins with a node at its start
    return p, idx


def test_the_commanded_manoeuvre_is_continuous_at_every_switch(job_out):
    """Where a piece takes over, the manoeuvre it commands first is the one commanded there before
    (planner.inflight._continuous), so the transition check finds no step to a roll rate the aircraft
    lacks: what it still flags are bank reversals (swaps), none a roll-rate excess. The record holds
    the previous piece's command at each switch beside the new piece's first (planner.inflight._join)."""
    p, starts = _joins(job_out)
    assert len(starts) >= 5
    for i in starts:
        assert p["t"][i - 1] == pytest.approx(p["t"][i], abs=1e-6)      # the step, if any, at one time
        assert abs(p["V"][i] - p["V"][i - 1]) < 0.05
        assert abs(p["psidot"][i] - p["psidot"][i - 1]) < 0.01 * DEG
    s = json.loads((job_out / "summary.json").read_text())
    assert s["commanded_worst_roll_rate_ratio"] < 1.0
    assert s["commanded_transition_violations"] == s["commanded_bank_swaps"]


@pytest.mark.slow
def test_negative_control_without_continuity_the_switches_are_steps(tmp_path, monkeypatch):
    """The same flight with each piece's own first manoeuvre commanded at its switch: steps of the
    turn rate at the switches, which the transition check sees. Judged as rolls in STEP_S (0.1 s),
    they need 0.47 of the roll rate the aircraft sustains, against 0.06 in the continuous flight
    (measured; judged over the 2-20 ms between a piece's last node and the next one's first, as
    before STEP_S, they read as hundreds of times what it has)."""
    import planner.inflight as inflight
    from pipelines import emergency

    monkeypatch.setattr(inflight, "_continuous", lambda U, flying, t: U)
    out = tmp_path / "out"
    assert emergency.main(["--scenario", str(ROOT / "scenarios" / "paper.toml"), "--out", str(out)]) in (0, 3)
    p, starts = _joins(out)
    steps = [abs(p["psidot"][i] - p["psidot"][i - 1]) for i in starts]
    assert max(steps) > 0.3 * DEG
    assert json.loads((out / "summary.json").read_text())["commanded_worst_roll_rate_ratio"] > 0.2


def test_the_switch_state_is_predicted_by_the_planners_own_closed_loop(job_out):
    """In still air, with the failure the planner plans for, the planner's closed loop flown to the
    switch (planner.inflight._predicted) is where the aircraft is: every segment after the first
    (which starts from the hold) begins within a metre of its predicted start. The negative control
    (slow, below) carries the flown error along the plan instead."""
    s = json.loads((job_out / "summary.json").read_text())
    assert len(s["segment_prediction_error_m"]) >= 5
    assert max(s["segment_prediction_error_m"][1:]) < 1.0


@pytest.mark.slow
def test_negative_control_the_error_carried_along_the_plan_mispredicts(monkeypatch):
    """The F-16 flight (tests/test_f16.py) with the former prediction, the flown error from the plan
    kept as it is: its early replans start from states predicted 200 m wrong (measured), and it was
    unsafe by 12 m; with the closed loop it is flown safely."""
    from models.f16.model import F16
    import planner.inflight as inflight
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    carried = inflight._predicted
    monkeypatch.setattr(inflight, "_predicted", lambda state, sched, full, t, predictor=None:
                        carried(state, sched, full, t))
    sc = Scenario.load(ROOT / "scenarios" / "f16.toml")
    res = inflight.fly_from_failure(sc, load_estimator(sc).conservative(), F16())
    assert max(res.summary["segment_prediction_error_m"][1:]) > 50.0


def test_a_late_segment_is_flown_from_the_point_of_its_plan_the_aircraft_has_reached(gtm, monkeypatch):
    """A segment flown late (here its plan is made to take 8 solves more, 8 s at 1 s a solve, and
    no late re-plan is allowed) is flown on the clock it was planned on
    (planner.inflight.plan_clock): it starts at the point of its plan the aircraft has reached
    meanwhile, within 60 m of it (measured: 36 m, 9 s late), its lateness is recorded on it, and
    the flight tracks its plans within 100 m (59 m). The flight ends after the segment that
    follows (made the last), as nothing later is judged. A segment ready after its whole span is a
    failed one (refused here, with no recovery allowed). Negative control: begun at its own start, its
    clock shifted by its lateness (damage case 6: 9 s late, 310 m behind), the plan starts over
    300 m from the aircraft (406 m)."""
    from dataclasses import replace

    import planner.inflight as inflight
    import planner.ocp as ocp
    from envelope.estimator import Estimator
    from planner.piecewise import Piecewise
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    real_stream = Piecewise.stream

    def stream(self, *a, **k):
        gen = real_stream(self, *a, **k)

        def proxy():
            x, sent = next(gen), 0
            while True:
                msg = yield x
                sent += 1
                try:
                    x = gen.send(msg)
                except StopIteration:
                    return
                if sent == 1:
                    ocp._this_thread().solves += extra[0]   # segment 1 took this many solves more than it did
                if sent == 2:                            # the flight ends after the segment that follows
                    x = replace(x, final=True)
        return proxy()

    extra = [8]
    monkeypatch.setattr(Piecewise, "stream", stream)
    monkeypatch.setattr(inflight, "MAX_LATE_REPLANS", 0)
    sc = Scenario.from_dict({**MINI, "flight": {"planning_latency_s": 1.0}})
    est = Estimator.load().conservative()
    res = inflight.fly_from_failure(sc, est, gtm)
    s = res.summary
    assert s["segments"] == 3 and s["segment_late_s"][1] > 7.0 and s["segment_late_s"][::2] == [0.0, 0.0], \
        s["segment_late_s"]
    assert s["segment_prediction_error_m"][1] < 60.0, s["segment_prediction_error_m"]
    assert res.verdict != "no safe trajectory", res.reason
    assert float(np.nanmax(res.flight.tracking_error)) < 100.0          # measured: 59 m
    # ready after its whole span, nothing of it is left to fly: a failed segment (no recovery here)
    extra[0] = 200
    monkeypatch.setattr(inflight, "MAX_RECOVERIES", 0)
    past = inflight.fly_from_failure(sc, est, gtm)
    assert past.verdict == "no safe trajectory" and "in flight, segment 1: ready" in past.reason \
        and "s late, past its end" in past.reason, past.reason
    assert past.cause == "in-flight"
    monkeypatch.setattr(inflight, "MAX_RECOVERIES", 2)
    extra[0] = 8
    # the control is flown up to segment 1's start, which is all it needs
    monkeypatch.setattr(inflight, "plan_clock", lambda t_switch, late: t_switch)
    real_segment, shifted = inflight.FlownSegment, []

    class Seen(Exception):
        pass

    def record(*a):
        fs = real_segment(*a)
        if fs.index == 1:
            shifted.append(fs.prediction_error_m)
            raise Seen
        return fs

    monkeypatch.setattr(inflight, "FlownSegment", record)
    with pytest.raises(Seen):
        inflight.fly_from_failure(sc, est, gtm)
    assert shifted[0] > 300.0, shifted                                   # measured: 406 m


def test_a_late_segment_whose_replan_fails_is_never_flown(gtm, monkeypatch):
    """A segment ready late is planned again from further along; should that fail, the late
    segment starts behind the aircraft, and is not flown: the flight recovers from where it is.
    (Flown, it was: case 23 of the windy campaign flew one 27 s late, 1229 m from where the
    aircraft was.) Here the second segment is made late and its re-plan made to fail; the flight
    ends after the recovery's first segment (made the last). Negative control: with no recovery
    left, the flight is refused, naming the late segment, instead of flying it."""
    from dataclasses import replace

    import planner.inflight as inflight
    from envelope.estimator import Estimator
    from planner.piecewise import Again, Piecewise
    from planner.refusal import NoSafeTrajectory
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    real_stream = Piecewise.stream
    calls = {"stream": 0}

    def stream(self, *a, **k):
        calls["stream"] += 1
        gen = real_stream(self, *a, **k)
        if calls["stream"] > 1:                      # the recovery's stream: the real one, its first segment the last
            return (replace(x, final=True) for x in [next(gen)])

        def proxy():
            x = next(gen)
            while True:
                msg = yield x
                if isinstance(msg, Again):
                    monkeypatch.setattr(inflight, "LATE_TOL_S", 1.0)
                    raise NoSafeTrajectory("the late segment's re-plan failed (made to fail by the test)")
                monkeypatch.setattr(inflight, "LATE_TOL_S", -1.0)      # this segment is ready late
                try:
                    x = gen.send(msg)
                except StopIteration:
                    return
        return proxy()

    monkeypatch.setattr(Piecewise, "stream", stream)
    sc = Scenario.from_dict({**MINI, "flight": {"planning_latency_s": 1.0}})
    est = Estimator.load().conservative()
    res = inflight.fly_from_failure(sc, est, gtm)
    assert res.summary["recoveries"] == 1 and calls["stream"] == 2
    assert max(res.summary["segment_prediction_error_m"]) < 20.0
    assert res.verdict != "no safe trajectory", res.reason
    calls["stream"] = 0
    monkeypatch.setattr(inflight, "MAX_RECOVERIES", 0)
    bad = inflight.fly_from_failure(sc, est, gtm)
    assert bad.verdict == "no safe trajectory", bad.reason
    assert "in flight, segment 1: ready" in bad.reason and "s late, and planned again from further along: " \
        "the late segment's re-plan failed" in bad.reason


def test_each_flown_time_belongs_to_the_schedule_taken_last_before_it():
    """planner.inflight._flown_with, the one rule for both the tracking error's reference and the
    outer loops' record: a schedule is flown from its first node until the next one's; of two
    taken at the same time, the later. Negative control: the earlier of the two is never flown."""
    from types import SimpleNamespace

    from planner.inflight import _flown_with

    refs = [SimpleNamespace(t=np.array([t0, t0 + 100.0])) for t0 in (0.0, 10.0, 10.0, 25.0)]
    t = np.array([0.0, 9.999, 10.0, 24.0, 25.0, 500.0])
    assert _flown_with(refs, t).tolist() == [0, 0, 2, 2, 3, 3]
    assert 1 not in _flown_with(refs, np.linspace(0.0, 200.0, 2001)).tolist()


def test_a_refusal_at_the_failure_says_where_the_envelope_holds_manoeuvres():
    """At a 16.4 deg jam the reserved envelope closes from the top down: empty at 6000 m, a slice
    at 5000 m (a refusal at 5675 m, the campaigns' case 8, should say so); at 20 deg it is empty
    at every altitude. Control: at 10 deg every altitude holds manoeuvres."""
    import dataclasses

    from planner.inflight import _where_any
    from planner.plan import envelope_for, load_estimator
    from planner.scenario import Scenario

    def where(deg):
        sc = dataclasses.replace(Scenario.load(ROOT / "scenarios" / "paper.toml"), failure_degree_deg=deg)
        env = envelope_for(sc, load_estimator(sc).conservative())
        return _where_any(env), env

    w, env = where(16.4)
    assert not env.exists[-1].any() and env.exists[-2].any()
    assert w.startswith("for this failure it holds manoeuvres at 0, 1000, 2000, 3000, 3048, 4000, 5000 m"), w
    assert "any of its altitudes (0-6000 m)" in where(20.0)[0]
    w10, env10 = where(10.0)
    assert env10.exists.any(axis=1).all() and "6000 m of its altitudes" in w10


@pytest.mark.parametrize("how", ["nan", "supersonic"])
def test_a_flight_that_diverges_while_it_recovers_is_unsafe_not_an_exception(gtm, monkeypatch, how):
    """The damage campaign's first case (vertical tail off, moderate turbulence) departed while its
    second segment was being planned again, and the recovery chose a hold from a state of NaNs: a
    program error (EstimatorError: h contains NaN). Its case 4 (the same damage) planned from a
    finite state that had left the physics, and the guess's route grid overflowed (ValueError:
    Maximum allowed size exceeded). Here the 6-DoF state is made NaN, or its airspeed 10^6 m/s and
    its position 10^6 km away, on the first flight after a segment fails: the flight ends there, unsafe and diverged
    (planner.simulate.diverged, the assessment's rule), with the planner never called on it.
    (Controls, seen: with the old code the NaN flight raised EstimatorError, the supersonic one
    numpy's ArrayMemoryError for a 45 TiB route grid.)"""
    import planner.inflight as inflight
    from envelope.estimator import Estimator
    from planner.closedloop import ClosedLoop
    from planner.piecewise import Piecewise
    from planner.refusal import NoSafeTrajectory
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    real_stream, real_fly = Piecewise.stream, ClosedLoop.fly
    failed = []

    def stream(self, *a, **k):
        gen = real_stream(self, *a, **k)

        def flaky():
            yield next(gen)
            failed.append(True)
            raise NoSafeTrajectory("segment 2 failed (made to fail by the test)")
        return flaky()

    def fly(self, state, *a, **k):
        out = real_fly(self, state, *a, **k)
        if failed and len(out):                     # departed during this flight: its last sample too
            bad = np.nan if how == "nan" else 1e6
            state.X[:3] = bad                      # the body velocities: the airspeed
            out[-1, 1:4] = bad
            state.X[12:14] += 1e9                  # and where it has flown to at that speed
            out[-1, 13:15] += 1e9
            if how == "nan":
                state.X[:] = np.nan
                out[-1, 1:] = np.nan
        return out

    monkeypatch.setattr(Piecewise, "stream", stream)
    monkeypatch.setattr(ClosedLoop, "fly", fly)
    sc = Scenario.from_dict({**MINI, "flight": {"planning_latency_s": 1.0}})
    res = inflight.fly_from_failure(sc, Estimator.load().conservative(), gtm)
    assert failed and res.verdict == "unsafe" and res.cause is None
    assert "diverged" in res.reason and res.summary["sim_diverged_at_s"] is not None, res.reason


def test_the_arrival_state_is_reported_as_flown():
    """Touchdown is where the flown path reaches the runway's elevation, no flare modelled: the
    summary gives the arrival's sink rate (over its last ARRIVAL_S), flight-path angle and bank. On
    a synthetic straight descent at 40 m/s sinking 1 m/s, then 3 m/s at the end, banked 6 deg: sink
    3 m/s, gamma -asin(3/40), bank 6 deg. Control: a level arrival sinks 0; a sink taken over the
    whole flight (seen failing) gives 1.3 m/s."""
    from planner.inflight import arrival
    from planner.simulate import Flight

    t = np.arange(0.0, 10.0, 0.01)
    n = len(t)

    def flight(h):
        z = np.zeros(n)
        return Flight(t=t, x=40.0 * t, y=z, h=h, V=np.full(n, 40.0), alpha=z, beta=z, phi=np.full(n, 6 * DEG),
                      theta=z, psi=z, controls=np.zeros((n, 4)), tracking_error=z, sim_s=0.0)

    # sinking 1 m/s, then 3 m/s over the last 1.5 s: the arrival is the last second's, not the flight's mean
    a = arrival(flight(40.0 - 1.0 * t - 2.0 * np.maximum(t - (t[-1] - 1.5), 0.0)))
    assert a["sim_touchdown_sink_mps"] == pytest.approx(3.0)
    assert a["sim_touchdown_gamma_deg"] == pytest.approx(-np.rad2deg(np.arcsin(3.0 / 40.0)))
    assert a["sim_touchdown_bank_deg"] == pytest.approx(6.0)
    assert arrival(flight(np.full(n, 30.0)))["sim_touchdown_sink_mps"] == pytest.approx(0.0)


def test_an_alpha_exceedance_is_reported_with_the_planned_trim_and_the_mean_flown():
    """A synthetic flight planned at trim alpha 9 deg that flies 9.7 deg on average (model error)
    with a gust peak past 10.5 deg at 103 s: the diagnosis gives the first crossing, the plan's 9 deg
    there, the minute's mean 9.7 deg and the stall margin, in the summary and in the verdict's words
    after the alpha event's. Controls: a flight within its limit has none and its verdict is left as
    it was; a crossing after the flight diverged is not the alpha event's."""
    from types import SimpleNamespace

    from models.gtm.limits import TRIM_LIMITS
    from planner.inflight import alpha_exceedance
    from planner.simulate import Flight

    t = np.arange(0.0, 200.0, 0.02)
    n = len(t)
    z = np.zeros(n)
    gust = 1.2 * DEG * np.exp(-(((t - 103.5) / 0.5) ** 2))             # 9.7 + 1.2 > 10.5 from about 103 s
    fl = Flight(t=t, x=z, y=z, h=z, V=z, alpha=9.7 * DEG + gust, beta=z, phi=z, theta=z, psi=z,
                controls=np.zeros((n, 4)), tracking_error=z, sim_s=0.0)
    planned = SimpleNamespace(t=np.array([0.0, 100.0, 200.0]), alpha=np.array([8.0, 9.0, 9.0]) * DEG)
    aircraft = SimpleNamespace(trim_limits=TRIM_LIMITS)
    words = "limits exceeded: alpha > 10.5 deg from t = 103.1 s (largest 10.9 deg); then something"
    a = {"verdict": words, "sim_diverged_at_s": None}
    e = alpha_exceedance(fl, planned, aircraft, 1.5, a)
    x = e["sim_alpha_exceedance"]
    assert 102.5 < x["at_s"] < 103.5
    assert x["planned_trim_alpha_deg"] == pytest.approx(9.0)
    assert x["flown_mean_alpha_deg"] == pytest.approx(9.7, abs=0.05)
    assert x["stall_margin_deg"] == 1.5
    assert e["verdict"].startswith("limits exceeded: alpha > 10.5 deg from t = 103.1 s (largest 10.9 deg) [at ")
    assert "trim alpha was 9.0 deg (stall margin 1.5 deg" in e["verdict"] and e["verdict"].endswith("; then something")
    calm = Flight(**{**fl.__dict__, "alpha": np.full(n, 9.7 * DEG)})
    assert alpha_exceedance(calm, planned, aircraft, 1.5, {"verdict": "flyable", "sim_diverged_at_s": None}) == \
        {"sim_alpha_exceedance": None}
    assert alpha_exceedance(fl, planned, aircraft, 1.5, {**a, "sim_diverged_at_s": 50.0}) == {"sim_alpha_exceedance": None}


def test_a_departure_reports_its_bank_as_an_euler_angle():
    """Through a departure's rolls the integrated bank winds on: a flight rolled to 400 deg then
    -545 deg reports |phi| at most 180 deg (40 and 175 deg here), not the winding. Control: a
    bank within +-180 deg is left as it was, NaN stays NaN."""
    from planner.simulate import Flight

    n = 4
    z = np.zeros(n)
    phi = np.deg2rad([10.0, 400.0, -545.0, np.nan])
    fl = Flight(t=np.arange(n, dtype=float), x=z, y=z, h=z, V=z, alpha=z, beta=z, phi=phi, theta=z, psi=z,
                controls=np.zeros((n, 4)), tracking_error=z, sim_s=0.0)
    assert np.rad2deg(fl.phi[:3]) == pytest.approx([10.0, 40.0, 175.0])
    assert np.isnan(fl.phi[3])
