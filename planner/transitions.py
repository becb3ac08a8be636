"""Are the transitions between consecutive manoeuvres flyable? A check from the re-trims.

A sequence of steady manoeuvres is only as good as the transitions between them. The bank
angle each manoeuvre implies (its trim's phi) must change no faster than the roll authority
the impaired aircraft has left there. That authority is derived from the linearisation at each
re-trim (SPEC §10, central differences): with the roll-rate damping L_p = dp_dot/dp and the
aileron effectiveness L_da = dp_dot/d(aileron), the aileron travel left toward the needed side,
``travel``, less the reserve, sustains a steady roll rate

    p_max = |L_da| * travel / |L_p|

(the one-degree-of-freedom roll approximation: the roll-subsidence mode). A transition whose bank change over its
duration needs more than ``SHARE`` of that (the rest is the tracking controller's) is a
violation; so is a bank *swap* (a reversal of the bank's sign by more than ``SWAP_DEG`` in less
than ``SWAP_S``), the heading reversal the aircraft cannot fly with a jammed rudder.

The travel counted is all that is left to the stop: the control reserve is the planning
envelope's (``[planner] control_reserve``, :mod:`models.limits`), kept once, there.

:func:`rate_limits` turns the same authority into the planner's transition limits (issue 11
item 4): the turn-rate acceleration a transition may ask is SHARE x p_max / |dphi/dpsidot|
(the bank a turn rate needs, from neighbouring trims), and the flight-path rate SHARE x
gamma_dot_max of a steady pull-up: alpha_dot = Z_a alpha + q = 0 with q = gamma_dot needs
d_alpha = gamma_dot / |Z_a|, held by d_elevator = |M_a / M_de| d_alpha, so that the elevator
travel left allows gamma_dot_max = travel |M_de / M_a| |Z_a| (Z_a = A[alpha, alpha],
M_a = A[q, alpha], M_de = B[q, elevator]); both over the weakest decile of the planning
envelope's manoeuvres at the start altitude. So is the speed rate: SHARE x the along-path
acceleration that the throttle's travel left to its nearer stop gives at the trim, |X_dT| x
travel (X_dT = B[V, throttle]). A planned change of airspeed is flown on thrust at the
manoeuvre's flight-path angle; one faster than the thrust left can give is flown by trading
height (0.5 m/s^2 at constant gamma is the energy of 2.9 deg of flight-path angle). Also
reported, not imposed: the turn-rate acceleration below which no bank reversal could be a swap
(SWAP_DEG / SWAP_S of bank rate over the steepest decile of dphi/dpsidot). Imposed on ``paper.toml`` (0.29 deg/s^2 against the 0.5
ceiling) it made the guide fail and re-solve mid-flight for up to 20 s and the flight depart:
the swap rule is a check, the roll authority the limit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.units import DEG

SHARE = 0.5                 # of the sustainable roll rate a planned transition may use
DECILE = 10                 # the percentile of the envelope's manoeuvres whose authority sets the limits
SWAP_DEG = 20.0             # a bank reversal larger than this ...
SWAP_S = 10.0               # ... in less than this is a swap
STEP_S = 0.1                # a step of the commanded bank is judged as a roll in this long: no faster than the
                            # roll response flies it (conservative), and 0.1 deg of trim difference between
                            # two nodes 10 ms apart at a switch no longer reads as a 10 deg/s roll
RATIO_CAP = 1000.0          # a needed roll where none is left reads as this ratio


@dataclass(frozen=True)
class TransitionCheck:
    transitions: int
    violations: int
    swaps: int
    worst_ratio: float            # largest needed / allowed roll rate
    first_violation_s: float | None

    def as_dict(self) -> dict:
        return {"transitions": self.transitions, "transition_violations": self.violations,
                "bank_swaps": self.swaps, "worst_roll_rate_ratio": self.worst_ratio,
                "first_transition_violation_s": self.first_violation_s}


def _authority(A, B, surface: np.ndarray, name: str, axis: int, travel: dict) -> tuple[np.ndarray, np.ndarray]:
    """Sustainable rates (+, -) about ``axis`` (3 roll, 4 pitch of [V, alpha, beta, p, q, r, ...])
    from the ``name`` surface's travel left (``travel``: the aircraft's flown travel), its
    effectiveness and the rate damping."""
    from envelope.trim import COMMANDS

    damping, eff = A[:, axis, axis], B[:, axis, COMMANDS.index(name)]
    lo, hi = travel[name]
    up, down = np.maximum(hi - surface, 0.0), np.maximum(surface - lo, 0.0)
    # a positive rate needs the surface toward the sign of its effectiveness
    scale = np.abs(eff) / np.maximum(np.abs(damping), 1e-6)
    return np.where(eff > 0, up, down) * scale, np.where(eff > 0, down, up) * scale


def roll_surface(trimmer) -> str:
    """The surface that rolls the aircraft: the ailerons, or the rudder where they are lost (an
    aileron jam: its direct rolling moment only, a conservative share of what the rudder's
    sideslip gives through the dihedral effect). A jammed surface has no travel to give."""
    return "aileron" if "aileron" in trimmer.structure.free_groups else "rudder"


def pitch_control(trimmer) -> str:
    """The control that pitches the aircraft: the elevator, or the throttle where the elevator is
    jammed (the thrust line's pitching moment, SPEC §7; the engines' lag is not credited)."""
    return "elevator" if "elevator" in trimmer.structure.free_groups else "throttle"


def roll_authority(trimmer, hist) -> tuple[np.ndarray, np.ndarray]:
    """Sustainable roll rates (right, left) [rad/s] at every node of ``hist``."""
    from planner.retrim import linearise

    A, B = linearise(trimmer, hist)
    name = roll_surface(trimmer)
    return _authority(A, B, np.asarray(getattr(hist, name)), name, 3, trimmer.aircraft.flown_travel)


@dataclass(frozen=True)
class RateLimits:
    """The transition limits the remaining authority allows, and those the planner uses."""

    speed_rate: float             # [m/s^2] derived from the throttle's travel left (the thrust to change speed)
    gamma_rate: float             # [rad/s] derived from the elevator authority (a steady pull-up)
    psidot_rate: float            # [rad/s^2] derived from the roll authority
    swap_rate: float              # [rad/s^2] the fastest turn-rate change that surely makes no bank swap (reported)
    used: tuple                   # (V, gamma, psidot) rates given to the OCP: min(derived, ceiling)
    manoeuvres: int               # how many of the envelope's manoeuvres they were derived from

    def as_dict(self) -> dict:
        return {"derived_V_rate_mps2": float(self.speed_rate),
                "derived_gamma_rate_degps": float(np.rad2deg(self.gamma_rate)),
                "derived_psidot_rate_degps2": float(np.rad2deg(self.psidot_rate)),
                "no_swap_psidot_rate_degps2": float(np.rad2deg(self.swap_rate)),
                "used_V_rate_mps2": float(self.used[0]), "used_gamma_rate_degps": float(np.rad2deg(self.used[1])),
                "used_psidot_rate_degps2": float(np.rad2deg(self.used[2])), "manoeuvres": self.manoeuvres}


def rate_limits(trimmer, envelope, h: float, ceiling: tuple, gamma: float = -2 * DEG) -> RateLimits:
    """Transition limits at altitude ``h`` from re-trims of a grid of the planning
    ``envelope``'s manoeuvres (V x psidot at ``gamma``), each with its neighbours +-0.5 deg/s
    in turn rate for dphi/dpsidot (module docstring). Where no manoeuvre trims, ``ceiling``."""
    from planner.retrim import linearise, retrim

    lim = envelope.limits()
    ih = int(np.argmin(np.abs(envelope.h - h)))
    if not np.isfinite(lim["V_min"][ih]).any():          # no manoeuvre at this altitude
        return RateLimits(np.inf, np.inf, np.inf, np.inf, tuple(ceiling), 0)
    v0, v1 = np.nanmin(lim["V_min"][ih]), np.nanmax(lim["V_max"][ih])
    p0, p1 = np.nanmin(lim["psidot_min"][ih]), np.nanmax(lim["psidot_max"][ih])
    V, P = (a.ravel() for a in np.meshgrid(np.linspace(v0, v1, 7), np.linspace(p0, p1, 13)))
    ok = envelope.contains(h, V, gamma, P)
    V, P, n = V[ok], P[ok], int(ok.sum())
    if not n:
        return RateLimits(np.inf, np.inf, np.inf, np.inf, tuple(ceiling), 0)
    d = 0.5 * DEG
    X = np.zeros((3 * n, 4))
    X[:, 2] = h
    U = np.column_stack([np.tile(V, 3), np.full(3 * n, gamma), np.r_[P, P - d, P + d]])
    hist = retrim(trimmer, np.arange(3 * n, dtype=float), X, U)
    A, B = linearise(trimmer, hist)
    conv = np.isfinite(hist.phi[:n]) & np.isfinite(hist.phi[n:2 * n]) & np.isfinite(hist.phi[2 * n:])
    if not conv.any():
        return RateLimits(np.inf, np.inf, np.inf, np.inf, tuple(ceiling), 0)
    roll = roll_surface(trimmer)
    flown = trimmer.aircraft.flown_travel
    p_avail = np.minimum(*_authority(A[:n], B[:n], np.asarray(getattr(hist, roll))[:n], roll, 3, flown))
    pitch = pitch_control(trimmer)
    lo, hi = flown[pitch]
    e = np.asarray(getattr(hist, pitch)[:n])
    travel = np.minimum(np.maximum(hi - e, 0.0), np.maximum(e - lo, 0.0))
    from envelope.trim import COMMANDS

    M_a, M_de, Z_a = A[:n, 4, 1], B[:n, 4, COMMANDS.index(pitch)], A[:n, 1, 1]
    gdot_avail = travel * np.abs(M_de) / np.maximum(np.abs(M_a), 1e-6) * np.abs(Z_a)
    thr = np.asarray(hist.throttle[:n])
    t_lo, t_hi = flown["throttle"]
    accel = np.abs(B[:n, 0, COMMANDS.index("throttle")]) * np.minimum(np.maximum(t_hi - thr, 0.0),
                                                                      np.maximum(thr - t_lo, 0.0))
    dphi = np.abs(hist.phi[2 * n:] - hist.phi[n:2 * n]) / (2 * d)
    psidot_rate = float(np.percentile((SHARE * p_avail / np.maximum(dphi, 1e-3))[conv], DECILE))
    gamma_rate = float(np.percentile((SHARE * gdot_avail)[conv], DECILE))
    speed_rate = float(np.percentile((SHARE * accel)[conv], DECILE))
    swap_rate = float(SWAP_DEG * DEG / SWAP_S / max(np.percentile(dphi[conv], 100 - DECILE), 1e-3))
    used = (min(ceiling[0], speed_rate), min(ceiling[1], gamma_rate), min(ceiling[2], psidot_rate))
    return RateLimits(speed_rate, gamma_rate, psidot_rate, swap_rate, used, int(conv.sum()))


def check_transitions(trimmer, hist) -> TransitionCheck:
    """Check every pair of consecutive nodes of the re-trimmed ``hist``, a step at a switch (two
    nodes at one time, :func:`planner.inflight._join`) too."""
    t, phi = np.asarray(hist.t, float), np.asarray(hist.phi, float)
    dt = np.diff(t)
    ok = np.ones(len(dt), bool)
    if not ok.any():
        return TransitionCheck(0, 0, 0, 0.0, None)
    right, left = roll_authority(trimmer, hist)
    dphi = np.diff(phi)
    # a step of the command (a switch: two nodes at one time) is judged as flown in STEP_S
    need = np.abs(dphi) / np.maximum(dt, STEP_S)
    avail = np.where(dphi >= 0, np.minimum(right[:-1], right[1:]), np.minimum(left[:-1], left[1:]))
    ratio = np.minimum(np.where(ok, need / np.maximum(SHARE * avail, 1e-9), 0.0), RATIO_CAP)
    # a transition to or from a manoeuvre that did not trim has no bank to check: it is a violation
    # at the cap (a NaN here once made the worst ratio NaN and hid every other transition's)
    ratio = np.where(ok & ~np.isfinite(ratio), RATIO_CAP, np.where(np.isfinite(ratio), ratio, 0.0))
    swap = ok & (np.sign(phi[:-1]) != np.sign(phi[1:])) & (np.abs(dphi) > SWAP_DEG * DEG) & (dt < SWAP_S)
    bad = (ratio > 1.0) | swap
    first = float(t[np.flatnonzero(bad)[0]]) if bad.any() else None
    return TransitionCheck(int(ok.sum()), int(bad.sum()), int(swap.sum()), float(ratio.max()), first)
