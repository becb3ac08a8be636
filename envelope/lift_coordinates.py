"""A slice's boundary in lift coordinates, and as bands of them: how a table interpolates an elevator jam.

With every elevator segment jammed, the pitching moment's balance (the throttle's thrust-line moment its
only pitch control, SPEC §7) holds alpha, and so the lift coefficient, within a narrow range set by the
jam. In a steady coordinated turn the lift is the load factor times the weight (Stevens, Lewis & Johnson,
*Aircraft Control and Simulation*, 3rd ed., §3.6, the coordinated-turn constraint; level: n = 1 / cos phi,
tan phi = V psidot / g), so at one (h, gamma) the lift coefficient a manoeuvre (V, psidot) needs is
proportional to

    c = 1 / (V^2 cos phi)   [s^2/m^2],   phi = arctan(V psidot / g0),

(C_L = 2 m g0 cos(gamma) c / (rho S); |gamma| <= 5 deg in the databases, so cos(gamma) >= 0.996 and
the level turn's phi is the bank to within 0.4 %). In (phi, c) a jam's slice is a band of c across the
banks the limits allow, and the band moves with the jam as C_L does, nearly linearly, where in (V, psidot)
it is a crescent whose edges move as 1/sqrt(C_L) and whose turn rates shrink as 1/V.

:func:`bands` re-samples a slice as stations of phi with the interval of c at each, so that point k
is the same station (the same bank, as a fraction of the slice's range of banks) on every slice, and a
table interpolating point by point in (phi, c) (:class:`envelope.slices.SliceTable`) moves each edge as
the lift coefficient does. Measured on the elevator database, at the 16 jams halfway between its own
(``configs/database-elevator-midpoints.toml``): the false-safe area 2.37 % interpolated as before (the
speeds scaled about each slice's mean) and 1.27 % in these coordinates (docs/failures.md).
"""
from __future__ import annotations

import numpy as np

from models.units import G0


def to_lift(V: np.ndarray, psidot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V [m/s], psidot [rad/s]) -> (phi [rad], c [s^2/m^2]): the level coordinated turn's bank and
    the lift coefficient's proxy 1 / (V^2 cos phi) (the module's docstring)."""
    phi = np.arctan(V * psidot / G0)
    return phi, 1.0 / (V**2 * np.cos(phi))


def from_lift(phi: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`to_lift`: (phi [rad], c [s^2/m^2]) -> (V [m/s], psidot [rad/s])."""
    V = 1.0 / np.sqrt(c * np.cos(phi))
    return V, G0 * np.tan(phi) / V


TIP_POINTS = 4     # points of a slice's bands along each tip, beyond its outermost stations


def bands(V: np.ndarray, psidot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A slice's boundary (K,) counter-clockwise in (V, psidot) -> the same slice as K / 2 - TIP_POINTS
    stations of bank, cosine-spaced across its range (denser at the tips, where the edges turn), with
    the interval of c where each crosses it, and TIP_POINTS points along each tip beyond the outermost
    stations, evenly spaced along the boundary there: K points (V, psidot), counter-clockwise: up the
    fast edge from the left turns' end, the right turns' tip, down the slow edge, the left turns' tip.

    Each point is where a station meets one of the slice's edges as drawn (a chord in (V, psidot)), or
    on an edge at a tip, so every point lies on the slice's boundary. Where a station crosses the
    boundary more than twice (a notch), the widest of its intervals is kept: every interval lies inside
    the slice, so the bands give up the others' area, never add any. A tip is drawn by its own points,
    not one chord across it: a chord across a tip cut at a bank limit (a curve psidot = g tan(phi) / V)
    stands outside it, by 0.8 % of the elevator slices' area with no tip points."""
    K = V.shape[-1]
    n = K // 2 - TIP_POINTS
    if K % 2 or n < 2:
        raise ValueError(f"a slice as bands needs an even number of boundary points, at least "
                         f"{2 * (TIP_POINTS + 2)}; got K = {K}")
    V, psidot = np.asarray(V, float), np.asarray(psidot, float)
    phi, c = to_lift(V, psidot)
    lo, hi = phi.min(), phi.max()
    stations = lo + (hi - lo) * (1 - np.cos(np.pi * (np.arange(n) + 0.5) / n)) / 2
    dV, dP = np.roll(V, -1) - V, np.roll(psidot, -1) - psidot
    ends = []                                         # per station: (fast, slow) crossings as (edge, t, c)
    for s in stations:
        edge = np.flatnonzero(((phi - s) * (np.roll(phi, -1) - s) <= 0) & (phi != np.roll(phi, -1)))
        t = _crossing(V[edge], psidot[edge], dV[edge], dP[edge], G0 * np.tan(s))
        cross = to_lift(V[edge] + t * dV[edge], psidot[edge] + t * dP[edge])[1]
        order = np.argsort(cross)
        pairs = order[: len(order) // 2 * 2].reshape(-1, 2)
        a, b = pairs[np.argmax(cross[pairs[:, 1]] - cross[pairs[:, 0]])]
        ends.append(((edge[a], t[a], cross[a]), (edge[b], t[b], cross[b])))
    fast = np.array([e[0][2] for e in ends])          # c falls as V rises: the fast edge is the least c
    slow = np.array([e[1][2] for e in ends])
    scale = np.array([max(hi - lo, 1e-12), max(np.ptp(c), 1e-30)])

    def tip(start, stop):
        """TIP_POINTS points evenly spaced along the boundary from crossing ``start`` forward
        (counter-clockwise) to crossing ``stop``, in (phi, c)."""
        (e0, t0, _), (e1, t1, _) = start, stop
        k = np.arange(e0 + 1, e1 + 1 + (K if e1 < e0 else 0)) % K
        xy = np.column_stack(to_lift(np.r_[V[e0] + t0 * dV[e0], V[k], V[e1] + t1 * dV[e1]],
                                     np.r_[psidot[e0] + t0 * dP[e0], psidot[k], psidot[e1] + t1 * dP[e1]]))
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy / scale, axis=0), axis=1))]
        at = arc[-1] * np.arange(1, TIP_POINTS + 1) / (TIP_POINTS + 1)
        return np.interp(at, arc, xy[:, 0]), np.interp(at, arc, xy[:, 1])

    (rf, rc), (lf, lc) = tip(ends[-1][0], ends[-1][1]), tip(ends[0][1], ends[0][0])
    return from_lift(np.r_[stations, rf, stations[::-1], lf], np.r_[fast, rc, slow[::-1], lc])


def _crossing(V, P, dV, dP, k):
    """Where each edge (V + t dV, P + t dP), 0 <= t <= 1, meets the station V psidot = k (its bank):
    the root in [0, 1] of the quadratic (V + t dV)(P + t dP) = k, so that every band point lies on the
    slice's boundary as its points' chords draw it."""
    a, b, c = dV * dP, V * dP + P * dV, V * P - k
    disc = np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        roots = np.stack([(-b - disc) / (2 * a), (-b + disc) / (2 * a), -c / b])   # the last: a = 0 (linear)
    roots = np.where(np.isfinite(roots), roots, np.inf)
    roots[:2] = np.where(np.abs(a) > 1e-12 * np.abs(b), roots[:2], np.inf)
    fit = np.where((roots >= -1e-9) & (roots <= 1 + 1e-9), roots, np.inf)
    return np.clip(np.min(np.where(np.isfinite(fit), fit, np.inf), axis=0), 0.0, 1.0)
