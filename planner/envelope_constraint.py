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
The polar form is valid for slices star-shaped about their centroid. Not every slice is: with the
elevator jammed a slice is a thin band of speeds, a few m/s wide, curved over the turn rates, whose
centroid can lie outside it; the polar form of such a slice admitted manoeuvres outside the estimate
(15.6 % of the points sampled about the planning slices of a 1.25 deg elevator jam at 4000 m, none
for paper.toml's rudder jam). Each slice's polar data are therefore compared with its polygon
(:func:`polar_excess`): where any slice's lie outside it by more than POLAR_TOLERANCE of its area,
the envelope takes the *band* form instead. A slice is then its turn-rate extent, centre q(h, gamma)
and half-width e(h, gamma), and at each fraction s of that extent the interval of speeds c(s, h,
gamma) +- w(s, h, gamma) where the line of constant turn rate crosses it (the widest such interval
where it crosses more than once): four rows per node, e -+ (psidot - q) >= margin and w -+ (V - c)
>= margin, corrected under their bulges like the polar radius. A slice the estimator marks empty
gets r = 0 (polar) or negative half-widths (band). ``frozen_h`` evaluates the envelope at one
altitude (the paper's choice).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import shapely

from envelope.batch import Batched
from envelope.estimator import Envelope
from planner.margins import CONSTRAINT_MARGIN

EDGE_SAMPLES = 2          # boundary points checked per polygon edge in the bulge correction
CORRECTION_ROUNDS = 6
CORRECTION_TOL = 1e-4     # normalised
# The polar form is kept where no slice's polar data lie outside the slice by more than this
# fraction of its area. Measured on the planning envelopes as flown (the conservative estimate less
# the flight margin), the worst slice's: the rudder's 0.4-3.8 % at most jams, but 102 % at 14.5 deg
# and 19 % at 17.5 deg; the aileron pair's 1.7-3.4 %, but 8.6 % at 5 deg and 11 % at 15 deg; one
# aileron's 0.5-0.6 %; the damage cases' 0.5-2.2 %; the F-16's 0.7 %; the elevator's 141-3750 %.
POLAR_TOLERANCE = 0.05
FORMS = ("polar", "band")
N_BAND = 33               # band form: speed intervals at this many fractions of a slice's turn-rate extent
EMPTY_HALF_WIDTH = -0.05  # band form: an empty slice's half-widths (normalised), so that no point is inside


class EmptyEnvelope(ValueError):
    """An envelope with no manoeuvre at any altitude or flight-path angle: nothing to plan in."""


@dataclass(frozen=True, eq=False)
class EnvelopeConstraint:
    envelope: Envelope
    n_theta: int = 72
    frozen_h: float | None = None
    margin: float = CONSTRAINT_MARGIN   # kept inside the boundary (normalised; planner.margins)
    form: str | None = None             # "polar", "band", or None: polar where faithful (module docstring)

    def __post_init__(self):
        if self.form not in (None, *FORMS):
            raise ValueError(f"envelope constraint form must be one of {FORMS} or None, got {self.form!r}")
        env = self.envelope
        if not np.any(env.exists):
            named = env.described if env.also_at else f"the estimated envelope of degree {env.degree:g}"
            raise EmptyEnvelope(f"{named} has no manoeuvre at any altitude "
                                "or flight-path angle: there is nothing to plan in")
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
        object.__setattr__(self, "_bounds", (float(h[0]), float(h[-1]), float(g[0]), float(g[-1])))
        excess = polar_excess(env, r, th, (sV, sP))
        object.__setattr__(self, "polar_excess", float(excess.max(initial=0.0)))
        if self.form is None:
            object.__setattr__(self, "form", "polar" if self.polar_excess <= POLAR_TOLERANCE else "band")
        object.__setattr__(self, "V_bounds", (float(env.V[ok].min()), float(env.V[ok].max())))
        object.__setattr__(self, "psidot_bounds", (float(env.psidot[ok].min()), float(env.psidot[ok].max())))
        # strictly inside the limits of SPEC §10 (-5 <= gamma <= 5 deg), which the trim checks exactly
        object.__setattr__(self, "gamma_bounds", (float(env.gamma[0]) + 1e-6, float(env.gamma[-1]) - 1e-6))
        if self.form == "band":
            self._build_band()
            return
        fast = {"algorithm": "smooth_linear"}     # a cubic B-spline on the data (no global solve: ms, not s)
        object.__setattr__(self, "centroid_data", (cV, cP))   # (h, gamma) each: m/s, rad/s
        object.__setattr__(self, "_cV", ca.interpolant("env_cV", "bspline", [h, g], cV.ravel(order="F"), fast))
        object.__setattr__(self, "_cP", ca.interpolant("env_cP", "bspline", [h, g], cP.ravel(order="F"), fast))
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

    def _build_band(self) -> None:
        """The band form's data (module docstring), lowered under their bulges as the polar radius is."""
        env = self.envelope
        h, g, ok = env.h, env.gamma, env.exists
        q, e, c, w = band_data(env, self._scale)
        object.__setattr__(self, "_s_grid", np.linspace(0.0, 1.0, N_BAND))
        pts, owner = _boundary_samples(env)
        self._set_band(q, e, c, w)
        over, which, s_at = self._band_excess(*pts)
        rounds = 0
        while over.max() > CORRECTION_TOL and rounds < CORRECTION_ROUNDS:
            bad = over > CORRECTION_TOL
            k = np.round(s_at * (N_BAND - 1)).astype(int)
            corr_e = np.zeros(ok.size)
            corr_w = np.zeros((ok.size, N_BAND))
            extent = bad & (which < 2)          # the turn-rate rows bind: the slice's extent is too long
            for c_ in range(4):
                np.maximum.at(corr_e, owner[extent, c_], over[extent])
                for dk in (-1, 0, 1):           # each datum carries the spline around it
                    kk = np.clip(k[bad & ~extent] + dk, 0, N_BAND - 1)
                    np.maximum.at(corr_w, (owner[bad & ~extent, c_], kk), over[bad & ~extent])
            corr_e = corr_e.reshape(e.shape)
            corr_w = corr_w.reshape(w.shape)
            e = np.where(corr_e > 0, e - 1.5 * corr_e - CORRECTION_TOL, e)
            w = np.where(corr_w > 0, w - 1.5 * corr_w - CORRECTION_TOL, w)
            self._set_band(q, e, c, w)
            over, which, s_at = self._band_excess(*pts)
            rounds += 1
        object.__setattr__(self, "radius_data", None)
        object.__setattr__(self, "band_data", (q, e, c, w))
        object.__setattr__(self, "bulge", float(max(over.max(), 0.0)))
        object.__setattr__(self, "correction_rounds", rounds)

    def _set_band(self, q, e, c, w) -> None:
        h, g = self.envelope.h, self.envelope.gamma
        fast = {"algorithm": "smooth_linear"}
        object.__setattr__(self, "_q", ca.interpolant("env_q", "bspline", [h, g], q.ravel(order="F"), fast))
        object.__setattr__(self, "_e", ca.interpolant("env_e", "bspline", [h, g], e.ravel(order="F"), fast))
        sg = self._s_grid
        object.__setattr__(self, "_c", ca.interpolant("env_c", "bspline", [sg, h, g],
                                                      np.transpose(c, (2, 0, 1)).ravel(order="F"), fast))
        object.__setattr__(self, "_w", ca.interpolant("env_w", "bspline", [sg, h, g],
                                                      np.transpose(w, (2, 0, 1)).ravel(order="F"), fast))

    def _band_rows(self, hh, V, gg, psidot):
        """The band form's four rows (>= 0 inside) and the fraction s of the turn-rate extent."""
        hg = ca.vertcat(hh, gg)
        q, e = self._q(hg), self._e(hg)
        p = psidot / self._scale[1] - q
        s = ca.fmin(ca.fmax(0.5 + p / (2 * ca.fmax(e, 1e-3)), 0.0), 1.0)
        shg = ca.vertcat(s, hh, gg)
        v = V / self._scale[0] - self._c(shg)
        wd = self._w(shg)
        return ca.vertcat(e - p, e + p, wd - v, wd + v) - self.margin, s

    def _band_excess(self, h, V, gamma, psidot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At many points: the least of the band rows (> 0: admitted), which row it is, and s."""
        hs, Vs, gs, ps = ca.SX.sym("h"), ca.SX.sym("V"), ca.SX.sym("g"), ca.SX.sym("p")
        rows, s = self._band_rows(hs, Vs, gs, ps)
        f = ca.Function("band_excess", [hs, Vs, gs, ps], [rows, s]).map(len(h))
        R, S = f(h, V, gamma, psidot)
        R = np.array(R)
        return R.min(axis=0), R.argmin(axis=0), np.array(S).ravel()

    def expr(self, h, V, gamma, psidot):
        """The envelope's rows (each >= 0 inside), CasADi, normalised units: polar, r(theta, h,
        gamma) - |u| (one row); band, the four rows of the module docstring."""
        h0, h1, g0, g1 = self._bounds
        hh = self.frozen_h if self.frozen_h is not None else ca.fmin(ca.fmax(h, h0), h1)
        gg = ca.fmin(ca.fmax(gamma, g0), g1)
        if self.form == "band":
            return self._band_rows(hh, V, gg, psidot)[0]
        return self._expr(hh, V, gg, psidot)

    @property
    def rows_per_node(self) -> int:
        return 4 if self.form == "band" else 1

    def as_dict(self) -> dict:
        """The summary's ``envelope_constraint``: its form, why, and what its bulge correction left."""
        return {"form": self.form, "polar_excess": self.polar_excess, "polar_tolerance": POLAR_TOLERANCE,
                "rows_per_node": self.rows_per_node, "bulge": self.bulge, "correction_rounds": self.correction_rounds,
                "margin": self.margin, "units": "normalised by the MFE database's V and psidot ranges; polar_excess "
                                                "a fraction of the worst slice's area"}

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
        return Batched(ca.Function("env_margin", [hs, Vs, gs, ps], [ca.mmin(self.expr(hs, Vs, gs, ps))]), threads=1)

    def value(self, h, V, gamma, psidot) -> np.ndarray:
        """The least of expr()'s rows, numerically (vectorised): >= 0 inside."""
        h, V, gamma, psidot = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (h, V, gamma, psidot)))
        (out,) = self._value(*(a.ravel()[None, :] for a in (h, V, gamma, psidot)))
        return out.ravel().reshape(h.shape)

    @property
    def scale(self) -> tuple[float, float]:
        """The normalising ranges of V [m/s] and psidot [rad/s]: the database's."""
        return self._scale

    def center(self, h, gamma) -> tuple[float, float]:
        """A point inside the slice at (h, gamma) [m, rad]: (V [m/s], psidot [rad/s]); polar, the
        centroid; band, the middle of the speeds at the middle of the turn-rate extent."""
        hh, gg = min(max(h, self._bounds[0]), self._bounds[1]), min(max(gamma, self._bounds[2]), self._bounds[3])
        hg = ca.vertcat(hh, gg)
        if self.form == "band":
            return (float(self._c(ca.vertcat(0.5, hh, gg))) * self._scale[0], float(self._q(hg)) * self._scale[1])
        return float(self._cV(hg)), float(self._cP(hg))


def polar_excess(env: Envelope, r: np.ndarray, theta: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Per existing slice, the area of its polar data's polygon (radius ``r`` at ``theta`` about the
    slice's centroid) outside the slice's own polygon, as a fraction of the slice's area: about 0
    for a slice star-shaped about its centroid (the resampling), large for a curved band."""
    ok = env.exists
    sV, sP = scale
    V, P = env.V[ok], env.psidot[ok]                                   # (slices, K)
    true = shapely.make_valid(shapely.polygons(np.stack([(V - V.mean(axis=1, keepdims=True)) / sV,
                                                         (P - P.mean(axis=1, keepdims=True)) / sP], axis=-1)))
    rr = r[ok]
    polar = shapely.make_valid(shapely.polygons(np.stack([rr * np.cos(theta), rr * np.sin(theta)], axis=-1)))
    return shapely.area(shapely.difference(polar, true)) / np.maximum(shapely.area(true), 1e-12)


def band_data(env: Envelope, scale: tuple[float, float]):
    """The band form's data (module docstring), normalised by ``scale`` (the database's V and psidot
    ranges): q, e (h, gamma) and c, w (h, gamma, N_BAND). At each fraction s of a slice's turn-rate
    extent, the widest interval of speeds where the line of that turn rate crosses its polygon (at
    the extent's ends, the tip: w = 0). An empty slice takes its nearest existing neighbour's q and c
    (so that the splines stay smooth) and negative half-widths."""
    sV, sP = scale
    ok = env.exists
    nh, ng = ok.shape
    q, e = np.zeros((nh, ng)), np.full((nh, ng), EMPTY_HALF_WIDTH)
    c, w = np.zeros((nh, ng, N_BAND)), np.full((nh, ng, N_BAND), EMPTY_HALF_WIDTH)
    s = np.linspace(0.0, 1.0, N_BAND)
    for ih, ig in zip(*np.nonzero(ok)):
        V, P = env.V[ih, ig] / sV, env.psidot[ih, ig] / sP
        lo, hi = P.min(), P.max()
        q[ih, ig], e[ih, ig] = 0.5 * (lo + hi), 0.5 * (hi - lo)
        V1, P1 = np.roll(V, -1), np.roll(P, -1)
        for j, sj in enumerate(s):
            level = lo + sj * (hi - lo)
            if j == 0 or j == N_BAND - 1:           # the tip: the vertex at that end
                k = np.argmin(P) if j == 0 else np.argmax(P)
                c[ih, ig, j], w[ih, ig, j] = V[k], 0.0
                continue
            cross = (P - level) * (P1 - level) < 0
            t = (level - P[cross]) / (P1[cross] - P[cross])
            x = np.sort(V[cross] + t * (V1[cross] - V[cross]))
            if len(x) < 2:
                c[ih, ig, j], w[ih, ig, j] = (x[0] if len(x) else V.mean()), 0.0
                continue
            a, b = x[0:-1:2], x[1::2]               # inside between crossings 0-1, 2-3, ...
            m = int(np.argmax(b - a))
            c[ih, ig, j], w[ih, ig, j] = 0.5 * (a[m] + b[m]), 0.5 * (b[m] - a[m])
    if (~ok).any() and ok.any():                    # empty slices: the nearest existing one's centres
        have = np.argwhere(ok)
        for ih, ig in zip(*np.nonzero(~ok)):
            k = have[np.argmin((have[:, 0] - ih) ** 2 + (have[:, 1] - ig) ** 2)]
            q[ih, ig], c[ih, ig] = q[k[0], k[1]], c[k[0], k[1]]
    return q, e, c, w


def _boundary_samples(env: Envelope) -> tuple[list[np.ndarray], np.ndarray]:
    """Points on the networks' boundary, EDGE_SAMPLES per polygon edge, of the database's slices
    and of the slices midway along and between them in h and gamma: (h, V, gamma, psidot) arrays,
    and per point the four (repeated) grid slices, flat indices, whose spline data shape it there."""
    h, g = env.h, env.gamma
    th_h = [(x, (k,)) for k, x in enumerate(h)] + [(0.5 * (h[k] + h[k + 1]), (k, k + 1)) for k in range(len(h) - 1)]
    th_g = [(x, (k,)) for k, x in enumerate(g)] + [(0.5 * (g[k] + g[k + 1]), (k, k + 1)) for k in range(len(g) - 1)]
    HG = np.array([[a, b] for a, _ in th_h for b, _ in th_g])
    own = [([ih * len(g) + ig for ih in nh for ig in ng] * 4)[:4] for _, nh in th_h for _, ng in th_g]
    V, P, ok = env.boundary(HG[:, 0], HG[:, 1])
    s = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)
    nxt = np.roll(np.arange(V.shape[1]), -1)
    n = np.flatnonzero(ok)
    eV = (V[n, :, None] + s * (V[n][:, nxt] - V[n])[..., None]).reshape(len(n), -1)
    eP = (P[n, :, None] + s * (P[n][:, nxt] - P[n])[..., None]).reshape(len(n), -1)
    m = eV.shape[1]
    pts = [np.repeat(HG[n, 0], m), eV.ravel(), np.repeat(HG[n, 1], m), eP.ravel()]
    return pts, np.repeat(np.array(own)[n], m, axis=0)
