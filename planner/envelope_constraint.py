"""The estimated impaired envelope as one smooth path constraint for the NLP (paper eq. 47).

The estimator is evaluated once for the failure, on the constraint's own uniform (h, gamma) grid
(spanning the database's, at its median altitude step and its angle step). Each slice is turned
into polar form about its centroid c(h, gamma) in coordinates normalised by the database's
ranges, u = ((V - c_V)/s_V, (psidot - c_psi)/s_psi), with the boundary radius r(theta) resampled
on a uniform angle grid. r(theta, h, gamma), c_V(h, gamma) and c_psi(h, gamma) are uniform cubic
B-splines (:mod:`planner.spline`), so the constraint r(theta(u), h, gamma) - |u| >= 0 is one
cheap smooth expression per node (the networks themselves would cost tens of ms per NLP
iteration).

The splines' coefficients are data, not structure (:attr:`EnvelopeConstraint.parameters`): the
NLP rows (:meth:`EnvelopeConstraint.rows`) take them as an NLP parameter, so that an NLP built
for one failure serves every other of the same estimator grid (issue 12: solvers built before the
failure). Its structure (grids, scales, margin, clamps) is :attr:`EnvelopeConstraint.structure`.

The smoothing spline bulges past its data; the radius data are lowered under every bulge until
the constraint admits no point of the networks' own boundaries, on the constraint's slices, the
database's and those midway between either's (``bulge`` reports what is left, normalised). The
spline is linear in its data, so each round is a sparse product on fixed weights.
Valid for star-shaped slices (every MFE slice seen is); a slice the estimator marks empty gets
r = 0. ``frozen_h`` evaluates the envelope at one altitude (the paper's choice).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from envelope.estimator import Envelope
from planner.margins import CONSTRAINT_MARGIN
from planner.spline import UniformSpline, cubic_weights as _cubic

EDGE_SAMPLES = 2          # boundary points checked per polygon edge in the bulge correction
CORRECTION_ROUNDS = 10
REFINE = 2               # the splines' nodes per database step in h and gamma
CORRECTION_GAIN = 1.5      # each round lowers the data under a bulge by this many times its least change
CORRECTION_TOL = 1e-4     # normalised
RHO_EPS = 1e-12           # |u| = sqrt(u^2 + w^2 + RHO_EPS): smooth at the centroid


@dataclass(frozen=True, eq=False)
class EnvelopeConstraint:
    envelope: Envelope
    n_theta: int = 72
    frozen_h: float | None = None
    margin: float = CONSTRAINT_MARGIN   # kept inside the boundary (normalised; planner.margins)

    def __post_init__(self):
        env = self.envelope
        if not np.any(env.exists):
            raise ValueError(f"the estimated envelope of degree {env.degree:g} is empty: no slice holds a steady "
                             "manoeuvre, so there is no path constraint to build")
        (v0, v1), (p0, p1) = env.estimator.meta["V_range"], env.estimator.meta["psidot_range"]
        h, g = _uniform(env.h, REFINE), _uniform(env.gamma, REFINE)
        hg = UniformSpline((h[0], g[0]), (_step(h), _step(g)), (len(h), len(g)), (False, False))
        polar = UniformSpline((-np.pi, h[0], g[0]), (2 * np.pi / self.n_theta, _step(h), _step(g)),
                              (self.n_theta, len(h), len(g)), (True, False, False))
        _set = object.__setattr__
        _set(self, "_scale", (v1 - v0, p1 - p0))
        _set(self, "_hg", hg)
        _set(self, "_polar", polar)
        _set(self, "_bounds", (float(h[0]), float(h[-1]), float(g[0]), float(g[-1])))
        _set(self, "grid", (h, g))
        # the boundary on the constraint's slices (its data), the database's, and midway between the
        # database's (REFINE = 2: the constraint's nodes hold those, but for the paper's 3048 m)
        hs = np.unique(np.r_[h, env.h, _midway(np.asarray(env.h, float))])
        gs = np.unique(np.r_[g, env.gamma, _midway(np.asarray(env.gamma, float))])
        H, G = np.meshgrid(hs, gs, indexing="ij")
        bV, bP, ok = env.estimator.boundary(H.ravel(), G.ravel(), np.full(H.size, env.degree),
                                            allow_extrapolation=True)
        node = np.isin(H.ravel(), h) & np.isin(G.ravel(), g)
        order = np.lexsort((G.ravel()[node], H.ravel()[node]))           # the nodes, h-major
        nV, nP, nok = bV[node][order], bP[node][order], ok[node][order]
        cV = nV.mean(axis=1).reshape(len(h), len(g))
        cP = nP.mean(axis=1).reshape(len(h), len(g))
        sV, sP = self._scale
        th = np.linspace(-np.pi, np.pi, self.n_theta, endpoint=False)
        r = np.zeros((len(h) * len(g), self.n_theta))
        for k in np.flatnonzero(nok):
            u, w = (nV[k] - cV.flat[k]) / sV, (nP[k] - cP.flat[k]) / sP
            ang, rad = np.arctan2(w, u), np.hypot(u, w)
            o = np.argsort(ang)
            r[k] = np.interp(th, ang[o], rad[o], period=2 * np.pi)
        r = np.transpose(r.reshape(len(h), len(g), self.n_theta), (2, 0, 1))   # (theta, h, gamma)
        center = np.r_[hg.coefficients(cV), hg.coefficients(cP)]
        # The smoothing spline is not interpolating: between its data it bulges past the boundary,
        # and between slices the networks' boundary is not the splines' interpolation. Lower the
        # radius data under every bulge until the constraint holds on the networks' own boundary:
        # points along every polygon edge of every slice above (charged to the slices around them).
        ph, pV, pg, pP = _edge_points(H.ravel(), G.ravel(), bV, bP, ok)
        _set(self, "_center", center)
        _, _, rho, theta = self._polar_coordinates(ph, pV, pg, pP, center)
        idx, wts = polar.weights(np.vstack([theta, ph, pg]))
        # the data nodes that carry each point, 4 per axis around its cell, and their weights (the
        # spline's, its pads' shares given to the data they extrapolate: planner.spline)
        kt, wt = _carriers(theta, -np.pi, 2 * np.pi / self.n_theta, self.n_theta, True)
        kh, wh = _carriers(ph, h[0], _step(h), len(h), False)
        kg, wg = _carriers(pg, g[0], _step(g), len(g), False)
        w = wt[:, :, None, None] * wh[:, None, :, None] * wg[:, None, None, :]
        rounds = 0
        over = np.einsum("kn,kn->n", polar.coefficients(r)[idx], wts) - self.margin - rho
        while over.max() > CORRECTION_TOL and rounds < CORRECTION_ROUNDS:
            # each point's excess taken off the data that carry it in proportion to their weights
            # (the least change that removes it: c w_j / |w|^2); a datum keeps the largest asked of it
            # (of the data still above zero: a datum at zero can carry it no lower)
            bad = np.flatnonzero(over > 0)
            corr = np.zeros_like(r)
            at = (kt[bad][:, :, None, None], kh[bad][:, None, :, None], kg[bad][:, None, None, :])
            wb = w[bad] * (r[at] > 0)
            share = wb / np.maximum(np.sum(wb**2, axis=(1, 2, 3), keepdims=True), 1e-300)
            np.maximum.at(corr, at, over[bad][:, None, None, None] * share)
            r = np.maximum(r - CORRECTION_GAIN * corr - (corr > 0) * CORRECTION_TOL, 0.0)
            over = np.einsum("kn,kn->n", polar.coefficients(r)[idx], wts) - self.margin - rho
            rounds += 1
        _set(self, "_radius", polar.coefficients(r))
        _set(self, "bulge", float(max(over.max(), 0.0)))
        _set(self, "correction_rounds", rounds)
        _set(self, "V_bounds", (float(env.V[env.exists].min()), float(env.V[env.exists].max())))
        _set(self, "psidot_bounds", (float(env.psidot[env.exists].min()), float(env.psidot[env.exists].max())))
        # strictly inside the limits of SPEC §10 (-5 <= gamma <= 5 deg), which the trim checks exactly
        _set(self, "gamma_bounds", (float(env.gamma[0]) + 1e-6, float(env.gamma[-1]) - 1e-6))

    # -- the data and the structure
    @property
    def parameters(self) -> np.ndarray:
        """The failure's data: the centroid splines' coefficients (c_V, then c_psi), then the radius
        spline's (:class:`planner.spline.UniformSpline` order)."""
        return np.r_[self._center, self._radius]

    @property
    def n_parameters(self) -> int:
        return 2 * self._hg.size + self._polar.size

    @property
    def structure(self) -> tuple:
        """What an NLP built on :meth:`rows` bakes in: equal for two constraints means one NLP
        serves both (their :attr:`parameters` given at solve time)."""
        return (self._hg, self._polar, self._scale, self.margin, self._bounds, self.frozen_h)

    # -- evaluation
    def _clamped(self, h, gamma, lib):
        h0, h1, g0, g1 = self._bounds
        hh = h * 0 + self.frozen_h if self.frozen_h is not None else lib.fmin(lib.fmax(h, h0), h1)
        return hh, lib.fmin(lib.fmax(gamma, g0), g1)

    def _polar_coordinates(self, h, V, gamma, psidot, center):
        hg = np.vstack([h, gamma])
        n = self._hg.size
        cV, cP = self._hg.value(hg, center[:n]), self._hg.value(hg, center[n:])
        u, w = (V - cV) / self._scale[0], (psidot - cP) / self._scale[1]
        return u, w, np.sqrt(u**2 + w**2 + RHO_EPS), np.arctan2(w, u)

    def value(self, h, V, gamma, psidot) -> np.ndarray:
        """r(theta, h, gamma) - margin - |u| (>= 0 inside), normalised, at many points (numpy)."""
        h, V, gamma, psidot = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (h, V, gamma, psidot)))
        shape = h.shape
        hh, gg = self._clamped(h.ravel(), gamma.ravel(), _NP)
        _, _, rho, theta = self._polar_coordinates(hh, V.ravel(), gg, psidot.ravel(), self._center)
        r = self._polar.value(np.vstack([theta, hh, gg]), self._radius)
        return (r - self.margin - rho).reshape(shape)

    def rows(self, h: ca.MX, V: ca.MX, gamma: ca.MX, psidot: ca.MX, parameters: ca.MX) -> ca.MX:
        """The same as NLP rows (1 x n MX) at n nodes (each argument 1 x n), the data the MX
        symbol ``parameters`` (:attr:`parameters` at solve time)."""
        n = h.shape[1]
        hh, gg = self._clamped(h, gamma, ca)
        nc = self._hg.size
        w2, i2 = self._hg.cell.map(n)(ca.vertcat(hh, gg))
        k2 = w2.shape[0]
        cV = ca.sum1(ca.reshape(parameters[ca.vec(i2)], k2, n) * w2)
        cP = ca.sum1(ca.reshape(parameters[nc + ca.vec(i2)], k2, n) * w2)
        rho, w3, i3 = self._polar_cell.map(n)(V, psidot, cV, cP, hh, gg)
        k3 = w3.shape[0]
        r = ca.sum1(ca.reshape(parameters[2 * nc + ca.vec(i3)], k3, n) * w3)
        return r - self.margin - rho

    @cached_property
    def _polar_cell(self) -> ca.Function:
        """SX: (V, psidot, c_V, c_psi, h, gamma) -> (|u|, the radius cell's weights and indices)."""
        V, P, cV, cP, h, g = (ca.SX.sym(s) for s in ("V", "psidot", "cV", "cP", "h", "g"))
        u, w = (V - cV) / self._scale[0], (P - cP) / self._scale[1]
        wts, idx = self._polar.cell(ca.vertcat(ca.atan2(w, u), h, g))
        return ca.Function("polar_cell", [V, P, cV, cP, h, g], [ca.sqrt(u**2 + w**2 + RHO_EPS), wts, idx])

    @property
    def scale(self) -> tuple[float, float]:
        """The normalising ranges of V [m/s] and psidot [rad/s]: the database's."""
        return self._scale

    def center(self, h, gamma) -> tuple[float, float]:
        hh, gg = self._clamped(np.atleast_1d(float(h)), np.atleast_1d(float(gamma)), _NP)
        n = self._hg.size
        hg = np.vstack([hh, gg])
        return float(self._hg.value(hg, self._center[:n])[0]), float(self._hg.value(hg, self._center[n:])[0])


class _NP:
    fmin, fmax = staticmethod(np.minimum), staticmethod(np.maximum)


def _uniform(x, refine: int = 1) -> np.ndarray:
    """``x`` where it is uniform, else a uniform grid over its span at its median step (the
    database's altitudes include 3048 m, the paper's 10 000 ft, between its 1000 m steps)."""
    x = np.asarray(x, float)
    if len(x) < 2:
        raise ValueError(f"an envelope needs at least two slices on each axis, not {x.tolist()}")
    d = np.diff(x)
    if refine == 1 and np.allclose(d, d[0], rtol=1e-9, atol=0.0):
        return x
    n = int(round((x[-1] - x[0]) / float(np.median(d)))) * refine + 1
    return np.linspace(x[0], x[-1], max(n, 2))


def _step(x: np.ndarray) -> float:
    return float(x[1] - x[0])


def _midway(x: np.ndarray) -> np.ndarray:
    return 0.5 * (x[1:] + x[:-1])


def _carriers(x: np.ndarray, lo: float, step: float, n: int, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """The 4 data nodes (N, 4) that carry each point ``x`` on one axis of a
    :class:`planner.spline.UniformSpline`, and their weights (N, 4): the cell's cubic weights, a
    pad's (linear extrapolation, 2 d_0 - d_1) shared out to the two data it is made of."""
    s = (np.asarray(x, float) - lo) / step
    i = np.clip(np.floor(s), 0, n - (1 if periodic else 2)).astype(int)
    w = np.column_stack(_cubic(s - i))
    k = i[:, None] + np.arange(-1, 3)
    if periodic:
        return k % n, w
    first, last = i == 0, i == n - 2            # the cell takes the pad before node 0, or after node n - 1
    w[first, 1] += 2 * w[first, 0]
    w[first, 2] -= w[first, 0]
    w[first, 0] = 0.0
    w[last, 2] += 2 * w[last, 3]
    w[last, 1] -= w[last, 3]
    w[last, 3] = 0.0
    return np.clip(k, 0, n - 1), w


def _edge_points(H, G, V, P, ok) -> tuple[np.ndarray, ...]:
    """Points along every polygon edge of each existing slice, EDGE_SAMPLES per edge:
    (h, V, gamma, psidot) arrays."""
    s = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)
    nxt = np.roll(np.arange(V.shape[1]), -1)
    n = np.flatnonzero(ok)
    eV = (V[n, :, None] + s * (V[n][:, nxt] - V[n])[..., None]).reshape(len(n), -1)
    eP = (P[n, :, None] + s * (P[n][:, nxt] - P[n])[..., None]).reshape(len(n), -1)
    m = eV.shape[1]
    return np.repeat(H[n], m), eV.ravel(), np.repeat(G[n], m), eP.ravel()
