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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.closedloop import POSITION_LIMITS

DEG = np.pi / 180
SHARE = 0.5                 # of the sustainable roll rate a planned transition may use
RESERVE = 0.15              # of the aileron travel kept back (issue 11's default reserve)
SWAP_DEG = 20.0             # a bank reversal larger than this ...
SWAP_S = 10.0               # ... in less than this is a swap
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


def roll_authority(trimmer, hist) -> tuple[np.ndarray, np.ndarray]:
    """Sustainable roll rates (right, left) [rad/s] at every node of ``hist``."""
    from envelope.trim import COMMANDS
    from planner.retrim import linearise

    A, B = linearise(trimmer, hist)
    ia = COMMANDS.index("aileron")
    Lp, Lda = A[:, 3, 3], B[:, 3, ia]
    lo, hi = POSITION_LIMITS["aileron"]
    keep = RESERVE * (hi - lo)
    up, down = np.maximum(hi - hist.aileron - keep, 0.0), np.maximum(hist.aileron - lo - keep, 0.0)
    # a positive roll rate needs aileron toward the sign of L_da
    right = np.where(Lda > 0, up, down) * np.abs(Lda) / np.maximum(np.abs(Lp), 1e-6)
    left = np.where(Lda > 0, down, up) * np.abs(Lda) / np.maximum(np.abs(Lp), 1e-6)
    return right, left


def check_transitions(trimmer, hist) -> TransitionCheck:
    """Check every pair of consecutive nodes of the re-trimmed ``hist``."""
    t, phi = np.asarray(hist.t, float), np.asarray(hist.phi, float)
    dt = np.diff(t)
    ok = dt > 1e-6
    if not ok.any():
        return TransitionCheck(0, 0, 0, 0.0, None)
    right, left = roll_authority(trimmer, hist)
    dphi = np.diff(phi)
    need = np.abs(dphi) / np.where(ok, dt, 1.0)
    avail = np.where(dphi >= 0, np.minimum(right[:-1], right[1:]), np.minimum(left[:-1], left[1:]))
    ratio = np.minimum(np.where(ok, need / np.maximum(SHARE * avail, 1e-9), 0.0), RATIO_CAP)
    swap = ok & (np.sign(phi[:-1]) != np.sign(phi[1:])) & (np.abs(dphi) > SWAP_DEG * DEG) & (dt < SWAP_S)
    bad = (ratio > 1.0) | swap
    first = float(t[np.flatnonzero(bad)[0]]) if bad.any() else None
    return TransitionCheck(int(ok.sum()), int(bad.sum()), int(swap.sum()), float(ratio.max()), first)
