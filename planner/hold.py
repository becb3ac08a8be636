"""The hold: the first command after a failure, chosen in milliseconds without any NLP.

While the first plan is being computed the aircraft must fly *something* the impaired
aircraft can fly. The hold is one steady manoeuvre (V, gamma, psidot) of the estimated
impaired envelope at the current altitude:

* well inside the envelope: the manoeuvre and its neighbours (V +- ``DV``, psidot +-
  ``DPSIDOT``) are all members, so that the transient of the failure does not carry the
  aircraft out of it;
* terrain-clear for ``horizon_s``: the steady helix it flies keeps the required clearance
  over the highest terrain within the lateral buffer of a flown plan (checked every second);
* close to the state at the failure (speed, flight-path angle), descending no more than it
  must, and turning toward the runway where the envelope allows, at most ``PSIDOT_PREF``;
* given the planning trimmer, trimmed by the impaired aircraft where it is flown (the estimate
  is not the truth: :mod:`planner.trimmable`).

Candidates are a grid over the envelope's box at the envelope's flight-path angles; the
boundary at the start's altitude is evaluated once per angle and membership is a
point-in-polygon test, so the choice takes a few milliseconds.

:func:`escape_hold` is the terrain escape: where no hold keeps the clearance, the steady
manoeuvre (climbs included) that keeps the aircraft highest above it.

:func:`descent_hold` is the spiral down: when no plan to the runway is found from where the
aircraft is (an aircraft that can only turn one way, with an envelope that narrows higher up,
must lose its height where it is), a steady descending turn that loses ``drop_m`` in place,
well inside the envelope at every altitude it passes and terrain-clear all the way, after which
the planner tries again from lower down.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path

from models.units import DEG
from planner.ocp import Runway, State, helix
from planner.roles import LATERAL_BUFFER_M

DV = 2.0                    # [m/s]   neighbours that must be members too
DPSIDOT = 0.5 * DEG         # [rad/s]
PSIDOT_PREF = 1.0 * DEG     # [rad/s] turn toward the runway at most this fast while holding
SAMPLES = 12                # terrain checks along the hold's helix, at least ...
CHECK_S = 1.0               # ... one every second
DESCENT_SAMPLES = 5         # altitudes at which a descent hold must be well inside the envelope
DESCENT_TERRAIN_SAMPLES = 60
ESCAPE_TRIM_TRIES = 40      # an escape's candidates, best first, tried in the trimmer before it gives up


class NoHold(RuntimeError):
    """No steady manoeuvre of the estimated envelope is safe to hold here."""


@dataclass(frozen=True)
class Hold:
    V: float
    gamma: float
    psidot: float
    horizon_s: float
    choose_ms: float
    least_margin_m: float | None = None   # an escape's (escape_hold): the least height above the required
                                          # clearance along its helix over horizon_s [m]; < 0: it falls short

    @property
    def u(self) -> np.ndarray:
        return np.array([self.V, self.gamma, self.psidot])

    def state_at(self, start: State, t, wind=None) -> np.ndarray:
        """(north, east, h, psi) along the steady helix from ``start`` after t seconds (plus
        the wind's drift when one is given; :func:`planner.ocp.helix`)."""
        t = np.atleast_1d(np.asarray(t, float))
        return np.column_stack(helix(start.array(), self.u, t, wind))


def _grid(envelope, h: float, gammas) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate manoeuvres (V, gamma, psidot): 1 m/s x 41 turn rates over the envelope's box at
    altitude h, at each flight-path angle of ``gammas``. Raises NoHold where it has none."""
    lim = envelope.limits()
    ih = int(np.argmin(np.abs(envelope.h - h)))
    if not np.isfinite(lim["V_min"][ih]).any():          # every slice at this altitude is empty
        raise NoHold(f"{envelope.described} has no manoeuvre at {h:.0f} m")
    Vmin, Vmax = np.nanmin(lim["V_min"][ih]), np.nanmax(lim["V_max"][ih])
    pmin, pmax = np.nanmin(lim["psidot_min"][ih]), np.nanmax(lim["psidot_max"][ih])
    V, G, P = np.meshgrid(np.arange(np.ceil(Vmin), np.floor(Vmax) + 0.5, 1.0), gammas, np.linspace(pmin, pmax, 41),
                          indexing="ij")
    return V.ravel(), G.ravel(), P.ravel()


def _well_inside(envelope, h: float, V, G, P) -> np.ndarray:
    """Which manoeuvres are well inside the envelope at altitude h: they and their neighbours
    (V +- DV, psidot +- DPSIDOT) inside the networks' own boundary at (h, gamma)."""
    ok = np.zeros(len(V), bool)
    for g in np.unique(G):
        bV, bP, exists = envelope.boundary(h, g)
        if not exists[0]:
            continue
        sel = np.flatnonzero(G == g)
        ring = Path(np.column_stack([bV[0], bP[0]]))
        inside = _inside_polygon(V[sel], P[sel], ring)
        for dv, dp in ((DV, 0), (-DV, 0), (0, DPSIDOT), (0, -DPSIDOT)):
            k = np.flatnonzero(inside)              # a neighbour is tested only where the rest are members
            inside[k] = _inside_polygon(V[sel[k]] + dv, P[sel[k]] + dp, ring)
        ok[sel] = inside
    return ok


def _clear(hold: "Hold", start: State, duration: float, samples: int, terrain, clearance, wind) -> bool:
    """The hold's helix keeps the required clearance for ``duration``, over the highest terrain
    within the flown roles' lateral buffer (:data:`planner.roles.LATERAL_BUFFER_M`, tapered as the
    clearance is), checked at ``samples`` points and at least every :data:`CHECK_S` seconds (12 points
    over a minute, 300 m apart, let damage case 4's recovery hold dip 10 m under the clearance
    between them on a slope of 2.4)."""
    return bool(_margins(np.array([hold.u]), start, duration, samples, terrain, clearance, wind)[0] >= 0.0)


def _margins(U: np.ndarray, start: State, duration: float, samples: int, terrain, clearance, wind) -> np.ndarray:
    """For each steady manoeuvre of ``U`` (n, 3), the least height of its helix from ``start`` above the
    required clearance over ``duration`` [m], checked as :func:`_clear` says; -inf for one that leaves
    a DEM (the terrain there is not known)."""
    n = max(samples, int(np.ceil(duration / CHECK_S)) + 1)
    t = np.linspace(0.0, duration, n)[None, :]
    x, y, h, _ = helix(start.array(), [U[:, 0:1], U[:, 1:2], U[:, 2:3]], t, wind)
    x, y, h = (np.broadcast_to(a, (len(U), n)) for a in (x, y, h))
    required = clearance.required(x, y)
    lateral = LATERAL_BUFFER_M * (required / clearance.h_cl if clearance.h_cl > 0 else np.ones_like(required))
    # a helix that leaves a DEM which refuses points outside it is not safe: the terrain there is not known
    known = (terrain.covers(x, y).all(axis=1) if getattr(terrain, "outside", None) == "refuse"
             else np.ones(len(U), bool))
    out = np.full(len(U), -np.inf)
    if known.any():
        k = known
        out[k] = np.min(h[k] - terrain.elevation_within(x[k], y[k], lateral[k]) - required[k], axis=1)
    return out


def _trims(trimmer, hold: "Hold", altitudes) -> bool:
    """Whether the hold's manoeuvre trims the impaired aircraft in the MFE at every altitude of
    ``altitudes`` (always, without a ``trimmer``). The estimate can be wrong well inside its
    boundary: the left aileron's table admits -5 deg at 55-60 m/s from 5500 to 6000 m, where the
    installed thrust would have to be negative (tests/test_trimmable.py)."""
    if trimmer is None:
        return True
    from envelope.membership import in_mfe
    from models.atmosphere import H_RANGE_M

    h = np.asarray(altitudes, float)
    if np.any(h < H_RANGE_M[0]) or np.any(h > H_RANGE_M[1]):
        return False                 # beyond the atmosphere model (SPEC §8): no trim is defined there
    b = trimmer.trim_points(h, np.full(h.shape, hold.V), np.full(h.shape, hold.gamma), np.full(h.shape, hold.psidot))
    return bool(in_mfe(b.status, b.stable, b.controllable).all())


def choose_hold(envelope, terrain, clearance, start: State, V0: float, gamma0: float, runway: Runway,
                horizon_s: float = 60.0, wind=None, trimmer=None) -> Hold:
    """The hold manoeuvre at ``start`` (see the module docstring); with the planning ``trimmer``,
    one that trims at the start's altitude and at the horizon's. Raises :class:`NoHold`."""
    t0 = time.perf_counter()
    V, G, P = _grid(envelope, start.h, envelope.gamma[envelope.gamma <= 1e-9])     # level or descending
    ok = _well_inside(envelope, start.h, V, G, P)
    V, G, P = V[ok], G[ok], P[ok]
    if not V.size:
        raise NoHold(f"no manoeuvre lies well inside the estimated envelope at {start.h:.0f} m")
    bearing = np.arctan2(runway.y - start.y, runway.x - start.x)
    turn = np.arctan2(np.sin(bearing - start.psi), np.cos(bearing - start.psi))
    pref = np.clip(turn / 60.0, -PSIDOT_PREF, PSIDOT_PREF)            # toward the runway, gently
    score = ((V - V0) / 5.0) ** 2 + ((G - gamma0) / (1 * DEG)) ** 2 + ((P - pref) / (1 * DEG)) ** 2
    untrimmed = 0
    for i in np.argsort(score):
        hold = Hold(float(V[i]), float(G[i]), float(P[i]), horizon_s, 0.0)
        if _clear(hold, start, horizon_s, SAMPLES, terrain, clearance, wind):
            if not _trims(trimmer, hold, [start.h, start.h + hold.V * np.sin(hold.gamma) * horizon_s]):
                untrimmed += 1
                continue
            return Hold(hold.V, hold.gamma, hold.psidot, horizon_s, 1e3 * (time.perf_counter() - t0))
    raise NoHold(f"every manoeuvre well inside the envelope at {start.h:.0f} m comes within the clearance "
                 f"of the terrain in {horizon_s:.0f} s" + (f" or does not trim ({untrimmed} terrain-clear ones "
                                                           "do not)" if untrimmed else ""))


def escape_hold(envelope, terrain, clearance, start: State, V0: float, horizon_s: float, wind=None,
                trimmer=None) -> Hold:
    """The terrain escape, for where no hold is terrain-clear (:func:`choose_hold` raised NoHold) and
    the plan being flown is not checked for long enough: of the manoeuvres well inside the
    envelope at ``start``'s altitude, climbs included, the one whose helix keeps the greatest least
    height above the required clearance over ``horizon_s`` (its ``least_margin_m``); where several
    keep the whole clearance, the one nearest the airspeed flown ``V0`` [m/s], level and straight.
    With the planning ``trimmer``, one that trims at the start's altitude and at the horizon's.

    It may fall short of the clearance (a negative margin): it is the steady manoeuvre that keeps
    the aircraft highest above the terrain, flown while the planner tries again or after a refusal,
    not a plan. Raises NoHold only where no manoeuvre is well inside the envelope, or none trims."""
    t0 = time.perf_counter()
    V, G, P = _grid(envelope, start.h, envelope.gamma)
    ok = _well_inside(envelope, start.h, V, G, P)
    V, G, P = V[ok], G[ok], P[ok]
    if not V.size:
        raise NoHold(f"no manoeuvre lies well inside the estimated envelope at {start.h:.0f} m")
    margin = _margins(np.column_stack([V, G, P]), start, horizon_s, SAMPLES, terrain, clearance, wind)
    near = ((V - V0) / 5.0) ** 2 + (G / (1 * DEG)) ** 2 + (P / (1 * DEG)) ** 2      # choose_hold's, level and straight
    order = np.lexsort((near, -np.minimum(margin, 0.0)))       # the least shortfall first, then the nearest
    for i in order[:ESCAPE_TRIM_TRIES]:
        if not np.isfinite(margin[i]):
            break
        hold = Hold(float(V[i]), float(G[i]), float(P[i]), horizon_s, 0.0)
        if _trims(trimmer, hold, [start.h, start.h + hold.V * np.sin(hold.gamma) * horizon_s]):
            return Hold(hold.V, hold.gamma, hold.psidot, horizon_s, 1e3 * (time.perf_counter() - t0), float(margin[i]))
    raise NoHold(f"no manoeuvre well inside the envelope at {start.h:.0f} m stays over known terrain and trims")


def descent_hold(envelope, terrain, clearance, start: State, drop_m: float, V0: float, wind=None,
                 trimmer=None) -> Hold:
    """A steady descending turn from ``start`` that loses ``drop_m`` (module docstring): the
    steepest descent well inside the envelope at DESCENT_SAMPLES altitudes down the band, near the
    airspeed flown ``V0`` [m/s] and turning about as the envelope's centre does (so that it stays
    near where it is), terrain-clear along its whole helix and, with the planning ``trimmer``,
    trimmed at those altitudes. Its ``horizon_s`` is the time the descent takes. Raises NoHold.

    The airspeed term is one degree of descent per 5 m/s: without it, on paper.toml with every
    plan refused, successive spirals went from 50 to 78 m/s and back, and slowing by 25 m/s in
    one step took alpha to 11.5 deg, past the 10.5 deg limit (tests/test_deadlines.py)."""
    t0 = time.perf_counter()
    V, G, P = _grid(envelope, start.h, envelope.gamma[envelope.gamma < -1e-9])
    ok = np.ones(len(V), bool)
    for h in np.linspace(start.h, start.h - drop_m, DESCENT_SAMPLES):
        ok[ok] = _well_inside(envelope, h, V[ok], G[ok], P[ok])
    V, G, P = V[ok], G[ok], P[ok]
    if not V.size:
        raise NoHold(f"no steady descent stays well inside the estimated envelope from {start.h:.0f} m down to "
                     f"{start.h - drop_m:.0f} m")
    centre = float(np.median(P))
    score = G / (1 * DEG) + np.abs(P - centre) / (1 * DEG) + np.abs(V - V0) / 5.0   # steep, the centre's turn, V0
    untrimmed = 0
    for i in np.argsort(score):
        hold = Hold(float(V[i]), float(G[i]), float(P[i]), 0.0, 0.0)
        duration = drop_m / (hold.V * np.sin(-hold.gamma))
        if _clear(hold, start, duration, DESCENT_TERRAIN_SAMPLES, terrain, clearance, wind):
            if not _trims(trimmer, hold, np.linspace(start.h, start.h - drop_m, DESCENT_SAMPLES)):
                untrimmed += 1
                continue
            return Hold(hold.V, hold.gamma, hold.psidot, float(duration), 1e3 * (time.perf_counter() - t0))
    raise NoHold(f"every steady descent well inside the envelope from {start.h:.0f} m comes within the clearance "
                 f"of the terrain before it has lost {drop_m:.0f} m" + (
                     f" or does not trim ({untrimmed} terrain-clear ones do not)" if untrimmed else ""))


def _inside_polygon(x, y, ring: Path) -> np.ndarray:
    """Even-odd point-in-polygon of points (x, y) against one closed ``ring`` (matplotlib's crossing
    test, in C: the same answers as a crossing count in numpy, self-intersecting rings included,
    tests/test_escape.py, at about half its cost)."""
    if not len(x):
        return np.zeros(0, bool)
    return ring.contains_points(np.column_stack([x, y]))
