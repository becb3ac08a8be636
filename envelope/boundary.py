"""The boundary of one (V, psidot) slice of the manoeuvring flight envelope (paper §II.B).

Membership is known on a grid; the boundary is located more finely than the grid:

1. marching squares (``contourpy``) on the 0/1 membership field, padded with a ring of
   non-members so that every region closes; each contour vertex lies on a grid edge that
   joins a member to a non-member;
2. each such vertex is moved to the crossing found by bisection along its edge, where a
   callback decides membership (trims in the database build, an analytic shape in tests);
3. the outer contour of the largest region is resampled to K points evenly spaced by arc
   length in coordinates normalised by the grid's extent, counter-clockwise, starting where
   the ray from the region's centroid toward higher V leaves it, so that point k means the
   same place on every slice.

Empty slices, several islands, holes and regions cut by the grid's edge are flagged, never
silently merged.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import contourpy
import numpy as np
from matplotlib.path import Path

EMPTY, ISLANDS, HOLES, GRID_EDGE = 1, 2, 4, 8
FLAG_NAMES = {EMPTY: "empty", ISLANDS: "several islands", HOLES: "holes", GRID_EDGE: "touches the grid edge"}

# member(points (n, 2) [V, psidot], seeds (n,) flat grid index of the member endpoint) -> bool (n,)
Membership = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SliceBoundary:
    """K boundary points (V [m/s], psidot [rad/s]) of a slice, NaN where empty; flags bitmask;
    n_islands; area [m/s rad/s] of the chosen region (its polygon, before resampling)."""

    V: np.ndarray
    psidot: np.ndarray
    flags: int
    n_islands: int
    area: float

    @property
    def flag_names(self) -> list[str]:
        return [name for bit, name in FLAG_NAMES.items() if self.flags & bit]


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _centroid(xy: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0], xy[:, 1]
    c = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = 0.5 * c.sum()
    if abs(a) < 1e-300:
        return xy.mean(axis=0)
    return np.array([((x + np.roll(x, -1)) * c).sum(), ((y + np.roll(y, -1)) * c).sum()]) / (6 * a)


def resample(xy: np.ndarray, K: int) -> np.ndarray:
    """K points of a closed polygon (unrepeated vertices, normalised coordinates), evenly
    spaced by arc length, counter-clockwise, from the canonical start (the crossing of the ray
    from the centroid toward +x with the polygon, the outermost where several)."""
    if _signed_area(xy) < 0:
        xy = xy[::-1]
    c = _centroid(xy)
    a, b = xy, np.roll(xy, -1, axis=0)
    # edges crossing the horizontal line y = c_y, to the right of the centroid
    dy = b[:, 1] - a[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (c[1] - a[:, 1]) / dy
    hit = (dy != 0) & (t >= 0) & (t < 1)
    xs = a[:, 0] + t * (b[:, 0] - a[:, 0])
    hit &= xs >= c[0]
    if hit.any():
        i = int(np.flatnonzero(hit)[np.argmax(xs[hit])])
        start = a[i] + t[i] * (b[i] - a[i])
        ring = np.vstack([start, xy[i + 1:], xy[: i + 1], start])
    else:  # degenerate (a sliver): start at the vertex of largest x
        i = int(np.argmax(xy[:, 0]))
        ring = np.vstack([xy[i:], xy[: i + 1]])
    seg = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(ring[:1], K, axis=0)
    sk = np.arange(K) * s[-1] / K
    return np.column_stack([np.interp(sk, s, ring[:, 0]), np.interp(sk, s, ring[:, 1])])


def extract(V: np.ndarray, psidot: np.ndarray, member: np.ndarray, K: int = 64,
            refine: Membership | None = None, steps: int = 6) -> SliceBoundary:
    """Boundary of the member region of a slice.

    V (nV,), psidot (nP,) strictly increasing grid axes; member (nP, nV) bool;
    refine: membership callback for bisection along crossing edges (``steps`` halvings;
    None leaves vertices at edge midpoints).
    """
    V, psidot = np.asarray(V, float), np.asarray(psidot, float)
    member = np.asarray(member, bool)
    nP, nV = member.shape
    if not member.any():
        nan = np.full(K, np.nan)
        return SliceBoundary(nan, nan.copy(), EMPTY, 0, 0.0)
    # pad with non-members one step beyond each side (index coordinates: -1 .. n)
    z = np.zeros((nP + 2, nV + 2))
    z[1:-1, 1:-1] = member
    ix, iy = np.arange(-1, nV + 1, dtype=float), np.arange(-1, nP + 1, dtype=float)
    lines = contourpy.contour_generator(x=ix, y=iy, z=z, line_type=contourpy.LineType.Separate).lines(0.5)
    loops = [ln[:-1] for ln in lines if len(ln) >= 4]
    paths = [Path(lp) for lp in loops]
    outer = [i for i, lp in enumerate(loops)
             if not any(j != i and paths[j].contains_point(lp[0]) for j in range(len(loops)))]
    flags = 0
    if len(outer) > 1:
        flags |= ISLANDS
    if len(outer) < len(loops):
        flags |= HOLES
    areas = [abs(_signed_area(loops[i])) for i in outer]
    best = loops[outer[int(np.argmax(areas))]].copy()

    # each vertex lies on the edge between a member and a non-member grid point
    vx, vy = best[:, 0], best[:, 1]
    on_v_edge = np.abs(vx - np.round(vx)) > 0.25       # x half-integer: edge along V
    i0 = np.where(on_v_edge, np.floor(vx), np.round(vx)).astype(int)
    j0 = np.where(on_v_edge, np.round(vy), np.floor(vy)).astype(int)
    i1, j1 = i0 + on_v_edge, j0 + ~on_v_edge
    inside0 = (i0 >= 0) & (i0 < nV) & (j0 >= 0) & (j0 < nP)
    m0 = np.zeros(len(best), bool)
    m0[inside0] = member[j0[inside0], i0[inside0]]
    ii, jj = np.where(m0, i0, i1), np.where(m0, j0, j1)      # member endpoint
    oi, oj = np.where(m0, i1, i0), np.where(m0, j1, j0)      # non-member endpoint
    edge = (oi < 0) | (oi >= nV) | (oj < 0) | (oj >= nP)
    if edge.any():
        flags |= GRID_EDGE
    t = np.where(edge, 0.0, 0.5)                               # along member -> non-member
    if refine is not None and (~edge).any():
        k = np.flatnonzero(~edge)
        a = np.column_stack([V[ii[k]], psidot[jj[k]]])
        b = np.column_stack([V[oi[k]], psidot[oj[k]]])
        seeds = jj[k] * nV + ii[k]
        lo, hi = np.zeros(k.size), np.ones(k.size)
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            inside = np.asarray(refine(a + mid[:, None] * (b - a), seeds), bool)
            lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
        t[k] = 0.5 * (lo + hi)
    # normalised coordinates: index space scaled to [0, 1] over the grid
    ux = (ii + t * (oi - ii)) / max(nV - 1, 1)
    uy = (jj + t * (oj - jj)) / max(nP - 1, 1)
    xy = np.column_stack([ux, uy])
    keep = np.r_[True, np.any(np.abs(np.diff(xy, axis=0)) > 1e-12, axis=1)]
    xy = xy[keep]
    pts = resample(xy, K)
    Vk = np.interp(pts[:, 0] * (nV - 1), np.arange(nV), V)
    Pk = np.interp(pts[:, 1] * (nP - 1), np.arange(nP), psidot)
    poly = np.column_stack([np.interp(xy[:, 0] * (nV - 1), np.arange(nV), V),
                            np.interp(xy[:, 1] * (nP - 1), np.arange(nP), psidot)])
    return SliceBoundary(Vk, Pk, flags, len(outer), abs(_signed_area(poly)))


def polygon_area(V: np.ndarray, psidot: np.ndarray) -> float:
    """Area of the polygon through boundary points [m/s rad/s] (shoelace)."""
    ok = np.isfinite(V) & np.isfinite(psidot)
    return abs(_signed_area(np.column_stack([V[ok], psidot[ok]]))) if ok.sum() >= 3 else 0.0
