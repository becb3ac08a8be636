"""How the flown aircraft answers turbulence at a steady manoeuvre: the tracking controller's closed
loop linearised, its stationary covariance in Dryden turbulence, and how often the 6-DoF verdict's
limits would be passed (issue 11: the verdict must not be easier than the world).

Why: a failure can leave an aircraft that trims and holds its manoeuvres in still air and cannot be
held in real air. Without its fin (NASA damage case 2, SPEC §11) the GTM's lateral airframe diverges,
doubling in 0.15-0.22 s, and the one lateral control left holds the sideslip and the bank together.
Flown from the trim of its own hold in light turbulence, it passed 30 deg of bank 0.4-20 s later in
most seeds, and held in still air (docs/failures.md). Nothing in the envelope says so: every manoeuvre
of it trims.

Method (a linear covariance analysis of the loop as flown):

* The closed loop of :class:`planner.closedloop.ClosedLoop` (the airframe of SPEC §9, the LQR inner
  loop and the outer loops, the servos of SPEC §12, the Dryden shaping filters of MIL-F-8785C
  §3.7.3.2 driven by unit-intensity white noise eta) is linearised exactly (CasADi's symbolic
  Jacobian) about a scheduled, re-trimmed manoeuvre: dx/dt = A x + G eta. States that nothing
  depends on (latitude, longitude; a lost or jammed group's command) are left out.
* Where A is stable, the state's stationary covariance S solves A S + S A' + G G' = 0 (Lyapunov;
  the flown noise is the same unit intensity, N(0, 1/dt) held over each step).
* The bank phi and the angle of attack alpha are linear outputs c x of it, with sigma = sqrt(c S c')
  and, since the noise does not reach them directly (c G = 0), sigma_dot = sqrt(c A S A' c').
  A stationary Gaussian process crosses a level m upward at the mean rate
  nu(m) = sigma_dot / (2 pi sigma) exp(-m^2 / (2 sigma^2)) (S. O. Rice, "Mathematical analysis of
  random noise", Bell System Technical Journal 23-24, 1944-45; the exceedance rate of gust-load
  analysis, N(y) = N0 exp(-y^2 / 2 sigma^2)). The rate of passing the verdict's limits
  (:func:`planner.simulate.assess`: |phi| and the upper alpha of ``trim_limits``) is the sum over
  their levels, and the probability of passing one within an exposure T is 1 - exp(-nu T)
  (crossings as a Poisson stream: the same approximation).
* The gust inputs are independent, so the bank's variance splits into their shares (one Lyapunov
  solve each): without its fin the GTM's bank spread is the side gusts' (99.8-100 %), which the
  airframe no longer weathercocks into and the ailerons answer by banking.

It is linear and Gaussian: it says whether the loop holds the manoeuvre in small gusts, not what a
saturated surface or a departure does after the first exceedance. The flight judges that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from planner.closedloop import ClosedLoop, Schedule
from planner.disturbances import Turbulence

DESIGN_TURBULENCE = "moderate"   # the air the planner assumes ([planner] design_turbulence): MIL-F-8785C's
                                 # intensity exceeded with probability 1e-3 (planner.disturbances), the air of
                                 # every campaign here; "none" turns the check off
EXPOSURE_S = 600.0               # the time a manoeuvre is held for in the probability below
P_MAX = 0.01                     # largest accepted probability of passing a limit within EXPOSURE_S
PHI, ALPHA_U, ALPHA_W = 9, 0, 2  # closed-loop state indices: bank; body velocity u, w (alpha = atan2(w, u))
GUSTS = ("longitudinal (u)", "side (v)", "vertical (w)", "rolling (p)")   # the loop's noise inputs eta, in order


@dataclass(frozen=True)
class GustResponse:
    """The closed loop's stationary answer to the design turbulence at one manoeuvre (SI inside,
    degrees in the names). ``stationary`` False: the linearised loop is not asymptotically stable
    there (no stationary covariance; sigmas and rates NaN)."""

    level: str
    V_mps: float
    gamma_deg: float
    psidot_degps: float
    h_m: float
    stationary: bool
    slowest_decay_per_s: float       # the largest real part of the closed loop's eigenvalues [1/s] (< 0: stable)
    sigma_phi_deg: float
    sigma_alpha_deg: float
    phi_margin_deg: float            # from the trim's bank to the nearer bank limit
    alpha_margin_deg: float          # from the trim's alpha to the alpha limit
    exceedance_rate_per_s: float     # mean rate of passing |phi| or alpha's limit (Rice)
    phi_variance_share: tuple = ()   # the bank's variance from each of GUSTS (independent inputs: shares add to 1)
    exposure_s: float = EXPOSURE_S

    @property
    def probability(self) -> float:
        """Of passing a limit within ``exposure_s`` (NaN where not stationary)."""
        return 1.0 - math.exp(-self.exceedance_rate_per_s * self.exposure_s)

    @property
    def acceptable(self) -> bool:
        """Within :data:`P_MAX`. A loop that is not stationary is not judged here (it is where the
        manoeuvre's bank is past the reference clamp, say): the flight judges it."""
        return not self.stationary or self.probability <= P_MAX

    def reason(self) -> str:
        """Why it is not acceptable, in words an engineer can act on."""
        return (f"in {self.level} turbulence (the design turbulence, [planner] design_turbulence) the tracking "
                f"loop holding {self.V_mps:.1f} m/s, {self.gamma_deg:+.1f} deg, {self.psidot_degps:+.2f} deg/s at "
                f"{self.h_m:.0f} m would pass a limit of the flight with probability {self.probability:.2f} within "
                f"{self.exposure_s:.0f} s (largest accepted {P_MAX:g}; planner.gust_response): bank sigma "
                f"{self.sigma_phi_deg:.1f} deg{self._dominant()} against {self.phi_margin_deg:.1f} deg to its limit, "
                f"alpha sigma {self.sigma_alpha_deg:.2f} deg against {self.alpha_margin_deg:.1f} deg, one exceedance every "
                f"{1.0 / max(self.exceedance_rate_per_s, 1e-300):.3g} s on average")

    def _dominant(self) -> str:
        """Which gusts the bank's spread comes from, where one input gives most of it."""
        if not self.phi_variance_share:
            return ""
        k = int(np.argmax(self.phi_variance_share))
        return f" ({self.phi_variance_share[k]:.0%} of its variance from the {GUSTS[k]} gusts)"

    def as_dict(self) -> dict:
        return {"level": self.level, "V_mps": self.V_mps, "gamma_deg": self.gamma_deg,
                "psidot_degps": self.psidot_degps, "h_m": self.h_m, "stationary": self.stationary,
                "slowest_decay_per_s": self.slowest_decay_per_s, "sigma_phi_deg": self.sigma_phi_deg,
                "sigma_alpha_deg": self.sigma_alpha_deg, "phi_margin_deg": self.phi_margin_deg,
                "alpha_margin_deg": self.alpha_margin_deg, "exceedance_rate_per_s": self.exceedance_rate_per_s,
                "phi_variance_share": dict(zip(GUSTS, self.phi_variance_share)),
                "exposure_s": self.exposure_s, "probability": self.probability, "p_max": P_MAX,
                "acceptable": self.acceptable}


def crossing_rate(sigma: float, sigma_dot: float, levels) -> float:
    """Rice's mean rate [1/s] at which a stationary Gaussian process of standard deviation ``sigma``
    (its derivative's ``sigma_dot``) passes outward any of ``levels`` (distances from its mean)."""
    if sigma <= 0.0:
        return 0.0
    m = np.asarray(levels, float)
    return float(sigma_dot / (2 * np.pi * sigma) * np.exp(-0.5 * (m / sigma) ** 2).sum())


def output_moments(A: np.ndarray, G: np.ndarray, c: np.ndarray) -> tuple[float, float]:
    """(sigma, sigma_dot) of the output c x of the stable system dx/dt = A x + G eta driven by
    unit-intensity white noise eta, in its stationary state: S solves A S + S A' + G G' = 0, and
    sigma_dot is finite because the noise does not reach c x directly (c G = 0, checked)."""
    if np.abs(c @ G).max(initial=0.0) > 1e-9 * max(np.abs(G).max(initial=0.0), 1.0):
        raise ValueError("the noise reaches this output directly: its derivative has no finite variance")
    S = solve_continuous_lyapunov(A, -G @ G.T)
    return math.sqrt(max(c @ S @ c, 0.0)), math.sqrt(max(c @ A @ S @ A.T @ c, 0.0))


def linearised(loop: ClosedLoop, X, t: float, P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, G, kept): the closed loop's Jacobians in its state and its unit noise at (X, t, P), on the
    states ``kept`` that something depends on (a state whose column of the Jacobian is zero only
    integrates what the others do: latitude, longitude, a group whose command goes nowhere)."""
    Jx, Je = (np.array(m) for m in loop.jacobians(X, t, P, np.zeros(4)))
    kept = np.flatnonzero(np.abs(Jx).sum(axis=0) > 0.0)
    return Jx[np.ix_(kept, kept)], Je[kept], kept


def gust_response(loop: ClosedLoop, schedule: Schedule, u, turbulence: Turbulence, node: int = 0,
                  exposure_s: float = EXPOSURE_S) -> GustResponse:
    """The :class:`GustResponse` of ``loop`` (the planner's own model of the flight: the planned
    failure, no dispersion) holding the manoeuvre ``u`` (V, gamma, psidot: SI) that ``schedule``
    flies at ``node``, in ``turbulence``."""
    x8, g, path = schedule.x8[node], schedule.g[node], schedule.path[node]
    h, t = float(path[2]), float(schedule.t[node])
    state = loop.trimmed_state(t, float(path[0]), float(path[1]), h, float(path[3]), x8, g)
    j = min(node + 1, len(schedule.t) - 1)
    # the turbulence of the height above the ground beneath, as the flown loop takes it (MIL-F-8785C's low-altitude
    # model below 1000 ft)
    P = loop.parameters(schedule, node if j > node else max(node - 1, 0), j, loop.height_above_ground(state.X),
                        turbulence)
    A, G, kept = linearised(loop, state.X, t, P)
    lim = loop.model.trim_limits
    phi0, alpha0 = float(x8[6]), float(x8[1])
    (phi_lo, phi_hi), alpha_hi = lim["phi"], lim["alpha"][1]
    deg = math.degrees
    decay = float(np.linalg.eigvals(A).real.max())
    common = dict(level=turbulence.level, V_mps=float(u[0]), gamma_deg=deg(float(u[1])), psidot_degps=deg(float(u[2])),
                  h_m=h, phi_margin_deg=deg(min(phi_hi - phi0, phi0 - phi_lo)), alpha_margin_deg=deg(alpha_hi - alpha0),
                  exposure_s=exposure_s, slowest_decay_per_s=decay)
    if decay >= 0.0:
        nan = float("nan")
        return GustResponse(**common, stationary=False, sigma_phi_deg=nan, sigma_alpha_deg=nan,
                            exceedance_rate_per_s=nan)
    u_b, w_b = float(state.X[ALPHA_U]), float(state.X[ALPHA_W])
    c_phi, c_alpha = np.zeros(loop.n_x), np.zeros(loop.n_x)
    c_phi[PHI] = 1.0
    c_alpha[ALPHA_U], c_alpha[ALPHA_W] = -w_b / (u_b**2 + w_b**2), u_b / (u_b**2 + w_b**2)

    (s_phi, sd_phi), (s_alpha, sd_alpha) = (output_moments(A, G, c[kept]) for c in (c_phi, c_alpha))
    share = tuple(output_moments(A, G[:, [k]], c_phi[kept])[0] ** 2 / s_phi**2 if s_phi > 0 else 0.0
                  for k in range(G.shape[1]))
    rate = (crossing_rate(s_phi, sd_phi, [phi_hi - phi0, phi0 - phi_lo])
            + crossing_rate(s_alpha, sd_alpha, [alpha_hi - alpha0]))
    return GustResponse(**common, stationary=True, sigma_phi_deg=deg(s_phi), sigma_alpha_deg=deg(s_alpha),
                        exceedance_rate_per_s=rate, phi_variance_share=share)
