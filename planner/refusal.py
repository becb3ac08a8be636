"""The planner's honest refusal: no trajectory satisfies the envelope and the terrain."""
from __future__ import annotations

import numpy as np

PREFIX = "no safe trajectory: "


class NoSafeTrajectory(RuntimeError):
    """The planner found no trajectory satisfying the envelope and terrain constraints; the
    message begins with :data:`PREFIX` and says why."""


def bare_reason(exc) -> str:
    """An exception's message without the "no safe trajectory:" prefixes it may carry."""
    msg = str(exc) or type(exc).__name__
    while msg.startswith(PREFIX):
        msg = msg[len(PREFIX):]
    return msg


def envelope_at(envelope, h: float) -> str:
    """What the estimated ``envelope`` (:class:`envelope.estimator.Envelope`) holds at altitude
    ``h`` [m], in words: the flight-path angles it has manoeuvres at, their airspeeds and turn
    rates (positive right), and whether one of them is straight. The physical part of a refusal:
    a narrow envelope (a 15-deg jam at 6000 m holds only descents of 3-5 deg) is why no descent
    was found, whatever the solver said."""
    V = np.linspace(np.nanmin(envelope.V), np.nanmax(envelope.V), 61)
    P = np.r_[np.linspace(np.nanmin(envelope.psidot), np.nanmax(envelope.psidot), 60), 0.0]
    VV, PP = (a.ravel() for a in np.meshgrid(V, P))
    held = [(g, envelope.contains(h, VV, g, PP)) for g in envelope.gamma]
    held = [(g, ok) for g, ok in held if ok.any()]
    if not held:
        return f"{envelope.described} has no manoeuvre at {h:.0f} m"
    ok = np.any([k for _, k in held], axis=0)
    deg = np.rad2deg
    straight = bool((ok & (PP == 0.0)).any())
    return (f"{envelope.described} at {h:.0f} m holds flight-path angles {deg(held[0][0]):+.0f} to "
            f"{deg(held[-1][0]):+.0f} deg, at {VV[ok].min():.0f}-{VV[ok].max():.0f} m/s, turning "
            f"{deg(PP[ok].min()):+.1f} to {deg(PP[ok].max()):+.1f} deg/s (+ right)"
            + ("" if straight else ", never straight"))
