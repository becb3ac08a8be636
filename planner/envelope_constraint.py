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
Valid for star-shaped slices (every MFE slice seen is); a slice the estimator marks empty gets
r = 0. ``frozen_h`` evaluates the envelope at one altitude (the paper's choice).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from envelope.batch import Batched
from envelope.estimator import Envelope
from planner.margins import CONSTRAINT_MARGIN

EDGE_SAMPLES = 2          # boundary points checked per polygon edge in the bulge correction
CORRECTION_ROUNDS = 6
CORRECTION_TOL = 1e-4     # normalised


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
                u, w = (bV[ih, ig] - cV[ih, ig]) / sV, (bP[ih, ig] - cP[ih, ig]) / sP
                ang, rad = np.arctan2(w, u), np.hypot(u, w)
                o = np.argsort(ang)
                r[ih, ig] = np.interp(th, ang[o], rad[o], period=2 * np.pi)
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
        pts, owner = _boundary_samples(env)
        dth = 2 * np.pi / self.n_theta
        self._set_radius(r, h, g)
        over, theta = self._excess(*pts)
        rounds = 0
        while over.max() > CORRECTION_TOL and rounds < CORRECTION_ROUNDS:
            k = np.round((theta + np.pi) / dth).astype(int)
            corr = np.zeros((ok.size, self.n_theta))
            for dk in (-1, 0, 1):             # each radius datum carries the spline around it
                for c in range(4):
                    np.maximum.at(corr, (owner[:, c], (k + dk) % self.n_theta), np.maximum(over, 0.0))
            corr = corr.reshape(r.shape)
            r = np.maximum(r - 1.5 * corr - (corr > 0) * CORRECTION_TOL, 0.0)
            self._set_radius(r, h, g)
            over, theta = self._excess(*pts)
            rounds += 1
        object.__setattr__(self, "radius_data", r)   # (h, gamma, theta) normalised: the spline's data, corrected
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
        rho = ca.sqrt(u**2 + w**2 + 1e-12)
        theta = ca.atan2(w, u)
        return self._r(ca.vertcat(theta, hh, gg)) - self.margin - rho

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

    @property
    def scale(self) -> tuple[float, float]:
        """The normalising ranges of V [m/s] and psidot [rad/s]: the database's."""
        return self._scale

    def center(self, h, gamma) -> tuple[float, float]:
        hg = ca.vertcat(min(max(h, self._bounds[0]), self._bounds[1]), min(max(gamma, self._bounds[2]), self._bounds[3]))
        return float(self._cV(hg)), float(self._cP(hg))


def _boundary_samples(env: Envelope) -> tuple[list[np.ndarray], np.ndarray]:
    """Points on the networks' boundary, EDGE_SAMPLES per polygon edge, of the database's slices
    and of the slices midway along and between them in h and gamma: (h, V, gamma, psidot) arrays,
    and per point the four (repeated) grid slices, flat indices, whose spline data shape it there."""
    h, g = env.h, env.gamma
    th_h = [(x, (k,)) for k, x in enumerate(h)] + [(0.5 * (h[k] + h[k + 1]), (k, k + 1)) for k in range(len(h) - 1)]
    th_g = [(x, (k,)) for k, x in enumerate(g)] + [(0.5 * (g[k] + g[k + 1]), (k, k + 1)) for k in range(len(g) - 1)]
    HG = np.array([[a, b] for a, _ in th_h for b, _ in th_g])
    own = [([ih * len(g) + ig for ih in nh for ig in ng] * 4)[:4] for _, nh in th_h for _, ng in th_g]
    V, P, ok = env.estimator.boundary(HG[:, 0], HG[:, 1], np.full(len(HG), env.degree), allow_extrapolation=True)
    s = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)
    nxt = np.roll(np.arange(V.shape[1]), -1)
    n = np.flatnonzero(ok)
    eV = (V[n, :, None] + s * (V[n][:, nxt] - V[n])[..., None]).reshape(len(n), -1)
    eP = (P[n, :, None] + s * (P[n][:, nxt] - P[n])[..., None]).reshape(len(n), -1)
    m = eV.shape[1]
    pts = [np.repeat(HG[n, 0], m), eV.ravel(), np.repeat(HG[n, 1], m), eP.ravel()]
    return pts, np.repeat(np.array(own)[n], m, axis=0)
