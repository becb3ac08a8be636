"""The tracking controller's integral action (issue 11 item 5): with aerodynamic dispersion the
flown aircraft is not the one whose trims the controller schedules, and proportional outer
loops alone hold it off the planned path by a steady error; the integrators remove it."""
from __future__ import annotations

import numpy as np
import pytest

from models.units import DEG


def _fly_straight_hold(gtm, monkeypatch, integral: bool):
    import planner.closedloop as cl
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Dispersion, Turbulence, Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    if not integral:                     # the gains are compiled in at construction
        for k in ("I_H", "I_Y", "I_X"):
            monkeypatch.setattr(cl, k, 0.0)
    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hist = _helix_histories(tr, Hold(60.0, -2 * DEG, 0.0, 300.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 400.0,
                            Wind())
    sched = Schedule.from_histories(tr, hist)
    loop = ClosedLoop(gtm, "rudder-jam:10", Wind(), Turbulence(), Dispersion(0.1, -0.1, -0.1))
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, x8, g), sched, 300.0, np.random.default_rng(1))
    late = out[:, 0] > 200.0
    P = sched.position(out[late, 0])
    return np.column_stack([out[late, 13] - P[:, 0], out[late, 14] - P[:, 1], out[late, 9] - P[:, 2]])


def test_integral_action_removes_the_steady_tracking_error(gtm, monkeypatch):
    err = _fly_straight_hold(gtm, monkeypatch, integral=True)
    assert np.abs(err).max() < 1.5                                # metres, north, east and altitude


def test_negative_control_proportional_loops_leave_a_steady_error(gtm, monkeypatch):
    err = _fly_straight_hold(gtm, monkeypatch, integral=False)
    assert np.abs(err[:, 1]).min() > 5.0                          # east offset of ~9.5 m, held
    assert np.abs(err[:, 2]).min() > 0.5                          # and ~0.9 m of altitude (1.9 m before the
                                                                  # flight-path correction's thrust)


def test_integrators_freeze_at_their_clip(gtm):
    """Conditional integration: a cross-track error whose correction is within its clip is
    integrated; one far beyond it (600 m: 600 m / (60 m/s x 5 s) = 2 rad > 20 deg) is not, so the
    integrator cannot wind up during a large transient. Altitude likewise."""
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hist = _helix_histories(tr, Hold(60.0, -2 * DEG, 0.0, 60.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 60.0, Wind())
    sched = Schedule.from_histories(tr, hist)
    loop = ClosedLoop(gtm, "rudder-jam:10")
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    P = loop.parameters(sched, 0, 1, 3000.0)

    def xi_dot(east_m, up_m):
        X = loop.trimmed_state(0.0, 0.0, east_m, 3000.0 + up_m, 0.0, x8, g).X
        return np.array(loop.xdot(X, 0.0, P, np.zeros(4))).ravel()[loop.i_int:loop.i_int + 3]

    small = xi_dot(-20.0, -10.0)                    # 20 m left of the path, 10 m below it
    assert small[1] == pytest.approx(20.0, abs=0.5) and small[0] == pytest.approx(10.0, abs=0.5)
    far = xi_dot(-600.0, -600.0)                    # beyond both clips
    assert far[1] == 0.0 and far[0] == 0.0


def test_a_manoeuvre_without_a_trim_never_reaches_the_controller(gtm):
    """A commanded manoeuvre the re-trim cannot trim (NaN feedforward) is left out of the
    schedule: the controller flies between its trimmed neighbours. (Fed in, a NaN once drove the
    flown elevator to its stop and the aircraft into a spin on scenarios/salish.toml.)"""
    import dataclasses

    from envelope.trim import Trimmer
    from planner.closedloop import Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hist = _helix_histories(tr, Hold(60.0, -2 * DEG, 0.0, 60.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 60.0,
                            Wind())
    good = Schedule.from_histories(tr, hist)
    assert np.all(np.isfinite(good.rows()))
    bad_alpha = np.array(hist.alpha, float).copy()
    bad_alpha[5] = np.nan                                    # one node the re-trim could not trim
    broken = dataclasses.replace(hist, alpha=bad_alpha)
    assert not np.all(np.isfinite(broken.alpha))             # negative control: the histories hold a NaN
    s = Schedule.from_histories(tr, broken)
    assert np.all(np.isfinite(s.rows()))
    assert len(s.t) == len(good.t) - 1 and hist.t[5] not in s.t
    with pytest.raises(ValueError, match="nothing to fly"):
        Schedule.from_histories(tr, dataclasses.replace(hist, alpha=np.full_like(bad_alpha, np.nan)))


def test_the_position_reference_follows_the_planned_arc_between_nodes():
    """Schedule.with_path adds reference points on a piece's polynomials between its nodes: the
    position there is the arc's, the gains, trim, controls and ground speed blend linearly, and the
    heading keeps the schedule's unwrapping. Negative control: the chord between two nodes a
    quarter turn apart on a 500 m circle is 146 m off the arc at its middle."""
    from planner.closedloop import Schedule

    R = 500.0
    t = np.array([0.0, 40.0])
    psi = np.array([0.0, np.pi / 2]) + 4 * np.pi        # unwrapped two turns on
    arc = lambda a: np.column_stack([R * np.sin(a), R * (1 - np.cos(a))])
    path = np.column_stack([arc(psi - 4 * np.pi), [1000.0, 900.0], psi, [40.0, 50.0]])
    K = np.stack([np.zeros((2, 8)), np.ones((2, 8))])
    s = Schedule(t, K, np.array([np.zeros(8), np.ones(8)]), np.array([np.zeros(4), np.full(4, 2.0)]), path)
    mid = np.pi / 4
    d = s.with_path([20.0, 40.0, 55.0], [[*arc(mid)[0], 950.0, mid], [0, 0, 0, 0], [0, 0, 0, 0]])
    assert len(d.t) == 3 and d.t[1] == 20.0                          # the end and beyond are not added
    assert np.allclose(d.position(20.0)[0], [*arc(mid)[0], 950.0])
    assert d.path[1, 3] == pytest.approx(mid + 4 * np.pi) and d.path[1, 4] == pytest.approx(45.0)
    assert np.allclose(d.K[1], 0.5) and np.allclose(d.x8[1], 0.5) and np.allclose(d.g[1], 1.0)
    chord = s.position(20.0)[0]                                      # control: the nodes alone
    assert np.linalg.norm(chord[:2] - arc(mid)[0]) == pytest.approx(R * (1 - np.cos(mid)), rel=1e-6)
    assert R * (1 - np.cos(mid)) > 140.0


def _descent(gtm):
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hist = _helix_histories(tr, Hold(60.0, -2 * DEG, 0.0, 60.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 60.0, Wind())
    loop = ClosedLoop(gtm, "rudder-jam:10")
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    return loop, Schedule.from_histories(tr, hist), x8, g


def test_the_altitude_reference_is_the_paths_where_the_aircraft_is(gtm, monkeypatch):
    """On a -2 deg descent due north, an aircraft 200 m behind the clock's point and on the path
    there (7 m above the clock's point) has no altitude error; one at the clock's altitude is 7 m
    low. Negative control: the former, time-indexed loop (no along-track shift) sees the aircraft on
    the path 7 m high."""
    import planner.closedloop as cl

    rise = 200.0 * np.tan(2 * DEG)

    def err_h(loop, sched, x8, g, north_m, h_m):   # the altitude integrator's rate is the altitude error
        X = loop.trimmed_state(0.0, north_m, 0.0, h_m, 0.0, x8, g).X
        P = loop.parameters(sched, 0, 1, 3000.0)
        return float(np.array(loop.xdot(X, float(sched.t[0]), P, np.zeros(4))).ravel()[loop.i_int])

    d = _descent(gtm)
    assert err_h(*d, -200.0, 3000.0 + rise) == pytest.approx(0.0, abs=0.05)
    assert err_h(*d, -200.0, 3000.0) == pytest.approx(rise, abs=0.05)
    assert err_h(*d, 0.0, 3000.0) == pytest.approx(0.0, abs=0.05)
    monkeypatch.setattr(cl, "ALONG_SHIFT_MAX_M", 0.0)            # compiled in at construction
    assert err_h(*_descent(gtm), -200.0, 3000.0 + rise) == pytest.approx(-rise, abs=0.05)
    assert rise > 6.9


def test_past_its_last_node_the_reference_goes_on_down_the_last_slope(gtm):
    """The schedule's end is where a flight's approach meets the runway: flown 20 s past it, the
    aircraft keeps descending on the final's slope (touching down beyond the threshold, not
    levelling above it): the reference point goes on down the last chord at its pace. Negative
    control: the last row held (the former loop's reference past
    the end, here as a last node repeated 100 s on) levels off."""
    from planner.closedloop import Schedule

    loop, sched, x8, g = _descent(gtm)
    t_end = float(sched.t[-1])
    h_last = float(sched.position(t_end)[0, 2])

    def h_after(s):
        out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, x8, g), s, t_end + 20.0, np.random.default_rng(0))
        return out[-1, 9]

    on_slope = h_last - 20.0 * 60.0 * np.sin(2 * DEG)
    assert h_after(sched) == pytest.approx(on_slope, abs=3.0)
    held = Schedule(np.r_[sched.t, t_end + 100.0], *(np.concatenate([a, a[-1:]]) for a in
                                                       (sched.K, sched.x8, sched.g, sched.path)))
    assert h_after(held) > on_slope + 20.0


def _fly_acceleration(gtm):
    """A -2 deg descent due north whose speed ramps from 45 to 55 m/s in 30 s (0.33 m/s^2, as
    paper.toml's approach in its last 25 s), then holds: the largest altitude error [m] flown."""
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    rows = [Schedule.from_histories(tr, _helix_histories(tr, Hold(V, -2 * DEG, 0.0, 10.0, 0.0),
                                                         State(0.0, 0.0, 3000.0, 0.0), 0.0, 10.0, Wind()))
            for V in (45.0, 55.0, 55.0)]
    t = np.array([0.0, 30.0, 60.0])
    a = 10.0 / 30.0

    def path(tt):                      # along the path: s = 45 t + a t^2 / 2, then 55 m/s
        tt = np.asarray(tt, float)
        s = np.where(tt <= 30.0, 45.0 * tt + a * tt**2 / 2, 45.0 * 30.0 + a * 450.0 + 55.0 * (tt - 30.0))
        return np.column_stack([s * np.cos(2 * DEG), 0 * s, 3000.0 - s * np.sin(2 * DEG), 0 * s])

    P = path(t)
    sched = Schedule(t, np.stack([r.K[0] for r in rows]), np.stack([r.x8[0] for r in rows]),
                     np.stack([r.g[0] for r in rows]), np.column_stack([P, [r.path[0, 4] for r in rows]]))
    ts = np.arange(2.0, 60.0, 2.0)
    sched = sched.with_path(ts, path(ts))
    loop = ClosedLoop(gtm, "rudder-jam:10")
    r0 = rows[0]
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, r0.x8[0], r0.g[0]), sched, 60.0,
                   np.random.default_rng(0))
    return np.abs(out[:, 9] - sched.position(out[:, 0])[:, 2]).max()


def test_an_accelerating_reference_is_flown_on_its_path(gtm):
    """Between two nodes of different speeds the throttle adds the thrust for m dV/dt: the
    acceleration is flown within 3 m of the path. Negative control: the steady trims alone (the
    feedforward off) trade height for speed, 11 m off."""
    assert _fly_acceleration(gtm) < 4.0


def test_negative_control_without_the_acceleration_feedforward(gtm, monkeypatch):
    import planner.closedloop as cl

    monkeypatch.setattr(cl, "THROTTLE", -1)          # compiled in at construction: no throttle input
    assert _fly_acceleration(gtm) > 8.0


def _f16_cross_track_step(monkeypatch, scaled: bool) -> np.ndarray:
    """The F-16 in straight and level flight at 130 m/s (the speeds of scenarios/f16.toml), started
    10 m right of its path: the cross-track error [m] over 100 s."""
    import planner.closedloop as cl
    from envelope.trim import Trimmer
    from models.f16.model import F16
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    if not scaled:                            # the former fixed gains: the loops' speed held at 50 m/s
        monkeypatch.setattr(cl, "loop_speed", lambda V: 50.0)
    f16 = F16()
    tr = Trimmer(f16, "none", jit=False)
    hist = _helix_histories(tr, Hold(130.0, 0.0, 0.0, 120.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 120.0, Wind())
    sched = Schedule.from_histories(tr, hist)
    loop = ClosedLoop(f16, "none")
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 10.0, 3000.0, 0.0, x8, g), sched, 100.0, np.random.default_rng(0))
    return out[:, 14] - sched.position(out[:, 0])[:, 1]


def test_the_outer_loops_are_damped_at_any_airspeed(monkeypatch):
    """The outer loops are time constants, their gains scaled by the scheduled airspeed: at 130 m/s
    the F-16 closes a 10 m cross-track step with one overshoot (0.6 of it, the integrator's share;
    0.25 without it) and is on its path within a metre after 100 s."""
    e = _f16_cross_track_step(monkeypatch, scaled=True)
    assert -e.min() < 0.75 * 10.0
    assert np.abs(e[-500:]).max() < 1.0


def test_negative_control_fixed_gains_oscillate_at_high_speed(monkeypatch):
    """The gains of a loop designed at 50 m/s, flown at 130 m/s: the heading loop is 2.6 times
    slower against a cross-track loop 2.6 times faster, and with the integrator the oscillation grows
    (the error swings past 2 times the step)."""
    e = _f16_cross_track_step(monkeypatch, scaled=False)
    assert -e.min() > 1.5 * 10.0


def test_a_bank_correction_asks_for_the_body_rates_of_its_turn():
    """planner.closedloop.turn_rates against the level coordinated turn in closed form: from a
    straight trim (pitch theta) to bank phi at V the body rates become psidot (-sin theta,
    sin phi cos theta, cos phi cos theta) with psidot = g tan(phi) / V; from a turning trim the
    turn rate read back from the new rates (q sin phi + r cos phi) / cos theta is the trim's plus
    g (tan phi - tan phi0) / V; at the trim's own bank nothing changes. Negative control: the
    trim's rates kept (the former reference) imply the trim's turn rate at the new bank."""
    from models.units import G0
    from planner.closedloop import turn_rates

    V, theta, phi = 60.0, 4 * DEG, 10 * DEG
    straight = np.array([V, 4 * DEG, 0.0, 0.0, 0.0, 0.0, 0.0, theta])
    psidot = G0 * np.tan(phi) / V
    d = np.array(turn_rates(straight, phi, V)).ravel()
    assert d == pytest.approx(psidot * np.array([-np.sin(theta), np.sin(phi) * np.cos(theta),
                                                  np.cos(phi) * np.cos(theta)]), rel=1e-12)
    phi0, psidot0 = -20 * DEG, -5 * DEG                  # a left turn, its trim's body rates
    turning = np.array([V, 4 * DEG, 0.0, -psidot0 * np.sin(theta), psidot0 * np.sin(phi0) * np.cos(theta),
                        psidot0 * np.cos(phi0) * np.cos(theta), phi0, theta])

    def read_back(rates, bank):
        return (rates[1] * np.sin(bank) + rates[2] * np.cos(bank)) / np.cos(theta)

    new = turning[3:6] + np.array(turn_rates(turning, phi0 + 5 * DEG, V)).ravel()
    expected = psidot0 + G0 / V * (np.tan(phi0 + 5 * DEG) - np.tan(phi0))
    assert read_back(new, phi0 + 5 * DEG) == pytest.approx(expected, rel=1e-12)
    assert np.array(turn_rates(turning, phi0, V)).ravel() == pytest.approx(0.0, abs=1e-15)
    assert abs(read_back(turning[3:6], phi0 + 5 * DEG) - expected) > 0.5 * DEG      # control: 1.3 deg/s off


def _fly_without_a_fin(gtm, monkeypatch, coordinated: bool, phi_scale: float | None = None) -> np.ndarray:
    """NASA damage case 2 (the vertical tail off, SPEC §11) from the unimpaired level trim at
    6000 m, 60 m/s: its hold (60 m/s, level, -0.23 deg/s, what choose_hold picks on damage.toml)
    flown 30 s; the bank angle flown [rad]."""
    import planner.closedloop as cl
    from envelope.trim import Trimmer
    import tomllib
    from pathlib import Path

    from planner.scenario import Scenario
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State

    if not coordinated:                   # compiled in at construction
        monkeypatch.setattr(cl, "COORDINATED_TURN", False)
    if phi_scale is not None:             # the bank's LQR weight where the airframe diverges
        import planner.simulate as sim

        monkeypatch.setattr(sim, "PHI_SCALE_DIVERGENT", phi_scale)
    d = tomllib.loads((Path(__file__).resolve().parents[1] / "scenarios" / "damage.toml").read_text())
    failure = Scenario.from_dict({**d, "failure": {"kind": "damage", "case": 2}}).failure()
    tr = Trimmer(gtm, failure, jit=False)
    hist = _helix_histories(tr, Hold(60.0, 0.0, -0.0039, 60.0, 0.0), State(0.0, 0.0, 6000.0, 0.0), 0.0, 60.0, Wind())
    loop = ClosedLoop(gtm, failure, Wind())
    pre = Trimmer(gtm, "none", jit=False).trim(6000.0, 60.0, 0.0, 0.0)
    x8 = [pre.V, pre.alpha, pre.beta, pre.p, pre.q, pre.r, pre.phi, pre.theta]
    g = [pre.elevator, pre.aileron, pre.rudder, pre.throttle]
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 6000.0, 0.0, x8, g), Schedule.from_histories(tr, hist), 30.0,
                   np.random.default_rng(0))
    return out[:, 10]


def test_without_a_fin_the_hold_is_flown_wings_level(gtm, monkeypatch):
    """The vertical tail off leaves the ailerons as the one lateral control. With the bank
    corrections' turn rates in the reference the hold is flown within 2 deg of level for 30 s.
    Negative control: with the trim's rates kept under a bank correction (the reference until the
    eleventh stop, with the bank weighed as everywhere else, as it then was) the bank diverges,
    beyond 30 deg within 20 s (measured: -0.7 deg at 6 s, -10 at 12 s, -32 at 16 s); with the
    bank weighed as the sideslip (test below) it still drifts past 5 deg (10.9 in 30 s)."""
    from planner.closedloop import Q_SCALE

    phi = _fly_without_a_fin(gtm, monkeypatch, coordinated=True)
    assert np.abs(phi).max() < 2 * DEG
    bad = _fly_without_a_fin(gtm, monkeypatch, coordinated=False, phi_scale=float(Q_SCALE[6]))
    assert np.abs(bad).max() > 30 * DEG
    bad = _fly_without_a_fin(gtm, monkeypatch, coordinated=False)
    assert np.abs(bad).max() > 5 * DEG


def test_the_outer_loops_corrections_are_read_back_in_closed_form(gtm):
    """ClosedLoop.corrections evaluates the loop's own outer loops along flown samples. On a
    straight path north, 20 m east of it and on track: the cross-track loop asks a heading change
    of -20 / (V T_Y) (toward the path, before its integrator has run), the heading loop a bank of
    V d_psi / (g T_PSI), and the inner loop is given the trim's bank plus that. On the path: none.
    300 m off, the corrections stop at their clips (20 deg of heading, 10 deg of bank)."""
    from envelope.trim import Trimmer
    from planner.closedloop import CLIP_PHI, CLIP_Y, T_PSI, T_Y, ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State
    from models.units import G0

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    loop = ClosedLoop(gtm, "rudder-jam:10", Wind())
    hist = _helix_histories(tr, Hold(55.0, -2 * DEG, 0.0, 60.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 60.0, Wind())
    sched = Schedule.from_histories(tr, hist)
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    V = float(hist.V[0])
    rows = np.vstack([np.r_[0.0, loop.trimmed_state(0.0, 0.0, dy, 3000.0, 0.0, x8, g).X] for dy in (0.0, 20.0, 300.0)])
    c = loop.corrections(rows, sched)
    assert c.d_heading[0] == pytest.approx(0.0, abs=1e-9) and c.d_phi[0] == pytest.approx(0.0, abs=1e-9)
    assert c.phi_reference[0] == pytest.approx(hist.phi[0], abs=1e-9) == c.phi_scheduled[0]
    d_head = -20.0 / (V * T_Y)
    assert c.d_heading[1] == pytest.approx(d_head, rel=1e-6)
    assert c.d_phi[1] == pytest.approx(V * d_head / (G0 * T_PSI), rel=1e-6)
    assert c.phi_reference[1] == pytest.approx(hist.phi[0] + c.d_phi[1], abs=1e-9)
    assert c.d_heading[2] == pytest.approx(-CLIP_Y) and c.d_phi[2] == pytest.approx(-CLIP_PHI)
    assert CLIP_PHI == pytest.approx(10 * DEG)


def test_a_flights_record_reads_each_sample_under_the_schedule_it_was_flown_with(gtm):
    """The in-flight record (planner.inflight._corrections) evaluates the outer loops at every
    flown sample under the schedule flown then: a right-turning hold for 60 s, then from the
    flown state a left-turning one. Each window equals ClosedLoop.corrections under its own
    schedule; the inner loop follows its bank reference within 8 deg (measured 6.1, at the
    reversal) and the bank correction never sits at its clip. Negative control: the whole
    flight read under the first schedule only shows the loops saturated (over 20 s at the
    clip) and a bank error over 10 deg."""
    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.hold import Hold
    from planner.inflight import _corrections, _flown_place, _helix_histories
    from planner.ocp import State
    from planner.simulate import loop_figures

    tr, loop = Trimmer(gtm, "rudder-jam:10", jit=False), ClosedLoop(gtm, "rudder-jam:10", Wind())
    h1 = _helix_histories(tr, Hold(60.0, -2 * DEG, 0.5 * DEG, 120.0, 0.0), State(0.0, 0.0, 3000.0, 0.0), 0.0, 240.0,
                          Wind())
    s1 = Schedule.from_histories(tr, h1)
    x8 = [h1.V[0], h1.alpha[0], h1.beta[0], h1.p[0], h1.q[0], h1.r[0], h1.phi[0], h1.theta[0]]
    st = loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, x8, [h1.elevator[0], h1.aileron[0], h1.rudder[0],
                                                              h1.throttle[0]])
    first = loop.fly(st, s1, 60.0, np.random.default_rng(1))
    h2 = _helix_histories(tr, Hold(60.0, -2 * DEG, -0.5 * DEG, 120.0, 0.0), _flown_place(st.X), st.t, 120.0, Wind())
    s2 = Schedule.from_histories(tr, h2)
    S = np.vstack([first, loop.fly(st, s2, 120.0, np.random.default_rng(1))])
    c = _corrections(loop, S, [s1, s2])
    assert np.array_equal(c.t, S[:, 0])
    late = S[:, 0] >= s2.t[0] - 1e-9
    for rows, sched in ((~late, s1), (late, s2)):
        alone = loop.corrections(S[rows], sched)
        assert np.allclose(c.phi_reference[rows], alone.phi_reference) and np.allclose(c.d_V[rows], alone.d_V)
    fig = loop_figures(c, S[:, 10])
    assert fig["sim_max_bank_error_deg"] < 8.0 and fig["sim_bank_correction_clipped_s"] == 0.0
    wrong = loop_figures(loop.corrections(S, s1), S[:, 10])
    assert wrong["sim_bank_correction_clipped_s"] > 20.0 and wrong["sim_max_bank_error_deg"] > 10.0


def _finless_reversal(gtm, dy_m: float) -> tuple[float, float]:
    """NASA damage case 2 (the vertical tail off) flies a turn reversal at the planner's ceiling
    (45 m/s, -2 deg, psidot -5.5 -> +5.5 deg/s at 0.5 deg/s^2, 30 s before and 40 s after; the path
    integrated from the manoeuvres) from its first trim, ``dy_m`` east of the path, as a flight
    arrives at one with a tracking error: the largest bank flown and the largest bank error from
    the reference the inner loop was given [rad]."""
    import tomllib
    from pathlib import Path

    from envelope.trim import Trimmer
    from planner.closedloop import ClosedLoop, Schedule
    from planner.disturbances import Wind
    from planner.retrim import retrim
    from planner.scenario import Scenario

    d = tomllib.loads((Path(__file__).resolve().parents[1] / "scenarios" / "damage.toml").read_text())
    failure = Scenario.from_dict({**d, "failure": {"kind": "damage", "case": 2}}).failure()
    tr, loop = Trimmer(gtm, failure, jit=False), ClosedLoop(gtm, failure, Wind())
    h, gamma, V, a, rate, dt = 5600.0, -2 * DEG, 45.0, 5.5 * DEG, 0.5 * DEG, 0.05
    t_rev = 2 * a / rate
    t = np.arange(0.0, 70.0 + t_rev, dt)
    psidot = np.interp(t, [0.0, 30.0, 30.0 + t_rev, 70.0 + t_rev], [-a, -a, a, a])
    psi = np.r_[0.0, np.cumsum(psidot[:-1] * dt)]
    x = np.r_[0.0, np.cumsum(V * np.cos(gamma) * np.cos(psi[:-1]) * dt)]
    y = np.r_[0.0, np.cumsum(V * np.cos(gamma) * np.sin(psi[:-1]) * dt)]
    k = np.arange(0, len(t), 20)                                          # a node every second
    X = np.column_stack([x[k], y[k], h + V * np.sin(gamma) * t[k], psi[k]])
    hist = retrim(tr, t[k], X, np.column_stack([np.full(len(k), V), np.full(len(k), gamma), psidot[k]]))
    sched = Schedule.from_histories(tr, hist)
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    out = loop.fly(loop.trimmed_state(0.0, X[0, 0], X[0, 1] + dy_m, X[0, 2], X[0, 3], x8, g), sched, t[-1],
                   np.random.default_rng(0))[::10]
    c = loop.corrections(out, sched)
    return float(np.abs(out[:, 10]).max()), float(np.abs(out[:, 10] - c.phi_reference).max())


def test_where_the_lateral_airframe_diverges_the_bank_is_weighed_as_the_sideslip(gtm, monkeypatch):
    """Without its fin the GTM diverges directionally (a real root near +2 /s: a doubling in a third
    of a second), far past MIL-F-8785C's Level 3 spiral limit (4 s to double), and the LQR spends
    the ailerons on it; the rudder-jammed aircraft's lateral modes all decay. Where the airframe
    diverges the bank is weighed at PHI_SCALE_DIVERGENT (2 deg, as the sideslip). A reversal at the
    planner's ceiling, entered 50 m off the path, is then flown within 30 deg of bank (measured:
    27.5) and within 6 deg of its reference (4.6). Negative control: with the bank weighed as
    everywhere else (5 deg), the same reversal passes the 30 deg limit (33.8) and runs 10 deg and
    more from its reference (13.0), the heading loop at its clip most of the way (damage case 2's
    flight: unsafe, 39.5 deg). The weighting is measured without the bank-angle protection
    (K_PHI = 0), whose pull-back moves the reference itself; with it the reversal banks 28.0 deg (27.8 without:
    in still air it does not lower this reversal's peak)."""
    import planner.closedloop as cl
    import planner.simulate as sim
    from envelope.trim import Trimmer
    from planner.closedloop import DIVERGENCE_DOUBLE_S, Q_SCALE
    from planner.hold import Hold
    from planner.inflight import _helix_histories
    from planner.ocp import State
    from planner.retrim import linearise
    from planner.disturbances import Wind
    import tomllib
    from pathlib import Path

    from planner.scenario import Scenario

    d = tomllib.loads((Path(__file__).resolve().parents[1] / "scenarios" / "damage.toml").read_text())
    finless = Scenario.from_dict({**d, "failure": {"kind": "damage", "case": 2}}).failure()
    for failure, diverges in ((finless, True), ("rudder-jam:10", False)):
        tr = Trimmer(gtm, failure, jit=False)
        hist = _helix_histories(tr, Hold(45.0, -2 * DEG, -5.9 * DEG, 10.0, 0.0), State(0.0, 0.0, 5600.0, 0.0),
                                0.0, 10.0, Wind())
        growth = sim.lateral_divergence(linearise(tr, hist)[0])
        assert bool((growth > np.log(2.0) / DIVERGENCE_DOUBLE_S).all()) is diverges, growth
    protected, _ = _finless_reversal(gtm, 50.0)
    monkeypatch.setattr(cl, "K_PHI", 0.0)
    phi_max, err = _finless_reversal(gtm, 50.0)
    assert phi_max < 30 * DEG and err < 6 * DEG, (np.rad2deg(phi_max), np.rad2deg(err))
    assert protected < 30 * DEG, np.rad2deg(protected)                    # and within the limit with it
    monkeypatch.setattr(sim, "PHI_SCALE_DIVERGENT", float(Q_SCALE[6]))
    phi_max, err = _finless_reversal(gtm, 50.0)
    assert phi_max > 30 * DEG and err > 10 * DEG, (np.rad2deg(phi_max), np.rad2deg(err))


def _hold(gtm, failure: str, hold, h: float, duration: float):
    """The schedule of ``hold`` flown from (0, 0, h) heading north for ``duration`` [s], and the
    first node's trim (x8, the grouped controls): where a test's flight starts."""
    from envelope.trim import Trimmer
    from planner.closedloop import Schedule
    from planner.disturbances import Wind
    from planner.inflight import _helix_histories
    from planner.ocp import State

    tr = Trimmer(gtm, failure, jit=False)
    hist = _helix_histories(tr, hold, State(0.0, 0.0, h, 0.0), 0.0, duration, Wind())
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    return Schedule.from_histories(tr, hist), x8, [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]


def _flight_path_correction(gtm, monkeypatch, feedforward: bool) -> tuple[float, float]:
    """A straight -3 deg descent at 40 m/s, the aircraft started 100 m above its path: the altitude
    loop's correction sits at its -3 deg clip. Returns the extra sink flown over 10-20 s [m/s] and
    what the clip asks, V sin(-3 deg)."""
    import planner.closedloop as cl
    from planner.closedloop import ClosedLoop
    from planner.hold import Hold

    monkeypatch.setattr(cl, "GAMMA_FEEDFORWARD", feedforward)     # compiled in at construction
    sched, x8, g = _hold(gtm, "rudder-jam:10", Hold(40.0, -3 * DEG, 0.0, 60.0, 0.0), 3000.0, 60.0)
    loop = ClosedLoop(gtm, "rudder-jam:10")
    out = loop.fly(loop.trimmed_state(0.0, 0.0, 0.0, 3100.0, 0.0, x8, g), sched, 20.0, np.random.default_rng(1))
    w = out[:, 0] > 10.0
    flown = np.polyfit(out[w, 0], out[w, 9], 1)[0]
    planned = np.polyfit(out[w, 0], sched.position(out[w, 0])[:, 2], 1)[0]
    return flown - planned, 40.0 * np.sin(-cl.CLIP_H)


def test_a_flight_path_correction_flies_the_flight_path_it_asks_for(gtm, monkeypatch):
    """The altitude loop's correction is a pitch offset, and the throttle carries the thrust it needs
    at constant speed, W sin(d_gamma) (planner.closedloop.GAMMA_FEEDFORWARD): at its clip the
    aircraft sinks the 2.1 m/s more it asks, within 10 %."""
    extra, asked = _flight_path_correction(gtm, monkeypatch, True)
    assert extra == pytest.approx(asked, rel=0.1)


def test_negative_control_a_pitch_offset_alone_gives_a_quarter_of_it(gtm, monkeypatch):
    """Without the thrust, the inner loop holds the speed and angle of attack against the pitch
    offset: 0.5 of the 2.1 m/s asked (NASA damage case 5 with +9.5 % longitudinal dispersion flew 85 %
    of its descent at the clip and touched down 550 m long)."""
    extra, asked = _flight_path_correction(gtm, monkeypatch, False)
    assert abs(extra) < 0.4 * abs(asked)


def test_past_its_onset_the_bank_reference_is_pulled_back_in_proportion_to_the_excess(gtm, monkeypatch):
    """Bank-angle protection (planner.closedloop.K_PHI): with the aircraft rolled past
    PHI_PROTECT_INSIDE_DEG inside its 30 deg bank limit (27 deg), the inner loop's bank reference
    is the unprotected one less K_PHI times the excess, toward wings level, on either side; below
    the onset it is the same. Negative control: without the protection (the reference's clamp alone)
    the pull is 0, which the 9 deg asserted at 29.5 deg does not allow."""
    import planner.closedloop as cl
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Wind
    from planner.hold import Hold

    sched, x8, g = _hold(gtm, "rudder-jam:10", Hold(55.0, -2 * DEG, 0.0, 60.0, 0.0), 3000.0, 60.0)
    banks = np.array([25.0, 28.0, 29.5, -29.5]) * DEG

    def references(k_phi):
        monkeypatch.setattr(cl, "K_PHI", k_phi)               # compiled in at construction
        loop = ClosedLoop(gtm, "rudder-jam:10", Wind())
        rows = []
        for phi in banks:
            rows.append(np.r_[0.0, loop.trimmed_state(0.0, 0.0, 0.0, 3000.0, 0.0, [*x8[:6], phi, x8[7]], g).X])
        return loop.corrections(np.vstack(rows), sched).phi_reference

    plain = references(0.0)
    pulled = references(6.0) - plain
    excess = np.maximum(np.abs(banks) - 27 * DEG, 0.0)
    np.testing.assert_allclose(pulled, -6.0 * np.sign(banks) * excess, atol=1e-9)
    assert pulled[0] == 0.0 and pulled[2] < -8 * DEG and pulled[3] > 8 * DEG


def _left_elevator_jam_to_a_slow_hold(gtm, monkeypatch, clip: float) -> float:
    """The left-elevator campaign's case 13 (configs/montecarlo-elevator-left.toml) in still air: the
    unimpaired GTM trimmed level at 4298 m, 66 m/s; at t = 0 the left elevator pair jams at -10.857 deg
    (trailing edge up); the controller flies the hold the planner chose at the failure, 47 m/s level,
    +1.35 deg/s, for 5 s. Returns the largest alpha flown [rad]."""
    import planner.closedloop as cl
    from envelope.trim import Trimmer
    from models import eom
    from planner.closedloop import ClosedLoop
    from planner.disturbances import Wind
    from planner.hold import Hold

    monkeypatch.setattr(cl, "CLIP_V_ERROR", clip)                    # compiled in at construction
    sched, _, _ = _hold(gtm, "elevator-left-jam:-10.857", Hold(47.0, 0.0, 1.349 * DEG, 60.0, 0.0), 4298.5, 60.0)
    loop = ClosedLoop(gtm, "elevator-left-jam:-10.857", Wind())
    pre = Trimmer(gtm, "none", jit=False).trim(4298.5, 66.05, 0.0, 0.0)
    g = [pre.elevator, pre.aileron, pre.rudder, pre.throttle]
    x8 = [pre.V, pre.alpha, pre.beta, pre.p, pre.q, pre.r, pre.phi, pre.theta]
    start = loop.trimmed_state(0.0, 0.0, 0.0, 4298.5, 0.0, x8, g, jam_now=loop.jam_segments_at(g))
    out = loop.fly(start, sched, 5.0, np.random.default_rng(0))
    return float(np.nanmax(eom.wind_angles(out[:, 1:4].T)[1]))


def test_a_hold_far_from_the_speed_at_the_failure_is_entered_without_pitching_past_the_alpha_limit(gtm, monkeypatch):
    """The inner loop's speed error is clipped at the along-track loop's clip (planner.closedloop
    .CLIP_V_ERROR = CLIP_X, 5 m/s): entering a hold 19 m/s slower than the speed at the failure, the
    aircraft with its left elevator pair jammed trailing edge up stays under 8 deg of alpha (measured:
    6.6). Negative control: unclipped, the LQR asks the working pair for a nose-up pitch on top of the
    jam's, and alpha passes the 10.5 deg limit within half a second (13.0 deg)."""
    assert _left_elevator_jam_to_a_slow_hold(gtm, monkeypatch, 5.0) < 8 * DEG
    assert _left_elevator_jam_to_a_slow_hold(gtm, monkeypatch, np.inf) > 10.5 * DEG
