"""CasADi's ``smooth_linear`` B-spline interpolant, rebuilt so that its data can be an argument.

The planner's envelope constraint is a set of CasADi interpolants
(``ca.interpolant(name, "bspline", grid, data, {"algorithm": "smooth_linear"})``,
:mod:`planner.envelope_constraint`). Their data are constants of every NLP built on them, so an NLP
can only be built once the failure's envelope is known. This module is the same spline with the
data apart from the structure: the knots, each knot span's basis polynomials and the map from data
to coefficients depend on the grid only, and the data are a vector given at evaluation (issue 12:
solvers built before the failure).

The spline, as CasADi 3.8.2 builds it (read from its serialised Function and checked against it in
``tests/test_prebuilt.py``, to 1e-12 on random data and points in one, two and three
dimensions):

* degree 3 on every axis; on an axis with nodes g_0 < ... < g_m and delta = ``SMOOTH_FRAC`` times
  the axis's least node spacing, the knots are g_0 four times, g_0 + delta, then g_i - delta, g_i,
  g_i + delta for every inner node, g_m - delta and g_m four times (3m + 7 knots, 3m + 3
  coefficients): a spline close to the piecewise-linear interpolant, rounded within delta of a node;
* the coefficients are the data's (multi)linear interpolation at the knots' Greville abscissae
  (each coefficient's point: the mean of the three knots after its first), Schoenberg's
  variation-diminishing approximation (de Boor, *A Practical Guide to Splines*, 1978, ch. XI), so
  they are linear in the data, axis by axis;
* zero outside the knots (the planner clamps every argument inside, or pads a periodic one).

The coefficients being linear in the data, the spline is a sum over the data themselves: on each knot
span j (t_j <= x < t_j+1) of an axis, the four coefficients that weigh there are interpolated from
``WINDOW`` consecutive nodes' data (3: each coefficient interpolates two neighbouring nodes, and four
consecutive coefficients' abscissae lie within three; checked on every grid, one that needed more
would not be represented, :attr:`SplineAxis.representable`), so a point's value is the sum of
WINDOW^d data, each times a product of one cubic polynomial per axis in the span's fraction
s = (x - t_j) / (t_j+1 - t_j) (computed once per axis from the knots: :attr:`SplineAxis.table`). The
data are then the parameter vector (7 216 values for the envelope's splines, against 191 664
coefficients). A point's span is found with ``casadi.low`` (MX) or ``numpy.searchsorted``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import product

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline

SMOOTH_FRAC = 0.1      # CasADi's smooth_linear_frac default: the rounding's half-width per least node spacing
DEGREE = 3
WINDOW = 3             # data nodes that weigh on a knot span, per axis
ROW = 3 + 4 * WINDOW   # a span's table row: t_j, 1 / (t_j+1 - t_j), its first data node, WINDOW cubics


class WindowError(ValueError):
    """A knot span weighed by more than WINDOW data nodes: the grid is not represented."""


@dataclass(frozen=True, eq=False)
class SplineAxis:
    """One axis of a :class:`SmoothSpline`: its nodes and what follows from them."""

    nodes: np.ndarray

    def __post_init__(self):
        g = np.asarray(self.nodes, float)
        if g.ndim != 1 or len(g) < WINDOW or np.any(np.diff(g) <= 0):
            raise ValueError(f"a spline axis needs at least {WINDOW} strictly increasing nodes, got {self.nodes!r}")
        object.__setattr__(self, "nodes", g)

    @cached_property
    def knots(self) -> np.ndarray:
        g = self.nodes
        d = SMOOTH_FRAC * np.diff(g).min()
        inner = [v for x in g[1:-1] for v in (x - d, x, x + d)]
        return np.array([g[0]] * 4 + [g[0] + d] + inner + [g[-1] - d] + [g[-1]] * 4)

    @property
    def size(self) -> int:
        """The number of coefficients on this axis."""
        return len(self.knots) - DEGREE - 1

    @cached_property
    def interpolation(self) -> np.ndarray:
        """(coefficients, nodes): the coefficients from the data, linear interpolation at the Greville abscissae."""
        t, g = self.knots, self.nodes
        grev = np.array([t[i + 1: i + DEGREE + 1].mean() for i in range(self.size)])
        return np.array([np.interp(grev, g, e) for e in np.eye(len(g))]).T

    @property
    def first_span(self) -> int:
        return DEGREE

    @property
    def last_span(self) -> int:
        return len(self.knots) - DEGREE - 2

    @cached_property
    def table(self) -> np.ndarray:
        """(knots - 1, ROW): per span j, t_j, 1 / (t_j+1 - t_j), the first of the WINDOW data nodes
        that weigh there, and their weights' cubics in s (weight of node first + p = sum_b
        Q[p, b] s^b); degenerate spans are zero."""
        t = self.knots
        out = np.zeros((len(t) - 1, ROW))
        A = self.interpolation
        for j in range(self.first_span, self.last_span + 1):
            x = t[j] + np.linspace(0.0, 1.0, 4) * (t[j + 1] - t[j])
            x[-1] = np.nextafter(t[j + 1], t[j])          # the span's own polynomial at its right end
            vander = np.vander((x - t[j]) / (t[j + 1] - t[j]), 4, increasing=True)
            basis = np.array([BSpline(t, np.eye(self.size)[j - DEGREE + a], DEGREE, extrapolate=False)(x)
                              for a in range(4)])          # (4, 4 points)
            P = np.linalg.solve(vander, np.nan_to_num(basis).T).T          # coefficient a's cubic
            M = A[j - DEGREE: j + 1]                                       # (4, nodes)
            # a Greville abscissa on a node weighs its neighbours by rounding (1e-16): not counted
            used = np.flatnonzero(np.abs(M).sum(axis=0) > 1e-12)
            first = int(min(used.min(), len(self.nodes) - WINDOW))
            if used.max() - first >= WINDOW:
                raise WindowError(f"a knot span of axis {self.nodes!r} is weighed by more than {WINDOW} nodes")
            Q = M[:, first: first + WINDOW].T @ P                          # (WINDOW, 4)
            out[j] = np.r_[t[j], 1.0 / (t[j + 1] - t[j]), first, Q.ravel()]
        return out

    @cached_property
    def representable(self) -> bool:
        """Whether every knot span is weighed by at most WINDOW nodes (so on every grid tried: 300
        random uneven ones, node spacings 0.01-3, matched CasADi's spline to 5e-13)."""
        try:
            self.table
        except WindowError:
            return False
        return True

    @cached_property
    def table_mx(self) -> ca.MX:
        """:attr:`table`, span-major, as an MX constant (ROW values per span)."""
        return ca.MX(ca.DM(self.table.ravel()))

    @cached_property
    def knots_dm(self) -> ca.DM:
        return ca.DM(self.knots)

    def span(self, x: np.ndarray) -> np.ndarray:
        """The span of each point (numpy), clamped to the spline's first and last."""
        return np.clip(np.searchsorted(self.knots, x, side="right") - 1, self.first_span, self.last_span)


def span_weights(x, row):
    """The WINDOW weights of a point ``x`` on its span's data nodes, from the span's table ``row``
    (:attr:`SplineAxis.table`): numpy or CasADi."""
    s = (x - row[0]) * row[1]
    return [row[3 + 4 * p] + s * (row[4 + 4 * p] + s * (row[5 + 4 * p] + s * row[6 + 4 * p])) for p in range(WINDOW)]


@dataclass(frozen=True, eq=False)
class SmoothSpline:
    """A tensor-product ``smooth_linear`` spline on ``axes`` (each a node vector); data are
    arrays of shape (len(axes[0]), len(axes[1]), ...), flattened in C order."""

    axes: tuple

    def __post_init__(self):
        object.__setattr__(self, "axes", tuple(a if isinstance(a, SplineAxis) else SplineAxis(a) for a in self.axes))

    @property
    def dim(self) -> int:
        return len(self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        """The data's shape."""
        return tuple(len(a.nodes) for a in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def block(self) -> int:
        """Data that weigh on one point: WINDOW^dim."""
        return WINDOW ** self.dim

    def check(self, data: np.ndarray) -> np.ndarray:
        """``data`` as this spline's flat data vector, its shape checked."""
        c = np.asarray(data, float)
        if c.shape != self.shape:
            raise ValueError(f"spline data of shape {c.shape}, the grid's is {self.shape}")
        return c.ravel()

    @cached_property
    def _strides(self) -> np.ndarray:
        return np.array([int(np.prod(self.shape[k + 1:])) for k in range(self.dim)])

    @cached_property
    def offsets(self) -> np.ndarray:
        """The flat offsets of a point's WINDOW^dim data from its first, in the order of
        :func:`tensor_weights`."""
        return np.array([int(np.dot(o, self._strides)) for o in product(range(WINDOW), repeat=self.dim)])

    def first(self, firsts) -> object:
        """The flat index of the first datum that weighs at points whose first node on each axis is ``firsts``."""
        return sum(firsts[k] * int(self._strides[k]) for k in range(self.dim))

    def value(self, points: np.ndarray, data: np.ndarray) -> np.ndarray:
        """The spline at ``points`` (dim, N), numerically: (N,). Points are clamped to the knots."""
        x = np.atleast_2d(np.asarray(points, float))
        rows = [ax.table[ax.span(x[k])].T for k, ax in enumerate(self.axes)]
        w = tensor_weights([span_weights(x[k], rows[k]) for k in range(self.dim)])
        idx = self.first([r[2].astype(int) for r in rows])[None, :] + self.offsets[:, None]
        return np.einsum("kn,kn->n", self.check(data)[idx], np.array(w))

    def spans_mx(self, points: ca.MX) -> list:
        """The span of each point (MX, dim x N): one (1 x N) MX per axis, clamped."""
        out = []
        for k, ax in enumerate(self.axes):
            j = ca.low(ax.knots_dm, points[k, :].T).T
            out.append(ca.fmin(ca.fmax(j, ax.first_span), ax.last_span))
        return out

    def gather_mx(self, spans: list, data: ca.MX, at: int = 0) -> tuple[list, ca.MX]:
        """For points in ``spans`` (MX rows of :meth:`spans_mx`): per axis the (ROW x N) table rows,
        and the (WINDOW^dim x N) data that weigh on them, gathered from ``data`` (this spline's
        from index ``at`` on)."""
        n = spans[0].numel()
        rows = []
        for k, ax in enumerate(self.axes):
            idx = ca.vec(ca.repmat(ROW * spans[k], ROW, 1) + ca.repmat(ca.DM(np.arange(ROW)), 1, n))
            rows.append(ca.reshape(ax.table_mx[idx], ROW, n))
        first = self.first([r[2, :] for r in rows])
        idx = ca.vec(ca.repmat(first, self.block, 1) + ca.repmat(ca.DM(self.offsets + at), 1, n))
        return rows, ca.reshape(data[idx], self.block, n)


def tensor_weights(per_axis: list) -> list:
    """The WINDOW^dim products of each axis's weights, the last axis fastest."""
    w = per_axis[0]
    for nxt in per_axis[1:]:
        w = [a * b for a in w for b in nxt]
    return w


def local_value(x: list, rows: list, c) -> object:
    """The spline at one point ``x`` (one value per axis) from its spans' table ``rows`` and the
    WINDOW^dim data ``c`` that weigh on it (numpy or CasADi SX): the part that is differentiated."""
    w = tensor_weights([span_weights(x[k], rows[k]) for k in range(len(x))])
    return sum(w[i] * c[i] for i in range(len(w)))
