"""Fly a plan in the full nonlinear 6-DoF GTM with the failure (SPEC §9, §12).

The tracking controller (built in :mod:`planner.closedloop`, which also holds wind, Dryden
turbulence and model error):

* inner loop: LQR on the 8-state linearisation [V, alpha, beta, p, q, r, phi, theta] at every
  re-trimmed node (central differences, SPEC §10), the lost surfaces removed from the inputs,
  gains scheduled in time (linear between nodes), about the scheduled trim states and controls, its
  speed error clipped at the along-track loop's clip (planner.closedloop.CLIP_V_ERROR);
* outer loop: altitude error -> flight-path (pitch) correction, with its thrust W sin(d_gamma) on
  the throttle, cross-track and heading errors -> bank correction, along-track error -> speed
  correction (all clipped), each a time constant whatever the airspeed (the gains scaled by the
  scheduled airspeed); the bank reference is clamped at 26 deg and pulled back past 27 deg of
  bank (bank-angle protection), and an alpha protection lowers the alpha and pitch references
  above max(9 deg, trim alpha + 0.3 deg);
* actuators as in NASA's simulation (SPEC §12): first-order servos of 5 Hz bandwidth, 300 deg/s
  rate limit, position limits elevator [-30, +20] deg, aileron +-20 deg; throttle in [0, 1]
  through a first-order lag of 0.5 s (our assumption: SPEC §7 gives no spool dynamics);
* the jammed surface runs at its servo rate to its jam angle and stays there.

:func:`simulate` flies a whole plan from its first node's trim, in still air with the planning
model: the idealised check. The in-flight co-simulation (:mod:`planner.inflight`) flies from
the failure itself, in wind and turbulence, with model error.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

from envelope.trim import COMMANDS, Trimmer
from models import eom
from planner.closedloop import (CLIP_PHI, DIVERGENCE_DOUBLE_S, LATERAL, PHI_SCALE_DIVERGENT, Q_SCALE, R_SCALE,
                                ClosedLoop, Corrections, Schedule)
from planner.dense import CLEARANCE_TOL_M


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
    corrections: Corrections | None = None   # what the outer loops asked, at every sample (ClosedLoop.corrections)

    def __post_init__(self):
        # the bank as an Euler angle, in (-pi, pi]: the integrated state winds on through a departure's
        # rolls (a fin-less flight reported "|phi| > 30 deg (largest 52772.9 deg)"); psi stays unwrapped,
        # a continuous heading
        phi = np.asarray(self.phi, float)
        object.__setattr__(self, "phi", np.where(np.isfinite(phi), np.angle(np.exp(1j * phi)), phi))


def lateral_divergence(A: np.ndarray) -> np.ndarray:
    """The fastest growth rate [1/s] of the lateral-directional airframe (beta, p, r, phi of the
    linearisations ``A``, (m, 8, 8)) at each node; negative where every mode decays. NaN rows
    (no trim) read as 0."""
    lat = np.nan_to_num(np.asarray(A, float)[:, LATERAL][:, :, LATERAL])
    return np.linalg.eigvals(lat).real.max(axis=1)


def lqr_schedule(trimmer: Trimmer, hist) -> np.ndarray:
    """LQR gains (m, n_in, 8) at every node; where a Riccati solve fails the neighbour's is kept.
    Where the lateral airframe diverges (:data:`planner.closedloop.DIVERGENCE_DOUBLE_S`) the bank
    is weighed at :data:`planner.closedloop.PHI_SCALE_DIVERGENT`."""
    from planner.retrim import linearise

    s = trimmer.structure
    inputs = [COMMANDS.index(c) for c in s.inputs]
    A, B = linearise(trimmer, hist)
    B = B[:, :, inputs]
    n = len(hist.t)
    Q = np.diag(1 / Q_SCALE**2)
    R = np.diag([1 / R_SCALE[c] ** 2 for c in s.inputs])
    K = np.zeros((n, len(inputs), 8))
    divergent = lateral_divergence(A) > np.log(2.0) / DIVERGENCE_DOUBLE_S
    Q_div = Q.copy()
    Q_div[6, 6] = 1 / PHI_SCALE_DIVERGENT**2
    last = None
    for i in range(n):
        try:
            P = solve_continuous_are(A[i], B[i], Q_div if divergent[i] else Q, R)
            K[i] = np.linalg.solve(R, B[i].T @ P)
            last = K[i]
        except (np.linalg.LinAlgError, ValueError):
            K[i] = last if last is not None else 0.0
    for i in range(n):
        if not np.any(K[i]) and last is not None:
            K[i] = last
    return K


def flight_from_samples(samples: np.ndarray, schedule: Schedule | None, runway_xyh=None,
                        loop: ClosedLoop | None = None, terrain=None) -> "Flight":
    """A :class:`Flight` from closed-loop samples (k, 1 + n_x), cut at touchdown near the runway
    (the first sample at or below its elevation within 3 km of the threshold) or, given the
    ``terrain``, where the aircraft first meets the ground anywhere else (1 m below it): the
    flight ends there, whatever the model would integrate afterwards."""
    ts, Xs = samples[:, 0], samples[:, 1:].T
    ends = []
    if runway_xyh is not None:
        near = np.hypot(Xs[12] - runway_xyh[0], Xs[13] - runway_xyh[1]) < 3000.0
        ends.append(np.flatnonzero(near & (Xs[8] <= runway_xyh[2])))
    if terrain is not None:
        with np.errstate(invalid="ignore", over="ignore"):
            fin = np.isfinite(Xs[12]) & np.isfinite(Xs[13]) & np.isfinite(Xs[8])
            ground = np.full(len(ts), -np.inf)
            try:
                ground[fin] = terrain.elevation(Xs[12][fin], Xs[13][fin])
            except ValueError:                         # beyond a DEM: no ground known there
                pass
            ends.append(np.flatnonzero(fin & (Xs[8] < ground - 1.0)))
    ends = [e[0] for e in ends if e.size]
    if ends:
        k = min(ends)
        Xs, ts = Xs[:, : k + 1], ts[: k + 1]
    Vs, alpha, beta = eom.wind_angles(Xs[0:3])
    pos = np.column_stack([Xs[12], Xs[13], Xs[8]])
    err = np.linalg.norm(pos - schedule.position(ts), axis=1) if schedule is not None else np.zeros(len(ts))
    with np.errstate(invalid="ignore"):
        return Flight(t=ts, x=Xs[12], y=Xs[13], h=Xs[8], V=Vs, alpha=alpha, beta=beta, phi=Xs[9], theta=Xs[10], psi=Xs[11],
                      controls=Xs[14:18].T if loop is None else loop.surfaces(Xs), tracking_error=err, sim_s=0.0)


def simulate(aircraft, failure, hist, dt: float = 0.02, t_end: float | None = None) -> Flight:
    """Fly the re-trimmed plan ``hist`` (planner.retrim.Histories) with ``failure``, from its
    first node's trim, in still air with the planning model (the idealised check)."""
    from models.failures import Failure

    f = Failure.parse(failure, aircraft.failures) if isinstance(failure, str) else failure
    trimmer = Trimmer(aircraft, f, jit=False)
    loop = ClosedLoop(aircraft, f, dt=dt)
    t0 = float(hist.t[0])
    sched = Schedule.from_histories(trimmer, hist, -t0)
    x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0], hist.theta[0]]
    g = [hist.elevator[0], hist.aileron[0], hist.rudder[0], hist.throttle[0]]
    state = loop.trimmed_state(0.0, hist.x[0], hist.y[0], hist.h[0], hist.psi[0], x8, g)
    t_run = time.perf_counter()
    samples = loop.fly(state, sched, float(sched.t[-1]) if t_end is None else t_end, np.random.default_rng(0))
    sim_s = time.perf_counter() - t_run
    first = np.r_[0.0, loop.trimmed_state(0.0, hist.x[0], hist.y[0], hist.h[0], hist.psi[0], x8, g).X]
    S = np.vstack([first, samples])
    fl = flight_from_samples(S, sched, (hist.x[-1], hist.y[-1], hist.h[-1]), loop)
    c = loop.corrections(S[: len(fl.t)], sched)
    return Flight(**{**fl.__dict__, "t": fl.t + t0, "sim_s": sim_s,
                     "corrections": Corrections(**{**c.__dict__, "t": c.t + t0})})


def loop_figures(c: Corrections | None, phi: np.ndarray) -> dict:
    """What the outer loops asked along a flight, and how well the inner loop followed (the
    samples of ``phi`` [rad], the flown bank, before any divergence): the largest bank error
    (flown minus the reference the inner loop was given) and when (at t = 0 it is the step from the
    level flight before the failure to the hold's bank), the largest flight-path, heading, bank
    and airspeed corrections, and how long the bank correction sat at its clip. Empty without
    corrections (a flight record read back from a file)."""
    if c is None:
        return {}
    n = len(phi)
    if n == 0:
        return {}

    def largest(a) -> float:
        return float(np.nanmax(np.abs(a[:n])))

    err = np.angle(np.exp(1j * (phi - c.phi_reference[:n])))
    dt = np.diff(c.t[:n], append=c.t[n - 1])
    worst = int(np.nanargmax(np.abs(err))) if np.any(np.isfinite(err)) else 0
    return {"sim_max_bank_error_deg": np.rad2deg(largest(err)), "sim_max_bank_error_at_s": float(c.t[worst]),
            "sim_max_bank_correction_deg": np.rad2deg(largest(c.d_phi)),
            "sim_max_gamma_correction_deg": np.rad2deg(largest(c.d_gamma)),
            "sim_max_heading_correction_deg": np.rad2deg(largest(c.d_heading)),
            "sim_max_speed_correction_mps": largest(c.d_V),
            "sim_bank_correction_clipped_s": float(dt[np.abs(c.d_phi[:n]) >= CLIP_PHI - 1e-9].sum())}


DIVERGED_MPS = 340.0     # an airspeed past the speed of sound: the integration has left the physics (the
                         # aerodynamic model is incompressible, SPEC §5), whatever the states still say


def diverged(h, V) -> np.ndarray:
    """Where the simulation has left the physics (per sample): altitude ``h`` or airspeed ``V``
    not finite, or ``V`` past :data:`DIVERGED_MPS`. The one rule for the assessment and for the
    flight, which plans nothing from such a state (planner.inflight)."""
    h, V = np.asarray(h, float), np.asarray(V, float)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(h) | ~np.isfinite(V) | (V > DIVERGED_MPS)


def assess(flight: Flight, terrain, clearance, aircraft) -> dict:
    """The verdict of the simulation itself: clearance flown, tracking, and the aircraft's limits
    (its trim limits' alpha and bank, :attr:`models.aircraft.Aircraft.trim_limits`, and its flown
    travel).

    An unsafe verdict names the first thing that went wrong and when (the cause an engineer
    looks for: a departure in bank at 104 s, not the absurd clearance of the diverged flight
    after it), then what followed; every figure is taken before the flight diverged."""
    alpha_max, phi_max = aircraft.trim_limits["alpha"][1], aircraft.trim_limits["phi"][1]
    travel = aircraft.flown_travel
    gone = diverged(flight.h, flight.V)
    n = max(1, int(np.argmax(gone))) if gone.any() else len(flight.t)   # the samples before any divergence
    fl = Flight(**{**flight.__dict__, **{k: getattr(flight, k)[:n] for k in
                                         ("t", "x", "y", "h", "V", "alpha", "beta", "phi", "theta", "psi",
                                          "controls", "tracking_error")}}) if n < len(flight.t) else flight
    above = fl.h - terrain.elevation(fl.x, fl.y)
    outside = clearance.outside_zone(fl.x, fl.y)
    events, exceed = [], []                                             # (time [s], what happened then)

    def first(mask, what):
        if np.any(mask):
            t = float(fl.t[int(np.argmax(mask))])
            events.append((t, what.format(t=t)))

    alpha, phi = np.nan_to_num(fl.alpha), np.abs(np.nan_to_num(fl.phi))
    if alpha.max() > alpha_max:
        exceed.append(f"alpha {np.rad2deg(alpha.max()):.1f} deg > {np.rad2deg(alpha_max):.1f} deg")
        first(alpha > alpha_max, f"limits exceeded: alpha > {np.rad2deg(alpha_max):.1f} deg from t = {{t:.1f}} s "
                                 f"(largest {np.rad2deg(alpha.max()):.1f} deg)")
    if phi.max() > phi_max:
        exceed.append(f"|phi| {np.rad2deg(phi.max()):.1f} deg > {np.rad2deg(phi_max):.0f} deg")
        first(phi > phi_max, f"limits exceeded: |phi| > {np.rad2deg(phi_max):.0f} deg from t = {{t:.1f}} s "
                             f"(largest {np.rad2deg(phi.max()):.1f} deg)")
    for j, name in enumerate(("elevator", "aileron", "rudder", "throttle")):
        lo, hi = travel[name]
        c = fl.controls[:, j] if np.ndim(fl.controls) == 2 else np.zeros(0)
        if np.any(c < lo - 1e-6) or np.any(c > hi + 1e-6):
            exceed.append(f"{name} outside its travel")
            first((c < lo - 1e-6) | (c > hi + 1e-6), f"limits exceeded: {name} outside its travel from t = {{t:.1f}} s")
    min_cl = float(above[outside].min()) if outside.any() else None
    if min_cl is not None and min_cl < clearance.h_cl - CLEARANCE_TOL_M:
        first(outside & (above < clearance.h_cl - CLEARANCE_TOL_M), f"terrain clearance flown {min_cl:.0f} m < "
                                                                    f"{clearance.h_cl:.1f} m outside the approach zone "
                                                                    "(below it from t = {t:.1f} s)")
    first(above < -1.0, "the simulated aircraft hit the terrain at t = {t:.1f} s")
    if n < len(flight.t):
        events.append((float(flight.t[n]), f"the simulation diverged at t = {float(flight.t[n]):.1f} s "
                                           "(loss of control)"))
    events.sort(key=lambda e: e[0])
    verdict = "flyable"
    if events:
        verdict = "; then ".join(w for _, w in events)
    return {**loop_figures(flight.corrections, fl.phi),
            "sim_min_clearance_m": min_cl, "sim_min_height_above_terrain_m": float(np.nanmin(above)),
            "sim_max_tracking_error_m": float(np.nanmax(fl.tracking_error)),
            "sim_final_position_error_m": float(flight.tracking_error[-1]) if n == len(flight.t) else None,
            "sim_max_alpha_deg": float(np.rad2deg(alpha.max())), "sim_max_phi_deg": float(np.rad2deg(phi.max())),
            "sim_diverged_at_s": float(flight.t[n]) if n < len(flight.t) else None,
            "sim_first_event_s": events[0][0] if events else None,
            "sim_limit_exceedances": exceed, "sim_s": flight.sim_s, "verdict": verdict}
