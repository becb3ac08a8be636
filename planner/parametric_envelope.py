"""The envelope constraint with its data as NLP parameters, and its own derivatives.

:class:`planner.envelope_constraint.EnvelopeConstraint` is, in its polar form, the row
r(theta, h, gamma) - margin - |u| >= 0, u = ((V - c_V(h, gamma)) / s_V, (psidot - c_psi(h, gamma)) / s_psi),
theta = atan2(u_psi, u_V); in its band form, four rows from the splines q, e (h, gamma) and c, w (s, h,
gamma). Both are CasADi ``smooth_linear`` B-splines whose data are baked into every NLP built on them.
:class:`PolarRows` and :class:`BandRows` are the same rows with the splines rebuilt by
:mod:`planner.smooth_spline` (the same splines, to rounding), so that their data are a parameter
vector filled at the failure (``data``) and the NLP is built before it (issue 12).

How the row is differentiated matters more than how it is evaluated. Written as an MX graph that
gathers each node's spline coefficients by a symbolic index, CasADi colours the Jacobian and Hessian of the
whole graph, and each IPOPT iteration cost 1.5 times the SX NLP's (thirteenth stop, docs/planner.md).
Here the gathers stay outside every derivative: a node's spans are piecewise constant in the node, so
each row is, span by span, a smooth function of the node's (h, V, gamma, psidot) and of the 3^d
data and table rows the spans select. One SX Function of those (``local``) gives the rows' values,
gradients and Hessians in the node, mapped over the nodes; the NLP's own
Jacobian and Hessian are assembled from them and from the rest of the NLP's SX derivatives, and given
to IPOPT as ``nlpsol``'s ``jac_g``, ``grad_f`` and ``hess_lag`` (:mod:`planner.ocp`).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, fields
from functools import cached_property, lru_cache

import casadi as ca
import numpy as np

from planner.envelope_constraint import N_BAND
from planner.smooth_spline import ROW, WINDOW, SmoothSpline, SplineAxis, local_value

_DATA: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()   # each envelope constraint's parameter vector
PAD = 4            # periodic pad of the polar angle on each side (EnvelopeConstraint._set_radius)
HESS_PAIRS = tuple((a, b) for a in range(4) for b in range(a, 4))   # a node's (h, V, gamma, psidot) pairs, a <= b


class _Rows:
    """What the two forms' parametric rows share: the data vector (computed once per envelope
    constraint), the gathers, the node Functions and their mapped evaluation. A form defines
    ``form``, ``rows_per_node``, ``_splines`` (its (h, gamma) spline, of which it has two, its
    three-axis spline, and how many of those), ``_data``, ``_arguments`` (the node Functions'
    arguments after z), ``_node_rows`` (its rows at one node, SX) and ``_third`` (the third axis's
    argument at a node, SX)."""

    @property
    def key(self) -> tuple:
        """What an NLP built on these rows bakes in: the form and every field of the structure."""
        return (self.form, *(getattr(self, f.name) for f in fields(self)))

    def data(self, ec) -> np.ndarray:
        """The parameter vector of a failure's envelope constraint ``ec`` (its structure must be
        this one); computed once per constraint (every NLP of a flight takes it)."""
        if parametric_rows(ec) is not self:
            raise ValueError("this envelope constraint's structure (form, grid, scale, margin) is not the one "
                             "the NLP was built for")
        if ec not in _DATA:
            _DATA[ec] = self._data(ec)
        return _DATA[ec]

    def _clamped(self, h, gamma):
        h0, h1, g0, g1 = self.h[0], self.h[-1], self.gamma[0], self.gamma[-1]
        hh = self.frozen_h if self.frozen_h is not None else ca.fmin(ca.fmax(h, h0), h1)
        return hh, ca.fmin(ca.fmax(gamma, g0), g1)

    def _hg_mx(self, Z: ca.MX) -> ca.MX:
        """The (h, gamma) the splines take at the nodes Z (MX, clamped)."""
        h, gamma = self._clamped(Z[0, :], Z[2, :])
        if self.frozen_h is not None:
            h = ca.MX(ca.DM.ones(1, Z.shape[1]) * self.frozen_h)
        return ca.vertcat(h, gamma)

    @property
    def size(self) -> int:
        """The parameter vector's length: the two (h, gamma) splines' data, then the three-axis ones'."""
        plane, solid, solids = self._splines
        return 2 * plane.size + solids * solid.size

    @cached_property
    def _first_stage(self) -> ca.Function:
        """SX Function of a node: (z, its (h, gamma) spans' rows, the two (h, gamma) splines' data
        there) -> the third axis's argument, where the three-axis splines' spans are looked up
        (polar: the polar angle; band: the fraction of the turn-rate extent)."""
        z, rh, rg = ca.SX.sym("z", 4), ca.SX.sym("rh", ROW), ca.SX.sym("rg", ROW)
        c1, c2 = ca.SX.sym("c1", WINDOW**2), ca.SX.sym("c2", WINDOW**2)
        x = self._third(*(ca.vertsplit(a) for a in (z, rh, rg, c1, c2)))
        return ca.Function(f"{self.form}_third_axis", [z, rh, rg, c1, c2], [x])

    def _gathered(self, Z: ca.MX, P: ca.MX, at: int) -> list:
        """Every argument of :attr:`local` at the nodes Z (MX 4 x n), the data those of
        :meth:`data` in the vector P from index ``at`` on (gathered from P itself: a slice of it
        would copy it at every evaluation): the (h, gamma) spans first, then the third axis's."""
        plane, solid, solids = self._splines
        n2, n3 = plane.size, solid.size
        hg = self._hg_mx(Z)
        spans_hg = plane.spans_mx(hg)
        (rh, rg), c1 = plane.gather_mx(spans_hg, P, at)
        _, c2 = plane.gather_mx(spans_hg, P, at + n2)
        x = self._first_stage.map(Z.shape[1])(Z, rh, rg, c1, c2)
        spans = solid.spans_mx(ca.vertcat(x, hg))
        (r3, _, _), c3 = solid.gather_mx(spans, P, at + 2 * n2)
        rest = [solid.gather_mx(spans, P, at + 2 * n2 + k * n3)[1] for k in range(1, solids)]
        return [Z, rh, rg, r3, c1, c2, c3, *rest]

    @cached_property
    def local(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """Three SX Functions of one node: (z (4), the table rows and data its spans select) ->
        its rows (rows_per_node); the rows and their gradients in z (4 per row, row after row);
        the rows, gradients and Hessians' upper triangles (10 per row, in HESS_PAIRS' order)."""
        z = ca.SX.sym("z", 4)
        args = [ca.SX.sym(name, k) for name, k in self._arguments]
        rows = self._node_rows(ca.vertsplit(z), *[ca.vertsplit(a) for a in args])
        grad = ca.vertcat(*[ca.jacobian(r, z).T for r in rows])       # sparse: structural zeros kept
        tri = []
        for r in rows:
            hess = ca.hessian(r, z)[0]
            tri += [hess[a, b] for a, b in HESS_PAIRS]
        rows, args = ca.vertcat(*rows), [z, *args]
        name = f"{self.form}_rows"
        return (ca.Function(name, args, [rows]), ca.Function(f"{name}_grad", args, [rows, grad]),
                ca.Function(f"{name}_hess", args, [rows, grad, ca.vertcat(*tri)]))

    @cached_property
    def patterns(self) -> tuple[np.ndarray, np.ndarray]:
        """Which of :attr:`local`'s gradient entries (rows_per_node, 4) and Hessian entries
        (rows_per_node, 10) are structurally nonzero: the NLP's Jacobian and Hessian hold only
        those, as CasADi's own of the baked rows do (a band row e - p does not depend on V)."""
        f = self.local[2]
        out = f.sparsity_out(1), f.sparsity_out(2)
        grad, hess = (np.array(ca.DM(sp, 1)).ravel() > 0 if sp.nnz() else np.zeros(sp.numel(), bool) for sp in out)
        return grad.reshape(self.rows_per_node, 4), hess.reshape(self.rows_per_node, len(HESS_PAIRS))

    def rows(self, Z: ca.MX, P: ca.MX, at: int = 0, order: int = 2) -> list:
        """At the nodes Z (MX 4 x n, physical units), with :meth:`data` in P from index ``at``:
        the rows (rows_per_node x n); with ``order`` 1 their gradients in the node too (4 per row
        x n); with 2 also their Hessians' upper triangles (10 per row x n)."""
        out = self.local[order].map(Z.shape[1])(*self._gathered(Z, P, at))
        return [out] if order == 0 else list(out)

    def value(self, Z: np.ndarray, data: np.ndarray) -> np.ndarray:
        """The least of the rows at nodes Z (4 x n) numerically, with the parameter vector ``data``."""
        z, c = ca.MX.sym("Z", 4, Z.shape[1]), ca.MX.sym("C", self.size)
        return np.array(ca.Function("rows", [z, c], self.rows(z, c, order=0))(Z, data)).min(axis=0)


@dataclass(frozen=True, eq=False)
class PolarRows(_Rows):
    """The polar row's structure: the envelope grid (h, gamma) [m, rad], the number of polar
    angles, the normalising ranges (s_V [m/s], s_psi [rad/s]), the margin and an optional frozen
    altitude. Nothing here depends on the failure; :meth:`data` takes it."""

    h: tuple
    gamma: tuple
    n_theta: int
    scale: tuple
    margin: float
    frozen_h: float | None = None
    form = "polar"
    rows_per_node = 1

    @cached_property
    def theta(self) -> np.ndarray:
        th = np.linspace(-np.pi, np.pi, self.n_theta, endpoint=False)
        return np.concatenate([th[-PAD:] - 2 * np.pi, th, th[:PAD] + 2 * np.pi])

    @cached_property
    def centroid(self) -> SmoothSpline:
        return SmoothSpline((np.array(self.h), np.array(self.gamma)))

    @cached_property
    def radius(self) -> SmoothSpline:
        return SmoothSpline((self.theta, np.array(self.h), np.array(self.gamma)))

    @property
    def _splines(self) -> tuple[SmoothSpline, SmoothSpline, int]:
        return self.centroid, self.radius, 1

    def _data(self, ec) -> np.ndarray:
        r = ec.radius_data
        rx = np.concatenate([r[..., -PAD:], r, r[..., :PAD]], axis=2)
        cV, cP = ec.centroid_data
        return np.concatenate([self.centroid.check(cV), self.centroid.check(cP),
                               self.radius.check(np.transpose(rx, (2, 0, 1)))])

    def _polar(self, z, rh, rg, cV, cP):
        """(theta, rho, h, gamma) of a node z = (h, V, gamma, psidot): its polar angle and radius
        about the centroid, from its (h, gamma) spans' rows and the centroid splines' data that
        weigh there, and the altitude and flight-path angle the splines take (clamped, SX)."""
        hh, gg = self._clamped(z[0], z[2])
        u = (z[1] - local_value([hh, gg], [rh, rg], cV)) / self.scale[0]
        w = (z[3] - local_value([hh, gg], [rh, rg], cP)) / self.scale[1]
        return ca.atan2(w, u), ca.sqrt(u**2 + w**2 + 1e-12), hh, gg

    _arguments = (("rh", ROW), ("rg", ROW), ("rt", ROW), ("cV", WINDOW**2), ("cP", WINDOW**2), ("cr", WINDOW**3))

    def _node_rows(self, z, rh, rg, rt, cV, cP, cr) -> list:
        theta, rho, hh, gg = self._polar(z, rh, rg, cV, cP)
        return [local_value([theta, hh, gg], [rt, rh, rg], cr) - self.margin - rho]

    def _third(self, z, rh, rg, cV, cP):
        return self._polar(z, rh, rg, cV, cP)[0]


@dataclass(frozen=True, eq=False)
class BandRows(_Rows):
    """The band form's four rows (:func:`planner.envelope_constraint.band_data`): per (h, gamma) the
    turn-rate extent's centre q and half-width e, and at each fraction s of it the speeds' centre c
    and half-width w; the structure as :class:`PolarRows`'s, with the number of fractions."""

    h: tuple
    gamma: tuple
    n_band: int
    scale: tuple
    margin: float
    frozen_h: float | None = None
    form = "band"
    rows_per_node = 4

    @cached_property
    def extent(self) -> SmoothSpline:
        return SmoothSpline((np.array(self.h), np.array(self.gamma)))

    @cached_property
    def speeds(self) -> SmoothSpline:
        return SmoothSpline((np.linspace(0.0, 1.0, self.n_band), np.array(self.h), np.array(self.gamma)))

    @property
    def _splines(self) -> tuple[SmoothSpline, SmoothSpline, int]:
        return self.extent, self.speeds, 2

    def _data(self, ec) -> np.ndarray:
        q, e, c, w = ec.band_data
        return np.concatenate([self.extent.check(q), self.extent.check(e),
                               self.speeds.check(np.transpose(c, (2, 0, 1))),
                               self.speeds.check(np.transpose(w, (2, 0, 1)))])

    def _fraction(self, z, rh, rg, cq, ce):
        """(p, e, s, h, gamma) of a node z: its turn rate from the extent's centre and the extent's
        half-width (normalised), the fraction s of the extent it lies at, and the clamped (h, gamma) (SX)."""
        hh, gg = self._clamped(z[0], z[2])
        q, e = local_value([hh, gg], [rh, rg], cq), local_value([hh, gg], [rh, rg], ce)
        p = z[3] / self.scale[1] - q
        s = ca.fmin(ca.fmax(0.5 + p / (2 * ca.fmax(e, 1e-3)), 0.0), 1.0)
        return p, e, s, hh, gg

    _arguments = (("rh", ROW), ("rg", ROW), ("rs", ROW), ("cq", WINDOW**2), ("ce", WINDOW**2), ("cc", WINDOW**3),
                  ("cw", WINDOW**3))

    def _node_rows(self, z, rh, rg, rs, cq, ce, cc, cw) -> list:
        p, e, s, hh, gg = self._fraction(z, rh, rg, cq, ce)
        v = z[1] / self.scale[0] - local_value([s, hh, gg], [rs, rh, rg], cc)
        wd = local_value([s, hh, gg], [rs, rh, rg], cw)
        return [r - self.margin for r in (e - p, e + p, wd - v, wd + v)]

    def _third(self, z, rh, rg, cq, ce):
        return self._fraction(z, rh, rg, cq, ce)[2]


def supports(ec) -> bool:
    """Whether ``ec`` has parametric rows: a grid of at least WINDOW altitudes and flight-path
    angles, each axis representable (:attr:`planner.smooth_spline.SplineAxis.representable`; else
    its NLPs bake it in, planner.ocp)."""
    env = ec.envelope
    return (min(len(env.h), len(env.gamma)) >= WINDOW
            and all(_axis(tuple(map(float, g))).representable for g in (env.h, env.gamma)))


@lru_cache(maxsize=64)
def _axis(nodes: tuple) -> SplineAxis:
    return SplineAxis(np.array(nodes))


def parametric_rows(ec) -> _Rows:
    """The parametric rows of an :class:`~planner.envelope_constraint.EnvelopeConstraint`, one
    object per structure (its splines' tables and Functions are built once)."""
    if not supports(ec):
        raise ValueError(f"an envelope on {len(ec.envelope.h)} altitudes and {len(ec.envelope.gamma)} flight-path "
                         f"angles has no parametric rows (at least {WINDOW} of each, each axis representable)")
    env = ec.envelope
    common = (tuple(map(float, env.h)), tuple(map(float, env.gamma)))
    rest = (tuple(map(float, ec.scale)), float(ec.margin), ec.frozen_h)
    if ec.form == "band":
        return _cached(BandRows, *common, N_BAND, *rest)
    return _cached(PolarRows, *common, ec.n_theta, *rest)


@lru_cache(maxsize=32)
def _cached(cls, *structure):
    return cls(*structure)
