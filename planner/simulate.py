"""Fly a plan in the full nonlinear 6-DoF GTM with the failure (SPEC §9, §12).

The aircraft starts at the failure state (the first node's trim) and follows the sequence of
re-trimmed manoeuvres under a tracking controller:

* inner loop: LQR on the 8-state linearisation [V, alpha, beta, p, q, r, phi, theta] at every
  re-trimmed node (central differences, SPEC §10), the lost surfaces removed from the inputs,
  gains scheduled in time (linear between nodes), about the scheduled trim states and controls;
* outer loop: altitude error -> flight-path (pitch) correction, cross-track and heading errors
  -> bank correction, along-track error -> speed correction (all clipped); the bank reference is
  clamped at 26 deg and an alpha protection lowers the alpha and pitch references above
  max(9 deg, trim alpha + 0.3 deg);
* actuators as in NASA's simulation (SPEC §12): first-order servos of 5 Hz bandwidth, 300 deg/s
  rate limit, position limits elevator [-30, +20] deg, aileron +-20 deg; throttle in [0, 1]
  through a first-order lag of 0.5 s (our assumption: SPEC §7 gives no spool dynamics);
* the jammed surface stays at its jam angle.

The closed loop is one CasADi expression (schedules as linear interpolants in time) stepped
by fixed-step RK4 with ``Function.mapaccum``: the whole flight is one compiled call.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import solve_continuous_are

from envelope.trim import COMMANDS, Structure, Trimmer, controls_vector
from models.eom import dcm_body_from_ned
from models.gtm.model import GTM

DEG = np.pi / 180
SERVO_BW = 2 * np.pi * 5.0                       # [rad/s] (SPEC §12)
SERVO_RATE = 300 * DEG                           # [rad/s]
POSITION_LIMITS = {"elevator": (-30 * DEG, 20 * DEG), "aileron": (-20 * DEG, 20 * DEG),
                   "rudder": (-30 * DEG, 30 * DEG), "throttle": (0.0, 1.0)}
THROTTLE_TAU = 0.5                               # [s]
Q_SCALE = np.array([1.0, 2 * DEG, 2 * DEG, 5 * DEG, 5 * DEG, 5 * DEG, 5 * DEG, 5 * DEG])   # LQR state scales
R_SCALE = {"elevator": 5 * DEG, "aileron": 5 * DEG, "rudder": 5 * DEG, "throttle": 0.1}
K_H, K_Y, K_PSI, K_X = 0.004, 0.004, 1.0, 0.05   # outer loops: rad/m, rad/m, rad/rad, (m/s)/m
PHI_REF_MAX = 26 * DEG                           # bank reference clamp, inside the 30 deg limit
ALPHA_PROTECT, K_ALPHA = 9.0 * DEG, 6.0          # alpha protection: lowest onset, gain on the excess [rad/rad]
ALPHA_PROTECT_MARGIN = 0.3 * DEG                 # onset above the scheduled trim alpha


@dataclass(frozen=True)
class Flight:
    """The flown trajectory, sampled every ``dt`` (SI)."""

    t: np.ndarray
    x: np.ndarray          # north [m]
    y: np.ndarray          # east [m]
    h: np.ndarray
    V: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    phi: np.ndarray
    theta: np.ndarray
    psi: np.ndarray
    controls: np.ndarray   # (n, 4) elevator, aileron, rudder, throttle as flown (actuator outputs)
    tracking_error: np.ndarray   # distance to the planned position at the same time [m]
    sim_s: float


def lqr_schedule(trimmer: Trimmer, hist) -> np.ndarray:
    """LQR gains (m, n_in, 8) at every node; where a Riccati solve fails the neighbour's is kept."""
    s = trimmer.structure
    inputs = [COMMANDS.index(c) for c in s.inputs]
    x8 = np.vstack([hist.V, hist.alpha, hist.beta, hist.p, hist.q, hist.r, hist.phi, hist.theta])
    g = np.vstack([hist.elevator, hist.aileron, hist.rudder, hist.throttle])
    pj = np.vstack([hist.h] + [np.full(len(hist.t), v) for v in trimmer._jam])
    A, B = trimmer.problem.eval("linearise", x8, g, pj)
    n = len(hist.t)
    A = A.reshape(8, n, 8).transpose(1, 0, 2)
    B = B.reshape(8, n, 4).transpose(1, 0, 2)[:, :, inputs]
    Q = np.diag(1 / Q_SCALE**2)
    R = np.diag([1 / R_SCALE[c] ** 2 for c in s.inputs])
    K = np.zeros((n, len(inputs), 8))
    last = None
    for i in range(n):
        try:
            P = solve_continuous_are(A[i], B[i], Q, R)
            K[i] = np.linalg.solve(R, B[i].T @ P)
            last = K[i]
        except (np.linalg.LinAlgError, ValueError):
            K[i] = last if last is not None else 0.0
    for i in range(n):
        if not np.any(K[i]) and last is not None:
            K[i] = last
    return K


def _interp(name, t, values):
    """Linear interpolant in time of a (m, k) table -> CasADi Function t -> (k,)."""
    values = np.asarray(values, float).reshape(len(t), -1)
    return ca.interpolant(name, "linear", [t], values.ravel(order="C"))


def simulate(tables, failure, hist, dt: float = 0.02, t_end: float | None = None) -> Flight:
    """Fly the re-trimmed plan ``hist`` (planner.retrim.Histories) with ``failure``."""
    from models.failures import Failure

    f = Failure.parse(failure) if isinstance(failure, str) else failure
    s = Structure.of(f)
    trimmer = Trimmer(tables, f, jit=False)
    model = GTM(tables, f.damage_case)
    t_nodes = np.asarray(hist.t, float)
    t0 = t_nodes[0]
    tt = t_nodes - t0
    keep = np.r_[True, np.diff(tt) > 1e-9]
    tt = tt[keep]
    sel = np.flatnonzero(keep)
    K = lqr_schedule(trimmer, hist)[sel]
    x8_ref = np.column_stack([hist.V, hist.alpha, hist.beta, hist.p, hist.q, hist.r, hist.phi, hist.theta])[sel]
    g_ref = np.column_stack([hist.elevator, hist.aileron, hist.rudder, hist.throttle])[sel]
    path = np.column_stack([hist.x, hist.y, hist.h, np.unwrap(hist.psi), hist.V * np.cos(hist.gamma)])[sel]
    fK, fx, fg, fp = _interp("K", tt, K.reshape(len(tt), -1)), _interp("x8r", tt, x8_ref), _interp("gr", tt, g_ref), \
        _interp("path", tt, path)
    inputs = [COMMANDS.index(c) for c in s.inputs]
    n_in = len(inputs)

    # closed-loop state: [u v w p q r lat lon h phi theta psi | xN yE | actuators (elevator, aileron, rudder, throttle)]
    X = ca.SX.sym("X", 18)
    T = ca.SX.sym("t")
    vb, w = X[0:3], X[3:6]
    h, phi, theta, psi = X[8], X[9], X[10], X[11]
    xn, ye, act = X[12], X[13], X[14:18]
    V = ca.norm_2(vb)
    alpha, beta = ca.atan2(vb[2], vb[0]), ca.asin(vb[1] / V)
    tc = ca.fmin(ca.fmax(T, 0.0), float(tt[-1]))
    Kt = ca.reshape(fK(tc), 8, n_in).T            # rows of K (n_in x 8), stored row-major per node
    xr, gr, pr = fx(tc), fg(tc), fp(tc)
    # outer loops
    err_n, err_e = pr[0] - xn, pr[1] - ye
    ca_, sa_ = ca.cos(pr[3]), ca.sin(pr[3])
    along, cross = ca_ * err_n + sa_ * err_e, -sa_ * err_n + ca_ * err_e
    d_gamma = ca.fmin(ca.fmax(K_H * (pr[2] - h), -3 * DEG), 3 * DEG)
    psi_cmd = pr[3] + ca.fmin(ca.fmax(K_Y * cross, -20 * DEG), 20 * DEG)
    v_ned = ca.mtimes(dcm_body_from_ned(phi, theta, psi).T, vb)
    track = ca.atan2(v_ned[1], v_ned[0])          # the planner's psi is the track (sideslip!)
    d_psi = ca.atan2(ca.sin(psi_cmd - track), ca.cos(psi_cmd - track))
    d_phi = ca.fmin(ca.fmax(K_PSI * d_psi, -10 * DEG), 10 * DEG)
    d_V = ca.fmin(ca.fmax(K_X * along, -5.0), 5.0)
    x8 = ca.vertcat(V, alpha, beta, w[0], w[1], w[2], phi, theta)
    ref = xr + ca.vertcat(d_V, 0, 0, 0, 0, 0, d_phi, d_gamma)
    ref[6] = ca.fmin(ca.fmax(ref[6], -PHI_REF_MAX), PHI_REF_MAX)     # corrections never command the bank limit
    # angle-of-attack protection: above max(ALPHA_PROTECT, trim alpha + margin) the pitch and
    # alpha references come down (it guards the excursions, never the scheduled trim itself)
    over = ca.fmax(alpha - ca.fmax(ALPHA_PROTECT, xr[1] + ALPHA_PROTECT_MARGIN), 0.0)
    ref[1] = ref[1] - K_ALPHA * over
    ref[7] = ref[7] - K_ALPHA * over
    du = -ca.mtimes(Kt, x8 - ref)
    cmd = [gr[i] for i in range(4)]
    for j, i in enumerate(inputs):
        cmd[i] = gr[i] + du[j]
    names = ("elevator", "aileron", "rudder", "throttle")
    act_dot = []
    for i, name in enumerate(names):
        lo, hi = POSITION_LIMITS[name]
        c = ca.fmin(ca.fmax(cmd[i], lo), hi)
        if name == "throttle":
            act_dot.append((c - act[i]) / THROTTLE_TAU)
        elif i in inputs:
            act_dot.append(ca.fmin(ca.fmax(SERVO_BW * (c - act[i]), -SERVO_RATE), SERVO_RATE))
        else:
            act_dot.append(ca.SX(0))                      # lost group: held at its jam value
    jam = ca.DM([v for _, v in f.jams]) if f.jams else ca.DM()
    u20 = controls_vector(ca.vertcat(act[0], act[1], act[2], act[3]), jam, f)
    x12 = X[0:12]
    xd = model.xdot_expr(x12, u20)
    Xd = ca.vertcat(xd, v_ned[0], v_ned[1], ca.vertcat(*act_dot))
    f_ct = ca.Function("closed_loop", [X, T], [Xd])
    # RK4 step, one output sample per step
    k1 = f_ct(X, T)
    k2 = f_ct(X + dt / 2 * k1, T + dt / 2)
    k3 = f_ct(X + dt / 2 * k2, T + dt / 2)
    k4 = f_ct(X + dt * k3, T + dt)
    step = ca.Function("rk4", [X, T], [X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), T + dt])
    t_end = float(tt[-1]) if t_end is None else t_end
    n = int(np.ceil(t_end / dt))
    run = step.mapaccum("flight", n, 2)          # both the state and the clock are carried from step to step

    # initial state: the first node's trim, heading and position
    V0, a0, b0 = hist.V[0], hist.alpha[0], hist.beta[0]
    X0 = np.zeros(18)
    X0[0:3] = V0 * np.cos(a0) * np.cos(b0), V0 * np.sin(b0), V0 * np.sin(a0) * np.cos(b0)
    X0[3:6] = hist.p[0], hist.q[0], hist.r[0]
    # Euler heading such that the velocity's track is the planned heading (beta != 0 with a jam)
    vb0 = X0[0:3]
    v0 = np.array(ca.mtimes(dcm_body_from_ned(hist.phi[0], hist.theta[0], 0.0).T, vb0)).ravel()
    X0[8], X0[9], X0[10], X0[11] = hist.h[0], hist.phi[0], hist.theta[0], hist.psi[0] - np.arctan2(v0[1], v0[0])
    X0[12], X0[13] = hist.x[0], hist.y[0]
    X0[14:18] = hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]
    tw = time.perf_counter()
    Xs, Ts = run(X0, 0.0)
    sim_s = time.perf_counter() - tw
    Xs = np.hstack([X0[:, None], np.array(Xs)])
    ts = np.r_[0.0, np.array(Ts).ravel()]
    # touchdown: the flight ends where it first reaches the runway's elevation near the runway
    rw = np.array([hist.x[-1], hist.y[-1], hist.h[-1]])
    near = np.hypot(Xs[12] - rw[0], Xs[13] - rw[1]) < 3000.0
    down = np.flatnonzero(near & (Xs[8] <= rw[2]))
    if down.size:
        Xs, ts = Xs[:, : down[0] + 1], ts[: down[0] + 1]
    vb = Xs[0:3]
    Vs = np.linalg.norm(vb, axis=0)
    planned = np.column_stack([np.interp(ts, tt, path[:, j]) for j in range(3)])
    err = np.linalg.norm(np.column_stack([Xs[12], Xs[13], Xs[8]]) - planned, axis=1)
    return Flight(t=ts + t0, x=Xs[12], y=Xs[13], h=Xs[8], V=Vs, alpha=np.arctan2(vb[2], vb[0]),
                  beta=np.arcsin(np.clip(vb[1] / Vs, -1, 1)), phi=Xs[9], theta=Xs[10], psi=Xs[11],
                  controls=Xs[14:18].T, tracking_error=err, sim_s=sim_s)


def assess(flight: Flight, terrain, clearance, alpha_max=10.5 * DEG, phi_max=30 * DEG) -> dict:
    """The verdict of the simulation itself: clearance flown, tracking, limits."""
    above = flight.h - terrain.elevation(flight.x, flight.y)
    outside = clearance.outside_zone(flight.x, flight.y)
    exceed = []
    if np.nanmax(flight.alpha) > alpha_max:
        exceed.append(f"alpha {np.rad2deg(np.nanmax(flight.alpha)):.1f} deg > {np.rad2deg(alpha_max):.1f} deg")
    if np.nanmax(np.abs(flight.phi)) > phi_max:
        exceed.append(f"|phi| {np.rad2deg(np.nanmax(np.abs(flight.phi))):.1f} deg > {np.rad2deg(phi_max):.0f} deg")
    for j, name in enumerate(("elevator", "aileron", "rudder", "throttle")):
        lo, hi = POSITION_LIMITS[name]
        c = flight.controls[:, j]
        if np.any(c < lo - 1e-6) or np.any(c > hi + 1e-6):
            exceed.append(f"{name} outside its travel")
    finite = bool(np.all(np.isfinite(flight.h)))
    min_cl = float(above[outside].min()) if outside.any() else None
    verdict = "flyable"
    if not finite:
        verdict = "the simulation diverged (loss of control)"
    elif min_cl is not None and min_cl < clearance.h_cl - 1.0:
        verdict = f"terrain clearance flown {min_cl:.0f} m < {clearance.h_cl:.1f} m outside the approach zone"
    elif float(above.min()) < -1.0:
        verdict = "the simulated aircraft hit the terrain"
    elif exceed:
        verdict = "limits exceeded: " + "; ".join(exceed)
    return {"sim_min_clearance_m": min_cl, "sim_min_height_above_terrain_m": float(np.nanmin(above)),
            "sim_max_tracking_error_m": float(np.nanmax(flight.tracking_error)),
            "sim_final_position_error_m": float(flight.tracking_error[-1]),
            "sim_max_alpha_deg": float(np.rad2deg(np.nanmax(flight.alpha))),
            "sim_max_phi_deg": float(np.rad2deg(np.nanmax(np.abs(flight.phi)))),
            "sim_limit_exceedances": exceed, "sim_s": flight.sim_s, "verdict": verdict}
