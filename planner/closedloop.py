"""The flown aircraft: the nonlinear 6-DoF GTM with its failure, its tracking controller, wind,
turbulence and model error, stepped piece by piece so that a plan can be flown while the next
piece is planned (SPEC §9, §12; controller described in :mod:`planner.simulate`).

State (SI), in the north-east frame of :mod:`planner.frame`:

* 0:12  the 6-DoF state of SPEC §9, with the velocity *relative to the mean wind* (a steady
  wind is a moving frame: the equations keep their form, plus -C_bn dW/dt for a wind that
  changes with altitude); latitude/longitude are not used;
* 12:14 north, east position over the ground [m];
* 14:18 grouped actuators (elevator, aileron, rudder, throttle) as flown;
* 18:18+nj the jammed segments' actuators, which run at their servo rate to the jam angle
  at the failure and stay there;
* then 8 Dryden filter states (u; v, v'; w, w'; p; q; r: MIL-F-8785C §3.7.3.2);
* then 3 integrators of the outer loops' errors (altitude, cross-track, along-track [m s]).

The outer loops are proportional-integral: wind, aerodynamic dispersion and a wrong failure
estimate all leave a steady error under proportional gains alone, because the trim the
controller schedules is the planner's, not the flown aircraft's. The integrators are
saturation-aware (conditional integration): an integrator stops while its correction is at
its clip, or while a working surface is commanded to its position limit (the speed integrator
also at a throttle stop), so that it never winds up against a stop it cannot push further.

A :class:`Schedule` is the reference the controller tracks: re-trimmed manoeuvres at nodes
(trim states, controls, LQR gains, the planned path), linear between nodes. :meth:`ClosedLoop.fly`
advances the state over a time window, with RK4 steps of ``dt`` in compiled chunks
(``Function.mapaccum``) and white noise drawn from the caller's seeded generator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from envelope.trim import COMMANDS, Structure, Trimmer
from models import eom
from models.units import DEG, G0
from planner.disturbances import Dispersion, Turbulence, Wind

# servos and the throttle's lag: the aircraft's (models.aircraft.Actuators)
# LQR (Bryson's rule): the deviation of each state and control that costs one unit -- the
# controller's design, the same for every aircraft
Q_SCALE = np.array([1.0, 2 * DEG, 2 * DEG, 5 * DEG, 5 * DEG, 5 * DEG, 5 * DEG, 5 * DEG])   # LQR state scales
R_SCALE = {"elevator": 5 * DEG, "aileron": 5 * DEG, "rudder": 5 * DEG, "throttle": 0.1}
# Where the lateral-directional airframe diverges faster than MIL-F-8785C allows even at Level 3
# (its spiral mode: time to double amplitude at least 4 s, §3.3.1.3) the ailerons are spent on
# holding it: without its fin (NASA damage case 2) the GTM doubles in 0.32 s, the LQR's aileron
# gains were -47 on beta against -1.9 on phi, the bank was flown up to 22 deg off its reference,
# and the heading loop above sat at its 10 deg clip a tenth of the time, oscillating (docs/failures.md).
# There the bank is weighed as the sideslip is, at half the 4 deg that the bank reference keeps
# inside the aircraft's limit (PHI_REF_INSIDE_DEG below): errors of 3.5 deg at most, no clip.
DIVERGENCE_DOUBLE_S = 4.0
PHI_SCALE_DIVERGENT = 2 * DEG
LATERAL = [2, 3, 5, 6]            # beta, p, r, phi of the 8 closed-loop states
# Outer loops, designed as first-order time constants so that they behave the same at every
# airspeed (a flight-path correction d_gamma moves the altitude at V d_gamma, a heading correction
# the cross-track position at V d_psi, and a bank correction d_phi turns at g d_phi / V): the
# altitude and cross-track corrections are error / (V T), the bank correction is
# V d_psi / (g T_PSI), with V the scheduled airspeed. At 50 m/s these are the gains of the
# former fixed design (0.004 rad/m, 1 rad/rad); at the F-16's 100-130 m/s those fixed gains made
# the cross-track loop twice as fast and the heading loop beneath it twice as slow, an underdamped
# pair (with the integrator, unstable at 130 m/s: tests/test_controller.py), and the F-16 flew
# scenarios/f16.toml 295 m off its plan (speed-scaled: 63 m).
T_H, T_Y, T_PSI = 5.0, 5.0, 50.0 / G0            # altitude, cross-track, heading loop time constants [s]
T_X = 20.0                                       # along-track: a speed correction of along / T_X [(m/s)/m]
# Integral action: integral time four times each proportional loop's time constant (so 20 s on
# altitude and cross-track, 80 s along track). It is not free: on a 10 m cross-track step it raises
# the overshoot from 0.25 to 0.6 of the step (tests/test_controller.py), the price of holding the
# path against dispersion. Each rate turns the integrated error [m s] into an equivalent error [m].
I_H, I_Y, I_X = 1 / (4 * T_H), 1 / (4 * T_Y), 1 / (4 * T_X)   # 1/s

CLIP_H, CLIP_Y, CLIP_X = 3 * DEG, 20 * DEG, 5.0                # the corrections' clips (gamma, heading, V)
CLIP_PHI = 10 * DEG                                          # the bank correction's clip
# The inner loop's speed error is clipped as the along-track loop's speed correction is (CLIP_X): the
# LQR is a design for small deviations, and a hold chosen at the failure may lie far from the speed
# flown then. With the left elevator pair jammed at -10.9 deg at 66 m/s, its hold at 47 m/s (the
# left-elevator campaign's case 13), the unclipped 19 m/s asked the working pair for a nose-up pitch
# on top of the jam's: q 80 deg/s, alpha 13.0 deg at 0.4 s, past the 10.5 deg limit. Clipped, alpha
# stays under 7 deg (tests/test_controller.py). A speed error within the clip is flown as before.
CLIP_V_ERROR = CLIP_X
# The heading loop's bank correction comes with the body rates of the turn it asks for
# (turn_rates): a bank reference offset with the trim's own rates kept asks the inner loop for a
# bank without its turn, which no steady flight has. With a rudder the LQR trades the two; with
# the ailerons as the one lateral control (NASA damage case 2, the vertical tail off) that trade
# diverged in bank from 6 s after the failure, |phi| > 30 deg at 16.6 s (tests/test_controller.py).
COORDINATED_TURN = True
# The altitude loop's flight-path correction is a pitch-attitude offset; alone, at the scheduled
# throttle, the inner loop holds the speed and the angle of attack against it and gives little of
# the flight path asked for. The throttle therefore carries the thrust the correction needs at
# constant speed, W sin(d_gamma) (the flight-path equation, T - D - W sin(gamma) = m dV/dt; the
# total-energy feedforward of Lambregts, AIAA 83-2239): the thrust sets the energy rate, the
# pitch its split. Without it, NASA damage case 5 (left elevator off) with +9.5 % on the
# longitudinal build-ups flew 85 % of its descent at the -3 deg clip, 57 m above its final approach
# at the threshold, and touched down 550 m long (the damage campaign's case 6).
GAMMA_FEEDFORWARD = True
ALONG_SHIFT_MAX_M = 500.0         # the altitude reference follows the path this far along from the clock's point
N_INT = 3
PHI_REF_INSIDE_DEG = 4.0          # bank reference clamp, this far inside the aircraft's bank limit (GTM: 26 deg)
ALPHA_PROTECT_INSIDE_DEG = 1.5    # alpha protection's lowest onset, this far below its alpha limit (GTM: 9 deg)
# Bank-angle protection (as a fly-by-wire normal law's: past an onset the bank reference is pulled
# back in proportion to the excess): where gusts roll the aircraft past PHI_PROTECT_INSIDE_DEG inside
# its bank limit (GTM: 27 deg), the reference is lowered by K_PHI times the excess. Without it, NASA
# damage case 4 (left wing tip off) planned at 24.8 deg of bank flew 1.9 deg (std) off its reference
# in moderate turbulence, and 30.6 deg at most, past the 30 deg limit (the damage campaign's case 2;
# cases 10 and 1: 30.1 and 29.6 deg). With K_PHI = 6, the alpha protection's gain: 28.2, 27.3, 28.3 deg
PHI_PROTECT_INSIDE_DEG = 3.0
K_PHI = 6.0
K_ALPHA = 6.0                                    # alpha protection's gain on the excess [rad/rad]
ALPHA_PROTECT_MARGIN = 0.3 * DEG                 # onset above the scheduled trim alpha
GROUP_NAMES = ("elevator", "aileron", "rudder", "throttle")
THROTTLE = GROUP_NAMES.index("throttle")
N_TURB = 8
CHUNK = 50                                       # RK4 steps per compiled call
TAU_MIN_STEPS = 1.0                              # the gust filters' shortest time constant, in steps


def turn_rates(xr, phi, V):
    """The change of the body rates (p, q, r) [rad/s] from the trim reference ``xr`` (V, alpha,
    beta, p, q, r, phi, theta) to the steady turn at bank ``phi``: the turn rate changes as the
    level coordinated turn's, psidot = g tan(phi) / V, and a steady turn's body rates are
    p = -psidot sin(theta), q = psidot sin(phi) cos(theta), r = psidot cos(phi) cos(theta) (the Euler
    kinematic equations with phi and theta constant: Stevens & Lewis, Aircraft Control and
    Simulation, the kinematic equations of ch. 1 and the coordinated turn of ch. 3). The trim's own
    turn rate is read from its rates, psidot = (q sin(phi) + r cos(phi)) / cos(theta); at its own
    bank the change is zero. CasADi (numbers give a DM)."""
    phi0, theta = xr[6], xr[7]
    psidot0 = (xr[4] * ca.sin(phi0) + xr[5] * ca.cos(phi0)) / ca.cos(theta)
    psidot1 = psidot0 + G0 / V * (ca.tan(phi) - ca.tan(phi0))
    return ca.vertcat(-(psidot1 - psidot0) * ca.sin(theta),
                      (psidot1 * ca.sin(phi) - psidot0 * ca.sin(phi0)) * ca.cos(theta),
                      (psidot1 * ca.cos(phi) - psidot0 * ca.cos(phi0)) * ca.cos(theta))


def loop_speed(V_scheduled):
    """The outer loops' speed scale: the scheduled airspeed (not the flown one, which gusts
    move), floored at 1 m/s."""
    return ca.fmax(V_scheduled, 1.0)


@dataclass(frozen=True, eq=False)
class Schedule:
    """Reference nodes: times t (m,), gains K (m, n_in, 8), trim states x8 (m, 8), grouped
    controls g (m, 4), path (m, 5) = north, east, h, unwrapped heading, ground speed."""

    t: np.ndarray
    K: np.ndarray
    x8: np.ndarray
    g: np.ndarray
    path: np.ndarray

    @classmethod
    def from_histories(cls, trimmer: Trimmer, hist, t_offset: float = 0.0) -> "Schedule":
        from planner.simulate import lqr_schedule

        t = np.asarray(hist.t, float) + t_offset
        K = lqr_schedule(trimmer, hist)
        x8 = np.column_stack([hist.V, hist.alpha, hist.beta, hist.p, hist.q, hist.r, hist.phi, hist.theta])
        g = np.column_stack([hist.elevator, hist.aileron, hist.rudder, hist.throttle])
        path = np.column_stack([hist.x, hist.y, hist.h, np.unwrap(hist.psi), hist.V * np.cos(hist.gamma)])
        # a manoeuvre the re-trim could not trim has no feedforward and no gains: the controller
        # flies between its trimmed neighbours instead of being fed NaN (a NaN feedforward drove a
        # flown elevator to its stop and the aircraft into a spin); the dense checks report it
        trimmed = np.isfinite(K.reshape(len(t), -1)).all(axis=1) & np.isfinite(x8).all(axis=1) \
            & np.isfinite(g).all(axis=1) & np.isfinite(path).all(axis=1)
        if not trimmed.any():
            raise ValueError("no manoeuvre of the schedule could be trimmed: nothing to fly")
        t, K, x8, g, path = t[trimmed], K[trimmed], x8[trimmed], g[trimmed], path[trimmed]
        keep = np.r_[True, np.diff(t) > 1e-9]
        return cls(t[keep], K[keep], x8[keep], g[keep], path[keep])

    def with_path(self, t, states) -> "Schedule":
        """This schedule with reference points added at times ``t`` (inside its span) whose
        position and heading are ``states`` (m, 4: north, east, h, heading): a piece's collocation
        polynomials, the path its dense checks verified. The gains, trim, controls and ground speed
        there blend linearly from node to node, as the loop flies them anyway; only the position
        reference is no longer the chord between two nodes (20-40 s apart on a segment of paper.toml,
        where the chord was up to 130 m off the planned arc and the controller tracked the chord)."""
        t, states = np.asarray(t, float), np.asarray(states, float)
        new = (t > self.t[0]) & (t < self.t[-1]) & (np.abs(t[:, None] - self.t[None, :]).min(axis=1) > 1e-6)
        if not new.any():
            return self
        t, states = t[new], states[new]
        T = np.r_[self.t, t]
        order = np.argsort(T, kind="stable")

        def blend(A):
            A2 = A.reshape(len(self.t), -1)
            extra = np.column_stack([np.interp(t, self.t, A2[:, j]) for j in range(A2.shape[1])])
            return np.vstack([A2, extra])[order].reshape(len(T), *A.shape[1:])

        psi = np.interp(t, self.t, self.path[:, 3])
        psi_poly = states[:, 3] + 2 * np.pi * np.round((psi - states[:, 3]) / (2 * np.pi))
        extra = np.column_stack([states[:, :3], psi_poly, np.interp(t, self.t, self.path[:, 4])])
        return Schedule(T[order], blend(self.K), blend(self.x8), blend(self.g), np.vstack([self.path, extra])[order])

    def rows(self) -> np.ndarray:
        """(m, n_ref) reference rows: K row-major, x8, g, path."""
        return np.hstack([self.K.reshape(len(self.t), -1), self.x8, self.g, self.path])

    def position(self, t) -> np.ndarray:
        """Planned (north, east, h) at times t (held beyond the ends)."""
        t = np.atleast_1d(np.asarray(t, float))
        return np.column_stack([np.interp(t, self.t, self.path[:, j]) for j in range(3)])


@dataclass(frozen=True)
class Corrections:
    """The outer loops' corrections along a flight (:meth:`ClosedLoop.corrections`) at times
    ``t`` [s]; each field's unit and meaning in :data:`CORRECTION_FIELDS`."""

    t: np.ndarray
    d_gamma: np.ndarray
    d_heading: np.ndarray
    d_V: np.ndarray
    d_phi: np.ndarray
    phi_reference: np.ndarray
    phi_scheduled: np.ndarray


CORRECTION_FIELDS = {"d_gamma": ("rad", "flight-path correction (altitude loop)"),
                     "d_heading": ("rad", "heading correction (cross-track loop)"),
                     "d_V": ("m s-1", "airspeed correction (along-track loop)"),
                     "d_phi": ("rad", "bank correction (heading loop, clipped at CLIP_PHI)"),
                     "phi_reference": ("rad", "the bank the inner loop was given: scheduled + d_phi, clamped"),
                     "phi_scheduled": ("rad", "the schedule's bank (its trims, interpolated)")}


@dataclass
class FlownState:
    """The flown aircraft at time ``t``: the closed-loop state vector (see module docstring)."""

    t: float
    X: np.ndarray


def _servo(actuators, group: str, command, position):
    """A surface servo's rate: first order on the error, rate limited (the aircraft's actuators)."""
    rate = actuators.rate[group]
    return ca.fmin(ca.fmax(actuators.bandwidth[group] * (command - position), -rate), rate)


def inside(limit: float, by_deg: float) -> float:
    """``by_deg`` degrees inside a limit [rad], in whole degrees first (the GTM's 26 and 9 deg exactly)."""
    return (round(limit / DEG, 9) - by_deg) * DEG


class ClosedLoop:
    """One flown aircraft: ``failure`` (the true one), ``wind``, ``turbulence``, ``dispersion``;
    ``terrain`` (optional) gives the turbulence its height above the ground (MIL-F-8785C's
    low-altitude model is of the height above ground level; without it, the altitude)."""

    def __init__(self, aircraft, failure, wind: Wind = Wind(), turbulence: Turbulence = Turbulence(),
                 dispersion: Dispersion = Dispersion(), dt: float = 0.02, terrain=None):
        from models.failures import Failure

        f = Failure.parse(failure, aircraft.failures) if isinstance(failure, str) else failure
        self.failure, self.wind, self.turbulence, self.dispersion, self.dt = f, wind, turbulence, dispersion, dt
        self.terrain = terrain
        self.structure = s = Structure.of(f, aircraft.layout)
        self.model = aircraft.with_damage(f.damage_case)
        self.inputs = [COMMANDS.index(c) for c in s.inputs]
        self.n_in = len(self.inputs)
        self.nj = len(f.jams)
        self.n_x = 18 + self.nj + N_TURB + N_INT
        self.i_int = 18 + self.nj + N_TURB             # first integrator state
        self.n_ref = self.n_in * 8 + 8 + 4 + 5
        self.xdot, self._step, self._chunk, self._loops = self._build()
        self._jacobians = None

    # -- the closed loop, symbolically
    def _build(self):
        f, dt, n_in, nj = self.failure, self.dt, self.n_in, self.nj
        X = ca.SX.sym("X", self.n_x)
        T = ca.SX.sym("t")
        P = ca.SX.sym("P", 2 + 2 * self.n_ref + 6)
        eta = ca.SX.sym("eta", 4)                       # unit white noise (u, v, w, p), held over a step
        ta, tb = P[0], P[1]
        refA, refB = P[2: 2 + self.n_ref], P[2 + self.n_ref: 2 + 2 * self.n_ref]
        su, sv, sw, Lu, Lv, Lw = (P[2 + 2 * self.n_ref + i] for i in range(6))
        lam_t = (T - ta) / ca.fmax(tb - ta, 1e-9)
        lam = ca.fmin(ca.fmax(lam_t, 0.0), 1.0)
        ref = refA + lam * (refB - refA)
        Kt = ca.reshape(ref[: n_in * 8], 8, n_in).T
        xr = ref[n_in * 8: n_in * 8 + 8]
        gr = ref[n_in * 8 + 8: n_in * 8 + 12]
        pA, pB = refA[n_in * 8 + 12:], refB[n_in * 8 + 12:]
        # past the last node (fly() passes the last two rows) the reference point goes on down the
        # last chord at its pace, the last manoeuvre held: a flight that reaches the threshold late
        # or high touches down beyond it, where the aircraft flying on would
        pr = ref[n_in * 8 + 12:] + ca.fmax(lam_t - 1.0, 0.0) * ca.vertcat(pB[0:3] - pA[0:3], 0, 0)
        va, w = X[0:3], X[3:6]                          # air-relative body velocity, body rates
        h, phi, theta, psi = X[8], X[9], X[10], X[11]
        xn, ye, act = X[12], X[13], X[14:18]
        jact = X[18:18 + nj]
        tz = X[18 + nj:18 + nj + N_TURB]
        xi = X[self.i_int:self.i_int + N_INT]
        V, alpha, beta = eom.wind_angles(va)
        C_bn = eom.dcm_body_from_ned(phi, theta, psi)
        v_air_ned = ca.mtimes(C_bn.T, va)
        Wn, We = self.wind.expr(h)
        # --- Dryden gusts (body axes), unit-intensity noise: u: K/(1+tau s), K = s sqrt(2L/V);
        # v, w: K (1 + sqrt3 tau s)/(1 + tau s)^2, K = s sqrt(L/V); p, q, r: MIL-F-8785C forms
        Vg = ca.fmax(V, 10.0)
        # a gust filter faster than the step is neither resolved nor stable under RK4 (|lambda dt| >
        # 2.8): near the ground the Froude-scaled L_w = h n reaches 0.17 m, tau 3 ms. Its time
        # constants are floored at the step, which keeps each gust's variance (the Dryden forms'
        # sigma does not depend on tau) and cuts only what the step cannot carry
        tau_min = TAU_MIN_STEPS * dt
        tu, tv, tw = (ca.fmax(L / Vg, tau_min) for L in (Lu, Lv, Lw))
        ug = tz[0]
        vg = sv * ca.sqrt(tv) * (tz[1] + math.sqrt(3) * tv * tz[2])
        wg = sw * ca.sqrt(tw) * (tz[3] + math.sqrt(3) * tw * tz[4])
        span = self.model.span
        tp, tq, tr = 4 * span / (math.pi * Vg), 4 * span / (math.pi * Vg), 3 * span / (math.pi * Vg)
        kp = math.sqrt(math.pi) * sw * ca.sqrt(0.8 / Vg) * (math.pi / (4 * span)) ** (1 / 6) / ca.fmax(Lw, 1.0) ** (1 / 3)
        pg = tz[5]
        qg = (wg - tz[6]) / (Vg * tq)
        rg = -(vg - tz[7]) / (Vg * tr)
        tz_dot = ca.vertcat(
            (-tz[0] + su * ca.sqrt(2 * tu) * eta[0]) / tu,
            tz[2], (eta[1] - 2 * tv * tz[2] - tz[1]) / tv**2,
            tz[4], (eta[2] - 2 * tw * tz[4] - tz[3]) / tw**2,
            (-tz[5] + kp * eta[3]) / tp,
            (wg - tz[6]) / tq,
            (vg - tz[7]) / tr)
        # --- outer loops (positions over the ground; heading of the air-relative velocity, as planned)
        err_n, err_e = pr[0] - xn, pr[1] - ye
        c_, s_ = ca.cos(pr[3]), ca.sin(pr[3])
        along, cross = c_ * err_n + s_ * err_e, -s_ * err_n + c_ * err_e
        # the altitude error is the path's at the aircraft's along-track place, not at the clock's:
        # behind the clock on a descent, the clock's point is lower than the path where the aircraft
        # is, and a loop tracking it flies under the path by along x slope (200 m behind on a -4 deg
        # final: 14 m low). Slope: the chord between the two reference rows (2 s apart on a piece's
        # path); the shift clipped at ALONG_SHIFT_MAX_M.
        slope = (pB[2] - pA[2]) / ca.fmax(ca.sqrt((pB[0] - pA[0]) ** 2 + (pB[1] - pA[1]) ** 2), 1.0)
        err_h = pr[2] - slope * ca.fmin(ca.fmax(along, -ALONG_SHIFT_MAX_M), ALONG_SHIFT_MAX_M) - h
        V_sched = loop_speed(xr[0])
        raw = [(err_h + I_H * xi[0]) / (V_sched * T_H), (cross + I_Y * xi[1]) / (V_sched * T_Y),
               (along + I_X * xi[2]) / T_X]
        clip = [CLIP_H, CLIP_Y, CLIP_X]
        d_gamma, d_head, d_V = (ca.fmin(ca.fmax(r, -c), c) for r, c in zip(raw, clip))
        psi_cmd = pr[3] + d_head
        track = ca.atan2(v_air_ned[1], v_air_ned[0])
        d_psi = ca.atan2(ca.sin(psi_cmd - track), ca.cos(psi_cmd - track))
        d_phi = ca.fmin(ca.fmax(V_sched * d_psi / (G0 * T_PSI), -CLIP_PHI), CLIP_PHI)
        x8 = ca.vertcat(V, alpha, beta, w[0], w[1], w[2], phi, theta)
        r_ = xr + ca.vertcat(d_V, 0, 0, 0, 0, 0, d_phi, d_gamma)
        lim = self.model.trim_limits                       # the aircraft's bank and alpha limits
        phi_ref_max = inside(lim["phi"][1], PHI_REF_INSIDE_DEG)
        alpha_protect = inside(lim["alpha"][1], ALPHA_PROTECT_INSIDE_DEG)
        r_[6] = ca.fmin(ca.fmax(r_[6], -phi_ref_max), phi_ref_max)
        phi_over = ca.fmax(ca.fabs(phi) - inside(lim["phi"][1], PHI_PROTECT_INSIDE_DEG), 0.0)
        r_[6] = r_[6] - K_PHI * ca.sign(phi) * phi_over
        if COORDINATED_TURN:
            r_[3:6] = xr[3:6] + turn_rates(xr, r_[6], V_sched)
        over = ca.fmax(alpha - ca.fmax(alpha_protect, xr[1] + ALPHA_PROTECT_MARGIN), 0.0)
        r_[1] = r_[1] - K_ALPHA * over
        r_[7] = r_[7] - K_ALPHA * over
        dx = x8 - r_
        dx[0] = ca.fmin(ca.fmax(dx[0], -CLIP_V_ERROR), CLIP_V_ERROR)
        du = -ca.mtimes(Kt, dx)
        # --- the aircraft: aerodynamics see the air-relative velocity less the gusts
        u20 = self.model.layout.vector(act, jact if nj else ca.DM(), f.jams)
        x12 = X[0:12]
        xa = ca.vertcat(va - ca.vertcat(ug, vg, wg), w - ca.vertcat(pg, qg, rg), X[6:12])
        disp = self.dispersion
        F, M = self.model.forces(x12, u20, xa, None if disp.nominal else disp.coefficient_scale(),
                                 None if disp.nominal else 1.0 + disp.control)
        cmd = [gr[i] for i in range(4)]
        for j, i in enumerate(self.inputs):
            cmd[i] = gr[i] + du[j]
        # acceleration feedforward: the scheduled trims are steady, and between two nodes of
        # different speeds the thrust for m dV/dt is in none of them; without it the inner loop
        # trades height for speed (paper.toml's approach, 40 -> 48 m/s in its last 25 s, touched
        # down 8 m low and 118 m short in still air). The throttle adds m dV/dt over the thrust's
        # sensitivity along the air-relative velocity, as the aircraft flies now
        if THROTTLE in self.inputs:
            V_dot = (refB[n_in * 8] - refA[n_in * 8]) / ca.fmax(tb - ta, 1e-9) * (lam_t <= 1.0)
            dF = ca.dot(ca.jacobian(F, act[THROTTLE]), va) / ca.fmax(V, 1.0)
            thrust = self.model.mass * (V_dot + (G0 * ca.sin(d_gamma) if GAMMA_FEEDFORWARD else 0.0))
            cmd[THROTTLE] = cmd[THROTTLE] + thrust / ca.fmax(dF, 1.0)
        act_dot = []
        servo = self.model.actuators
        sat_surface, sat_throttle = ca.SX(0), ca.SX(0)
        for i, name in enumerate(GROUP_NAMES):
            lo, hi = self.model.flown_travel[name]
            c = ca.fmin(ca.fmax(cmd[i], lo), hi)
            if name == "throttle":
                sat_throttle = ca.fabs(cmd[i] - c) > 0
            elif i in self.inputs:
                sat_surface = ca.fmax(sat_surface, ca.fabs(cmd[i] - c) > 0)
            if name == "throttle":
                act_dot.append((c - act[i]) / servo.throttle_tau_s)
            elif i in self.inputs:
                act_dot.append(_servo(servo, name, c, act[i]))
            else:
                act_dot.append(ca.SX(0))                  # the lost group's command goes nowhere
        jam = [v for _, v in f.jams]
        jact_dot = [_servo(servo, self.model.layout.group_of(seg), jam[k], jact[k])
                    for k, (seg, _) in enumerate(f.jams)]
        xd = eom.rigid_body(x12, F, M, self.model.mass, self.model.J)
        h_dot = xd[8]
        if self.wind.shear_mps_per_km:                   # -C_bn dW/dt, dW/dt = dW/dh h_dot
            a = math.radians(self.wind.from_deg)
            dW = -self.wind.shear_mps_per_km / 1000.0 * h_dot * ca.vertcat(math.cos(a), math.sin(a), 0)
            xd = ca.vertcat(xd[0:3] - ca.mtimes(C_bn, dW), xd[3:])
        # conditional integration: frozen at a clip or while a working surface is at its stop; the
        # speed integrator also while the throttle is (idle descents sit at throttle 0)
        frozen = [sat_surface, sat_surface, ca.fmax(sat_surface, sat_throttle)]
        xi_dot = ca.vertcat(*(e * (1 - fz) * (ca.fabs(r) < c)
                              for e, r, c, fz in zip((err_h, cross, along), raw, clip, frozen)))
        Xd = ca.vertcat(xd, v_air_ned[0] + Wn, v_air_ned[1] + We, ca.vertcat(*act_dot),
                        *(jact_dot or []), tz_dot, xi_dot)
        fct = ca.Function("closed_loop", [X, T, P, eta], [Xd])
        k1 = fct(X, T, P, eta)
        k2 = fct(X + dt / 2 * k1, T + dt / 2, P, eta)
        k3 = fct(X + dt / 2 * k2, T + dt / 2, P, eta)
        k4 = fct(X + dt * k3, T + dt, P, eta)
        step = ca.Function("rk4", [X, T, P, eta], [X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), T + dt])
        chunk = step.mapaccum("chunk", CHUNK, [0, 1], [0, 1])
        # the outer loops' corrections and the bank reference the inner loop was given (diagnostics)
        loops = ca.Function("outer_loops", [X, T, P], [ca.vertcat(d_gamma, d_head, d_V, d_phi, r_[6], xr[6])])
        return fct, step, chunk, loops

    # -- initial states
    def trimmed_state(self, t: float, north: float, east: float, h: float, track: float, x8, g,
                      jam_now: np.ndarray | None = None) -> FlownState:
        """The closed-loop state of a trim (x8 = V, alpha, beta, p, q, r, phi, theta; grouped
        controls g) flying along ``track`` (the heading of its air-relative velocity)."""
        V0, a0, b0, p, q, r, ph, th = (float(v) for v in x8)
        X = np.zeros(self.n_x)
        X[0:3] = eom.body_velocity(V0, a0, b0)
        X[3:6] = p, q, r
        v0 = np.array(ca.mtimes(eom.dcm_body_from_ned(ph, th, 0.0).T, X[0:3])).ravel()
        X[8], X[9], X[10], X[11] = h, ph, th, track - np.arctan2(v0[1], v0[0])
        X[12], X[13] = north, east
        X[14:18] = g
        if self.nj:
            X[18:18 + self.nj] = [v for _, v in self.failure.jams] if jam_now is None else jam_now
        return FlownState(t, X)

    def jam_segments_at(self, g) -> np.ndarray:
        """Values of the jammed segments under grouped controls g (before the jam)."""
        out = []
        for seg, _ in self.failure.jams:
            val = 0.0
            for k, (_, segs) in enumerate(self.model.layout.groups.items()):
                for s, sign in segs:
                    if s == seg:
                        val = sign * float(g[k])
            out.append(val)
        return np.array(out)

    def surfaces(self, X: np.ndarray) -> np.ndarray:
        """Grouped surfaces as flown (k, 4) from states X (n_x, k): a jammed group shows its
        jammed segments' actuators (their group command goes nowhere)."""
        g = np.array(X[14:18], float).T.copy()
        for j, (seg, _) in enumerate(self.failure.jams):
            for k, (_, segs) in enumerate(self.model.layout.groups.items()):
                for s_, sign in segs:
                    if s_ == seg and k not in self.inputs:
                        g[:, k] = sign * np.asarray(X[18 + j])
        return g

    # -- flying
    def parameters(self, schedule: Schedule, i: int, j: int, h: float,
                   turbulence: Turbulence | None = None) -> np.ndarray:
        """The compiled loop's parameter vector between schedule nodes i and j at altitude h, in this
        loop's turbulence (or ``turbulence``'s: planner.gust_response's design turbulence)."""
        rows = schedule.rows()
        turbulence = (turbulence or self.turbulence).parameters(h, self.model.dynamic_scale)
        return np.r_[schedule.t[i], schedule.t[j], rows[i], rows[j], turbulence]

    def fly(self, state: FlownState, schedule: Schedule, t_end: float, rng: np.random.Generator) -> np.ndarray:
        """Advance ``state`` (in place) to ``t_end`` under ``schedule``; returns the samples
        (k, 1 + n_x): time and state after every step."""
        dt, out = self.dt, []
        ts = schedule.t
        level = self.turbulence.level
        eps = 1e-6 * dt                          # the clock accumulates rounding: a node within eps is reached
        while state.t < t_end - eps:
            i = int(np.clip(np.searchsorted(ts, state.t + eps, side="right") - 1, 0, len(ts) - 1))
            j = min(i + 1, len(ts) - 1)
            t_next = ts[j] if j > i else t_end
            seg_end = min(t_end, max(t_next, state.t + dt))
            # past the last node: its last two rows, the last chord extrapolated (see _build)
            P = self.parameters(schedule, i if j > i else max(i - 1, 0), j, self.height_above_ground(state.X))
            n = max(int(round((seg_end - state.t) / dt)), 1)
            X, t = state.X, state.t
            while n > 0:
                m = CHUNK if n >= CHUNK else 1
                noise = rng.standard_normal((4, m)) / np.sqrt(dt) if level != "none" else np.zeros((4, m))
                if m == CHUNK:
                    Xs, Ts = self._chunk(X, t, P, noise)
                    Xs, Ts = np.array(Xs), np.array(Ts).ravel()
                else:
                    Xn, Tn = self._step(X, t, P, noise)
                    Xs, Ts = np.array(Xn), np.array(Tn).ravel()
                out.append(np.vstack([Ts[None, :], Xs]).T)
                X, t = Xs[:, -1], float(Ts[-1])
                n -= m
                if not np.all(np.isfinite(X)) or X[8] < -1000.0:
                    state.X, state.t = X, t
                    return np.vstack(out)
            state.X, state.t = X, t
        return np.vstack(out) if out else np.zeros((0, 1 + self.n_x))

    def corrections(self, samples: np.ndarray, schedule: Schedule) -> "Corrections":
        """What the outer loops asked of the inner loop along flown ``samples`` (k, 1 + n_x, as
        :meth:`fly` returns them) under ``schedule``: the flight-path, heading, airspeed and bank
        corrections, the bank reference given to the inner loop (the schedule's, corrected, clamped
        :data:`PHI_REF_INSIDE_DEG` inside the bank limit) and the schedule's own bank. The same
        expressions the loop flies (its compiled outer loops), evaluated after the fact."""
        samples = np.atleast_2d(np.asarray(samples, float))
        ts, eps = schedule.t, 1e-6 * self.dt
        # each sample at its own time, in the node interval that holds it (as fly() picks it); the
        # parameters built once per interval, the compiled loops evaluated once for all samples
        i = np.clip(np.searchsorted(ts, samples[:, 0] + eps, side="right") - 1, 0, len(ts) - 1)
        P = np.empty((len(samples), 2 + 2 * self.n_ref + 6))
        for k in np.unique(i):
            rows = i == k
            j = min(k + 1, len(ts) - 1)
            P[rows] = self.parameters(schedule, k if j > k else max(k - 1, 0), j, float(samples[rows][0, 9]))
        out = np.array(self._loops.map(len(samples))(samples[:, 1:].T, samples[:, 0][None, :], P.T)).T
        return Corrections(samples[:, 0], *out.T)

    def jacobians(self, X, t: float, P, eta) -> tuple:
        """The loop's exact Jacobians (d xdot / d X, d xdot / d eta) at (X, t, P, eta), built on
        first use (planner.gust_response)."""
        if self._jacobians is None:
            Xs, Es = ca.SX.sym("X", self.n_x), ca.SX.sym("eta", 4)
            Ts, Ps = ca.SX.sym("t"), ca.SX.sym("P", 2 + 2 * self.n_ref + 6)
            f = self.xdot(Xs, Ts, Ps, Es)
            self._jacobians = ca.Function("closed_loop_jacobians", [Xs, Ts, Ps, Es],
                                          [ca.jacobian(f, Xs), ca.jacobian(f, Es)])
        return self._jacobians(X, t, P, eta)

    def height_above_ground(self, X) -> float:
        """[m] the turbulence's height: above the terrain beneath (outside a DEM, or without
        terrain: the altitude)."""
        if self.terrain is None or not np.all(np.isfinite(X[[8, 12, 13]])):
            return float(X[8])
        try:
            return float(X[8] - float(np.asarray(self.terrain.elevation(X[12], X[13])).ravel()[0]))
        except ValueError:                       # beyond a DEM: no ground known there
            return float(X[8])

    def airspeed(self, X) -> np.ndarray:
        return np.linalg.norm(np.atleast_2d(X)[:, 0:3], axis=1)
