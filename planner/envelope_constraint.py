"""The estimated impaired envelope as one smooth path constraint for the NLP (paper eq. 47).

The estimator is evaluated once for the failure; each (h, gamma) slice is turned into polar
form about its centroid c(h, gamma) in coordinates normalised by the database's ranges,
u = ((V - c_V)/s_V, (psidot - c_psi)/s_psi), with the boundary radius r(theta) resampled on
a uniform angle grid. r(theta, h, gamma), c_V(h, gamma), c_psi(h, gamma) become CasADi
B-spline interpolants, so the constraint r(theta(u), h, gamma) - |u| >= 0 costs one cheap
smooth expression per node (the networks themselves would cost tens of ms per NLP iteration).
The smoothing spline bulges past its data; the radius data are lowered under every bulge
until the constraint admits no point of the networks' own boundaries (``bulge`` reports what
is left, normalised).
The radius along each ray is that of the polygon's first edge crossing (:func:`ray_radius`): the
part of the slice seen from its centre, whatever the polygon (the networks' polygons, moved inward
by the estimator's margin, are neither star-shaped nor simple). A slice the estimator marks empty
gets a negative radius, the farther from an existing slice the lower (:func:`_below_zero_where_empty`),
and the constraint does not admit its centre either. ``frozen_h`` evaluates the envelope at one
altitude (the paper's choice).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
from scipy.ndimage import distance_transform_edt

from envelope.batch import Batched
from envelope.estimator import Envelope
from planner.margins import CONSTRAINT_MARGIN

EDGE_SAMPLES = 2          # boundary points checked per polygon edge in the bulge correction
CORRECTION_ROUNDS = 6
CORRECTION_TOL = 1e-4     # normalised
CORRECTION_SPREAD = 3.0   # angle steps: the Gaussian width over which each lowering of the radius is spread
CENTRE_RADIUS = 0.01      # normalised: within about this of a slice's centre the radius is blended to its mean


@dataclass(frozen=True, eq=False)
class EnvelopeConstraint:
    envelope: Envelope
    n_theta: int = 72
    frozen_h: float | None = None
    margin: float = CONSTRAINT_MARGIN   # kept inside the boundary (normalised; planner.margins)

    def __post_init__(self):
        env = self.envelope
        (v0, v1), (p0, p1) = env.estimator.meta["V_range"], env.estimator.meta["psidot_range"]
        sV, sP = v1 - v0, p1 - p0
        h, g, ok = env.h, env.gamma, env.exists
        bV, bP = env.V, env.psidot
        cV, cP = bV.mean(axis=2), bP.mean(axis=2)
        th = np.linspace(-np.pi, np.pi, self.n_theta, endpoint=False)
        r = np.zeros((len(h), len(g), self.n_theta))
        for ih, ig in np.ndindex(ok.shape):
            if ok[ih, ig]:
                r[ih, ig] = ray_radius((bV[ih, ig] - cV[ih, ig]) / sV, (bP[ih, ig] - cP[ih, ig]) / sP, th)
        r = _below_zero_where_empty(r, ok)
        object.__setattr__(self, "_scale", (sV, sP))
        fast = {"algorithm": "smooth_linear"}     # a cubic B-spline on the data (no global solve: ms, not s)
        object.__setattr__(self, "_cV", ca.interpolant("env_cV", "bspline", [h, g], cV.ravel(order="F"), fast))
        object.__setattr__(self, "_cP", ca.interpolant("env_cP", "bspline", [h, g], cP.ravel(order="F"), fast))
        object.__setattr__(self, "_bounds", (float(h[0]), float(h[-1]), float(g[0]), float(g[-1])))
        # The smoothing spline is not interpolating: between its data it bulges past the boundary
        # (by up to 0.036 normalised at a 20-deg jam, measured), and between slices the networks'
        # boundary is not the splines' interpolation. Lower the radius data under every bulge until
        # the constraint holds on the networks' own boundary: points along every polygon edge of
        # every slice, and of the slices midway between them (charged to their neighbours).
        pts, owner, centre = _boundary_samples(env)
        dth = 2 * np.pi / self.n_theta
        self._set_radius(r, h, g)
        over, theta = self._excess(*pts)
        rounds = 0
        while over.max() > CORRECTION_TOL and rounds < CORRECTION_ROUNDS:
            k = np.round((theta + np.pi) / dth).astype(int)
            corr = np.zeros((ok.size, self.n_theta))
            for c in range(4):
                np.maximum.at(corr, (owner[:, c], k % self.n_theta), np.maximum(over, 0.0))
            corr = _spread(corr, CORRECTION_SPREAD)
            for c in range(4):                # an empty slice's centre: its owners lowered all round
                np.maximum.at(corr, owner[centre, c], np.maximum(over[centre], 0.0)[:, None])
            corr = corr.reshape(r.shape)
            r = r - 1.5 * corr - (corr > 0) * CORRECTION_TOL
            r[ok] = np.maximum(r[ok], 0.0)
            self._set_radius(r, h, g)
            over, theta = self._excess(*pts)
            rounds += 1
        object.__setattr__(self, "bulge", float(max(over.max(), 0.0)))
        object.__setattr__(self, "correction_rounds", rounds)
        object.__setattr__(self, "V_bounds", (float(env.V[ok].min()), float(env.V[ok].max())))
        object.__setattr__(self, "psidot_bounds", (float(env.psidot[ok].min()), float(env.psidot[ok].max())))
        # strictly inside the limits of SPEC §10 (-5 <= gamma <= 5 deg), which the trim checks exactly
        object.__setattr__(self, "gamma_bounds", (float(env.gamma[0]) + 1e-6, float(env.gamma[-1]) - 1e-6))

    def _set_radius(self, r: np.ndarray, h: np.ndarray, g: np.ndarray) -> None:
        th = np.linspace(-np.pi, np.pi, self.n_theta, endpoint=False)
        pad = 4
        thx = np.concatenate([th[-pad:] - 2 * np.pi, th, th[:pad] + 2 * np.pi])
        rx = np.concatenate([r[..., -pad:], r, r[..., :pad]], axis=2)
        object.__setattr__(self, "_r", ca.interpolant("env_r", "bspline", [thx, h, g],
                                                      np.transpose(rx, (2, 0, 1)).ravel(order="F"),
                                                      {"algorithm": "smooth_linear"}))
        # the mean radius of each slice, which the constraint takes near the centre (_expr)
        object.__setattr__(self, "_rbar", ca.interpolant("env_rbar", "bspline", [h, g], r.mean(axis=2).ravel(order="F"),
                                                         {"algorithm": "smooth_linear"}))

    def _excess(self, h, V, gamma, psidot) -> tuple[np.ndarray, np.ndarray]:
        """expr() at many points (how far the NLP admits them past its margin) and their polar angle."""
        hs, Vs, gs, ps = ca.SX.sym("h"), ca.SX.sym("V"), ca.SX.sym("g"), ca.SX.sym("p")
        hg = ca.vertcat(hs, gs)
        theta = ca.atan2((ps - self._cP(hg)) / self._scale[1], (Vs - self._cV(hg)) / self._scale[0])
        f = ca.Function("excess", [hs, Vs, gs, ps], [self._expr(hs, Vs, gs, ps), theta]).map(len(h))
        e, t = f(h, V, gamma, psidot)
        return np.array(e).ravel(), np.array(t).ravel()

    def expr(self, h, V, gamma, psidot):
        """r(theta, h, gamma) - |u| (>= 0 inside), CasADi, normalised units."""
        h0, h1, g0, g1 = self._bounds
        hh = self.frozen_h if self.frozen_h is not None else ca.fmin(ca.fmax(h, h0), h1)
        return self._expr(hh, V, ca.fmin(ca.fmax(gamma, g0), g1), psidot)

    def _expr(self, hh, V, gg, psidot):
        hg = ca.vertcat(hh, gg)
        u = (V - self._cV(hg)) / self._scale[0]
        w = (psidot - self._cP(hg)) / self._scale[1]
        rho2 = u**2 + w**2
        rho = ca.sqrt(rho2 + 1e-12)
        theta = ca.atan2(w, u)
        # r(theta) blended toward the slice's mean radius at its centre, where theta's derivatives
        # grow as 1/rho and 1/rho^2: IPOPT's iterates near the centre then met Hessians of 1e13
        blend = rho2 / (rho2 + CENTRE_RADIUS**2)
        rbar = self._rbar(hg)
        return rbar + blend * (self._r(ca.vertcat(theta, hh, gg)) - rbar) - self.margin - rho

    @cached_property
    def _value(self) -> Batched:
        """expr() as a Function, built once, evaluated on columns (:class:`envelope.batch.Batched`)."""
        hs, Vs, gs, ps = ca.SX.sym("h"), ca.SX.sym("V"), ca.SX.sym("g"), ca.SX.sym("p")
        return Batched(ca.Function("env_margin", [hs, Vs, gs, ps], [self.expr(hs, Vs, gs, ps)]), threads=1)

    def value(self, h, V, gamma, psidot) -> np.ndarray:
        """The same, numerically (vectorised)."""
        h, V, gamma, psidot = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (h, V, gamma, psidot)))
        (out,) = self._value(*(a.ravel()[None, :] for a in (h, V, gamma, psidot)))
        return out.ravel().reshape(h.shape)

    def center(self, h, gamma) -> tuple[float, float]:
        hg = ca.vertcat(min(max(h, self._bounds[0]), self._bounds[1]), min(max(gamma, self._bounds[2]), self._bounds[3]))
        return float(self._cV(hg)), float(self._cP(hg))


def ray_radius(u: np.ndarray, w: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The polygon (u, w) (K vertices, about the origin) in polar form: along each ray of angle
    ``theta`` from the origin, the distance to its first crossing of an edge (0 where a ray crosses
    none: the origin outside). The star-shaped part of the polygon seen from the origin, whatever
    the polygon: the networks' polygons, moved inward by the estimator's margin, are not star-shaped
    about their centre, and their noisy vertices cross (all 68 slices of a 16-deg jam's envelope);
    their radii sorted by angle zig-zagged, and the spline through them bulged 0.1 past them."""
    a = np.column_stack([u, w])                                   # edges a -> b
    e = np.roll(a, -1, axis=0) - a
    d = np.column_stack([np.cos(theta), np.sin(theta)])           # (n, 2)
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]          # cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / den   # cross(a, e) / cross(d, e)
        sgm = (a[None, :, 0] * d[:, None, 1] - a[None, :, 1] * d[:, None, 0]) / den  # cross(a, d) / cross(d, e)
    hit = (np.abs(den) > 1e-15) & (sgm >= 0.0) & (sgm < 1.0) & (t > 0.0)
    r = np.where(hit, t, np.inf).min(axis=1)
    return np.where(np.isfinite(r), r, 0.0)


def _spread(corr: np.ndarray, width: float) -> np.ndarray:
    """Each slice's lowering (rows, n_theta) spread smoothly around the circle: at every angle the
    largest of the lowerings nearby, each tapered as a Gaussian of ``width`` angle steps. The peaks
    are kept, and the corrected radius stays as smooth as the data: lowered datum by datum (and its
    two neighbours), it had notches, whose curvature the NLP's Hessian carries."""
    n = corr.shape[1]
    d = np.arange(n)
    d = np.minimum(d, n - d)                                     # circular distance in angle steps
    kern = np.exp(-0.5 * (d / width) ** 2)
    idx = (d[None, :] + np.arange(n)[:, None]) % n             # idx[j, m] = j + m (mod n)
    return np.max(corr[:, idx] * kern[None, None, :], axis=2)


def _below_zero_where_empty(r: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """The radius data (nh, ng, n_theta) continued below zero into the slices the estimator marks
    empty: minus the nearest existing slice's mean radius per grid step away from it (Euclidean, in
    grid steps of h and gamma; scipy.ndimage.distance_transform_edt). The constraint is then negative
    there whatever V and psidot, and its gradient points back toward the manoeuvres that exist;
    with r = 0 there it pointed toward the empty slice's own centre (the polar form's singular
    point), where IPOPT's guide solves regularised their Hessians to 1e13 and stalled."""
    if ok.all() or not ok.any():
        return r
    dist, (ih, ig) = distance_transform_edt(~ok, return_indices=True)
    out = r.copy()
    out[~ok] = -(dist * r.mean(axis=2)[ih, ig])[~ok][:, None]
    return out


def _boundary_samples(env: Envelope) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Points the constraint must not admit, of the database's slices and of the slices midway
    along and between them in h and gamma: on the networks' boundary, EDGE_SAMPLES per polygon
    edge; of a slice the networks mark empty, its (extrapolated) polygon's centre too. (h, V,
    gamma, psidot) arrays; per point the four (repeated) grid slices, flat indices, whose
    spline data shape it there; and which points are such centres."""
    h, g = env.h, env.gamma
    th_h = [(x, (k,)) for k, x in enumerate(h)] + [(0.5 * (h[k] + h[k + 1]), (k, k + 1)) for k in range(len(h) - 1)]
    th_g = [(x, (k,)) for k, x in enumerate(g)] + [(0.5 * (g[k] + g[k + 1]), (k, k + 1)) for k in range(len(g) - 1)]
    HG = np.array([[a, b] for a, _ in th_h for b, _ in th_g])
    own = np.array([([ih * len(g) + ig for ih in nh for ig in ng] * 4)[:4] for _, nh in th_h for _, ng in th_g])
    V, P, ok = env.estimator.boundary(HG[:, 0], HG[:, 1], np.full(len(HG), env.degree), allow_extrapolation=True)
    s = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)
    nxt = np.roll(np.arange(V.shape[1]), -1)
    eV = (V[:, :, None] + s * (V[:, nxt] - V)[..., None]).reshape(len(V), -1)
    eP = (P[:, :, None] + s * (P[:, nxt] - P)[..., None]).reshape(len(P), -1)
    m = eV.shape[1]
    e = np.flatnonzero(~ok)
    pts = [np.r_[np.repeat(HG[:, 0], m), HG[e, 0]], np.r_[eV.ravel(), V[e].mean(axis=1)],
           np.r_[np.repeat(HG[:, 1], m), HG[e, 1]], np.r_[eP.ravel(), P[e].mean(axis=1)]]
    return pts, np.r_[np.repeat(own, m, axis=0), own[e]], np.r_[np.zeros(len(V) * m, bool), np.ones(len(e), bool)]
