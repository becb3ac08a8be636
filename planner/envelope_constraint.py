"""The estimated impaired envelope as one smooth path constraint for the NLP (paper eq. 47).

The estimator is evaluated once for the failure; each (h, gamma) slice is turned into polar
form about its centroid c(h, gamma) in coordinates normalised by the database's ranges,
u = ((V - c_V)/s_V, (psidot - c_psi)/s_psi), with the boundary radius r(theta) resampled on
a uniform angle grid. r(theta, h, gamma), c_V(h, gamma), c_psi(h, gamma) become CasADi
B-spline interpolants, so the constraint r(theta(u), h, gamma) - |u| >= 0 costs one cheap
smooth expression per node (the networks themselves would cost tens of ms per NLP iteration).
Valid for star-shaped slices (every MFE slice seen is); a slice the estimator marks empty gets
r = 0. ``frozen_h`` evaluates the envelope at one altitude (the paper's choice).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from envelope.estimator import Envelope


@dataclass(frozen=True, eq=False)
class EnvelopeConstraint:
    envelope: Envelope
    n_theta: int = 72
    frozen_h: float | None = None
    margin: float = 0.01          # kept inside the boundary (normalised): covers the spline's smoothing

    def __post_init__(self):
        env = self.envelope
        (v0, v1), (p0, p1) = env.estimator.meta["V_range"], env.estimator.meta["psidot_range"]
        sV, sP = v1 - v0, p1 - p0
        cV, cP = env.V.mean(axis=2), env.psidot.mean(axis=2)
        th = np.linspace(-np.pi, np.pi, self.n_theta, endpoint=False)
        r = np.zeros(env.V.shape[:2] + (self.n_theta,))
        for ih, ig in np.ndindex(env.V.shape[:2]):
            if not env.exists[ih, ig]:
                continue
            u = (env.V[ih, ig] - cV[ih, ig]) / sV
            w = (env.psidot[ih, ig] - cP[ih, ig]) / sP
            ang, rad = np.arctan2(w, u), np.hypot(u, w)
            o = np.argsort(ang)
            r[ih, ig] = np.interp(th, ang[o], rad[o], period=2 * np.pi)
        pad = 4
        thx = np.concatenate([th[-pad:] - 2 * np.pi, th, th[:pad] + 2 * np.pi])
        rx = np.concatenate([r[..., -pad:], r, r[..., :pad]], axis=2)
        h, g = env.h, env.gamma
        object.__setattr__(self, "_scale", (sV, sP))
        fast = {"algorithm": "smooth_linear"}     # a cubic B-spline on the data (no global solve: ms, not s)
        object.__setattr__(self, "_r", ca.interpolant("env_r", "bspline", [thx, h, g],
                                                      np.transpose(rx, (2, 0, 1)).ravel(order="F"), fast))
        object.__setattr__(self, "_cV", ca.interpolant("env_cV", "bspline", [h, g], cV.ravel(order="F"), fast))
        object.__setattr__(self, "_cP", ca.interpolant("env_cP", "bspline", [h, g], cP.ravel(order="F"), fast))
        object.__setattr__(self, "_bounds", (float(env.h[0]), float(env.h[-1]), float(env.gamma[0]),
                                             float(env.gamma[-1])))
        ok = env.exists
        object.__setattr__(self, "V_bounds", (float(env.V[ok].min()), float(env.V[ok].max())))
        object.__setattr__(self, "psidot_bounds", (float(env.psidot[ok].min()), float(env.psidot[ok].max())))
        # strictly inside the limits of SPEC §10 (-5 <= gamma <= 5 deg), which the trim checks exactly
        object.__setattr__(self, "gamma_bounds", (float(env.gamma[0]) + 1e-6, float(env.gamma[-1]) - 1e-6))

    def expr(self, h, V, gamma, psidot):
        """r(theta, h, gamma) - |u| (>= 0 inside), CasADi, normalised units."""
        h0, h1, g0, g1 = self._bounds
        hh = self.frozen_h if self.frozen_h is not None else ca.fmin(ca.fmax(h, h0), h1)
        gg = ca.fmin(ca.fmax(gamma, g0), g1)
        hg = ca.vertcat(hh, gg)
        u = (V - self._cV(hg)) / self._scale[0]
        w = (psidot - self._cP(hg)) / self._scale[1]
        rho = ca.sqrt(u**2 + w**2 + 1e-12)
        theta = ca.atan2(w, u)
        return self._r(ca.vertcat(theta, hh, gg)) - self.margin - rho

    def value(self, h, V, gamma, psidot) -> np.ndarray:
        """The same, numerically (vectorised)."""
        hs, Vs, gs, ps = ca.SX.sym("h"), ca.SX.sym("V"), ca.SX.sym("g"), ca.SX.sym("p")
        f = ca.Function("env_margin", [hs, Vs, gs, ps], [self.expr(hs, Vs, gs, ps)])
        h, V, gamma, psidot = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (h, V, gamma, psidot)))
        return np.array(f.map(h.size)(h.ravel(), V.ravel(), gamma.ravel(), psidot.ravel())).ravel().reshape(h.shape)

    def center(self, h, gamma) -> tuple[float, float]:
        hg = ca.vertcat(min(max(h, self._bounds[0]), self._bounds[1]), min(max(gamma, self._bounds[2]), self._bounds[3]))
        return float(self._cV(hg)), float(self._cP(hg))
