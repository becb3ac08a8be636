"""A DEM's cubic spline with its coefficients as NLP parameters (issue 12, item 1: solvers
independent of the world).

:class:`planner.terrain.GridTerrain` interpolates its elevations with CasADi's ``bspline``
interpolant, whose coefficients are constants of every NLP built on it, so that each DEM needs NLPs
of its own. This module is the same spline with the coefficients apart from the structure, on a
DEM whose axes are evenly spaced (every DEM :meth:`planner.terrain.GridTerrain.from_lonlat` makes,
and the shipped ``sample:topobathy.npz``):

* the spline interpolates the elevations with cubic not-a-knot end conditions on both axes (the
  DEM's nodes are the knots, but the second and the last but one), as CasADi's ``bspline``
  interpolant and scipy's ``RectBivariateSpline(kx=3, ky=3, s=0)`` (FITPACK, P. Dierckx, *Curve and
  Surface Fitting with Splines*, 1993, ch. 2) both do; the coefficients are FITPACK's
  (``RectBivariateSpline.tck``), so :meth:`data` is the DEM's origin, spacings and nx * ny
  coefficients;
* on an even grid the knots in the normalised coordinate s = (x - x_0) / dx are integers that
  depend on the node count alone: each node interval i (i <= s < i + 1) is weighed by four
  consecutive coefficients from ``first[i]`` on, each times a cubic in u = s - i
  (:meth:`Axis.table`), so the structure (:class:`GridSpline`) is the grid's shape, and the DEM's
  origin, spacing and coefficients are the parameter vector.

A point's interval is found by ``floor`` (MX, :meth:`GridSpline.gathered`), and its sixteen
coefficients gathered from the parameter vector outside every derivative, as the envelope's
parametric rows do (:mod:`planner.parametric_envelope`): an interval is piecewise constant in the
point, so the elevation and the slope are, interval by interval, smooth functions of the point and
of the gathered data (:attr:`GridSpline.local`), whose derivatives :mod:`planner.ocp` assembles
into the NLP's. As :meth:`planner.terrain.GridTerrain.clearance_exprs`, the point is clamped to the
DEM's extent, and the slope is the spline's at the clamped point.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline

from planner.terrain import SLOPE_EPS, GridTerrain

DEGREE = 3
ROW = 2 + 4 * 4          # an interval's table row: its index i, its first coefficient, four cubics in u
GEOMETRY = 4             # x_0, dx, y_0, dy: the parameter vector's head, before the coefficients
EVEN_RTOL = 1e-9         # an axis is even when its spacings agree to this part of the mean spacing
# a point's outputs, order by order: (z, slope); their gradients in (x, y); their Hessians' upper triangles
VALUES, GRADIENTS, HESSIANS = 2, 4, 6


def even(axis: np.ndarray) -> bool:
    """Whether ``axis``'s nodes are evenly spaced (to :data:`EVEN_RTOL`)."""
    d = np.diff(np.asarray(axis, float))
    return bool(np.all(np.abs(d - d.mean()) <= EVEN_RTOL * abs(d.mean())))


def supports(terrain) -> bool:
    """Whether ``terrain``'s spline can be parameters: a DEM on evenly spaced axes."""
    return isinstance(terrain, GridTerrain) and even(terrain.x) and even(terrain.y)


@dataclass(frozen=True)
class Axis:
    """One axis of a not-a-knot cubic spline on ``n`` evenly spaced nodes, normalised (nodes 0 .. n - 1)."""

    n: int

    @cached_property
    def knots(self) -> np.ndarray:
        """Not-a-knot: the nodes, but the second and the last but one; the ends four times."""
        inner = np.arange(2, self.n - 2, dtype=float)
        return np.r_[[0.0] * 4, inner, [self.n - 1.0] * 4]

    @cached_property
    def table(self) -> np.ndarray:
        """(n - 1, ROW): per node interval i, i itself, the first of the four coefficients that
        weigh there, and their weights' cubics in u = s - i (coefficient first + a weighs
        sum_p T[a, p] u^p)."""
        t, n = self.knots, self.n
        out = np.zeros((n - 1, ROW))
        u = np.array([0.125, 0.375, 0.625, 0.875])        # inside the interval: its own polynomial piece
        vander = np.vander(u, 4, increasing=True)
        for i in range(n - 1):
            span = int(np.searchsorted(t, i + 0.5, side="right") - 1)
            first = span - DEGREE
            basis = np.array([BSpline(t, np.eye(n)[first + a], DEGREE, extrapolate=False)(i + u) for a in range(4)])
            out[i] = np.r_[i, first, np.linalg.solve(vander, basis.T).T.ravel()]
        return out

    @cached_property
    def table_mx(self) -> ca.MX:
        return ca.MX(ca.DM(self.table.ravel()))


def weights(u, row) -> list:
    """The four weights of a point at ``u`` in its interval on the coefficients from the row's first on."""
    return [row[2 + 4 * a] + u * (row[3 + 4 * a] + u * (row[4 + 4 * a] + u * row[5 + 4 * a])) for a in range(4)]


@dataclass(frozen=True)
class GridSpline:
    """The parametric spline's structure: the DEM's node counts north (``nx``) and east (``ny``)."""

    nx: int
    ny: int

    @property
    def size(self) -> int:
        """The parameter vector's length: x_0, dx, y_0, dy [m], then the nx * ny coefficients [m]."""
        return GEOMETRY + self.nx * self.ny

    @property
    def axes(self) -> tuple[Axis, Axis]:
        return _axis(self.nx), _axis(self.ny)

    @staticmethod
    def of(terrain: GridTerrain) -> "GridSpline":
        return GridSpline(len(terrain.x), len(terrain.y))

    def data(self, terrain: GridTerrain) -> np.ndarray:
        """The parameter vector of ``terrain`` (this structure, evenly spaced): its origin, spacings
        and FITPACK's coefficients of the interpolating spline, c[i, j] at i * ny + j."""
        if GridSpline.of(terrain) != self or not supports(terrain):
            raise ValueError(f"this DEM ({len(terrain.x)} x {len(terrain.y)} nodes) is not the {self.nx} x {self.ny} "
                             "evenly spaced grid the NLP was built for")
        tx, ty, c = terrain.spline_coefficients()
        x, y = terrain.x, terrain.y
        dx, dy = (x[-1] - x[0]) / (self.nx - 1), (y[-1] - y[0]) / (self.ny - 1)
        for t, ax, origin, step in ((tx, self.axes[0], x[0], dx), (ty, self.axes[1], y[0], dy)):
            if not np.allclose((t - origin) / step, ax.knots, rtol=0, atol=1e-6):
                raise ValueError("the DEM's spline is not the not-a-knot cubic on its nodes")
        return np.r_[x[0], dx, y[0], dy, np.ravel(c)]

    def local_symbols(self):
        """The symbols of one point's local Function: the point, the geometry, its rows, its coefficients."""
        return (ca.SX.sym("px"), ca.SX.sym("py"), ca.SX.sym("geometry", GEOMETRY), ca.SX.sym("rx", ROW),
                ca.SX.sym("ry", ROW), ca.SX.sym("c", 16))

    @cached_property
    def local(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """Three SX Functions of one point (x, y, geometry, its two rows, its 16 coefficients):
        (z, slope) [m, -]; and their gradients in (x, y) (dz/dx, dz/dy, ds/dx, ds/dy); and also
        their Hessians' upper triangles (z_xx, z_xy, z_yy, s_xx, s_xy, s_yy)."""
        px, py, geo, rx, ry, c = self.local_symbols()
        x0, dx, y0, dy = ca.vertsplit(geo)
        # the spline and its slope at a clamped point (a, b): its gradient in the clamped coordinates
        a, b = ca.SX.sym("a"), ca.SX.sym("b")
        wa = weights((a - x0) / dx - rx[0], rx)
        wb = weights((b - y0) / dy - ry[0], ry)
        z = sum(wa[i] * wb[j] * c[4 * i + j] for i in range(4) for j in range(4))
        grad = ca.gradient(z, ca.vertcat(a, b))
        s = ca.sqrt(ca.sumsqr(grad) + SLOPE_EPS)
        at = ca.Function("dem_at", [a, b, geo, rx, ry, c], [z, s])
        xc = ca.fmin(ca.fmax(px, x0), x0 + (self.nx - 1) * dx)
        yc = ca.fmin(ca.fmax(py, y0), y0 + (self.ny - 1) * dy)
        zv, sv = at(xc, yc, geo, rx, ry, c)
        p = ca.vertcat(px, py)
        g = ca.vertcat(ca.jacobian(zv, p).T, ca.jacobian(sv, p).T)
        hz, hs = ca.hessian(zv, p)[0], ca.hessian(sv, p)[0]
        h = ca.vertcat(hz[0, 0], hz[0, 1], hz[1, 1], hs[0, 0], hs[0, 1], hs[1, 1])
        args = [px, py, geo, rx, ry, c]
        vals = ca.vertcat(zv, sv)
        return (ca.Function("dem", args, [vals]), ca.Function("dem_grad", args, [vals, g]),
                ca.Function("dem_hess", args, [vals, g, h]))

    def gathered(self, x: ca.MX, y: ca.MX, P: ca.MX, at: int) -> list:
        """Every argument of :attr:`local` at the points (x, y) (MX rows 1 x N), the parameter
        vector in P from index ``at`` on (gathered from P itself, never sliced)."""
        n = x.numel()
        geo = P[at: at + GEOMETRY]
        rows, firsts = [], []
        for v, origin, step, ax in ((x, geo[0], geo[1], self.axes[0]), (y, geo[2], geo[3], self.axes[1])):
            s = (ca.fmin(ca.fmax(v, origin), origin + (ax.n - 1) * step) - origin) / step
            i = ca.fmin(ca.fmax(ca.floor(s), 0), ax.n - 2)
            idx = ca.vec(ca.repmat(ROW * i, ROW, 1) + ca.repmat(ca.DM(np.arange(ROW)), 1, n))
            r = ca.reshape(ax.table_mx[idx], ROW, n)
            rows.append(r)
            firsts.append(r[1, :])
        offsets = np.array([a * self.ny + b for a in range(4) for b in range(4)], float) + at + GEOMETRY
        first = firsts[0] * self.ny + firsts[1]
        idx = ca.vec(ca.repmat(first, 16, 1) + ca.repmat(ca.DM(offsets), 1, n))
        return [x, y, ca.repmat(geo, 1, n), rows[0], rows[1], ca.reshape(P[idx], 16, n)]

    def at(self, x: ca.MX, y: ca.MX, P: ca.MX, at: int = 0, order: int = 0) -> list:
        """At the points (x, y) (MX 1 x N), the DEM's data in P from ``at`` on: (z, slope) (2 x N);
        with ``order`` 1 their gradients too (4 x N), with 2 their Hessians too (6 x N)."""
        out = self.local[order].map(x.numel())(*self.gathered(x, y, P, at))
        return [out] if order == 0 else list(out)

    def value(self, x: np.ndarray, y: np.ndarray, data: np.ndarray) -> np.ndarray:
        """(z, slope) at the points (x, y) numerically (2 x N), with the parameter vector ``data``."""
        x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
        return np.array(_value_function(self, x.size)(x.reshape(1, -1), y.reshape(1, -1), data))


@lru_cache(maxsize=16)
def _axis(n: int) -> Axis:
    return Axis(n)


@lru_cache(maxsize=16)
def _value_function(spline: GridSpline, n: int) -> ca.Function:
    """:meth:`GridSpline.value`'s Function at n points, built once: the NLP's own gathers and spline."""
    xs, ys, P = ca.MX.sym("x", 1, n), ca.MX.sym("y", 1, n), ca.MX.sym("P", spline.size)
    return ca.Function("dem_value", [xs, ys, P], spline.at(xs, ys, P))
