"""Neural envelope estimator (paper §II.B): one small network per boundary point.

Network k maps (h, gamma, failure degree) to boundary point k's (V, psidot); network K (one
more) maps them to the slice's normalised area, which says whether the slice exists. All
K + 1 networks are packed with a leading network axis (tanh MLPs, 3 -> H -> H -> 2) so that
they train and evaluate together. Inputs and outputs are normalised to [-1, 1] from the
database's ranges. Inference needs numpy only; :meth:`Estimator.casadi` builds the same
function as a CasADi expression for the planner.

    est = Estimator.load()                    # the shipped default (rudder jam)
    env = est.envelope(12.5)                  # every (h, gamma) slice, milliseconds
    env.contains(h, V, gamma, psidot)         # vectorised membership
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

DEFAULT_DIR = "default"              # package data: envelope/estimator_data/default/
EMPTY_AREA = 0.01                    # a slice whose predicted normalised area is below this is empty


class EstimatorError(ValueError):
    """Bad input to the estimator (NaN, a degree outside the trained range, ...)."""


def default_path() -> Path:
    return Path(str(resources.files("envelope") / "estimator_data" / DEFAULT_DIR))


@dataclass(frozen=True, eq=False)
class Weights:
    """Packed MLP weights, leading axis = network: W1 (n,3,H), b1 (n,H), W2 (n,H,H), b2 (n,H),
    W3 (n,H,2), b3 (n,2)."""

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    W3: np.ndarray
    b3: np.ndarray

    @cached_property
    def _f64(self):
        return tuple(np.asarray(a, float) for a in (self.W1, self.b1, self.W2, self.b2, self.W3, self.b3))

    def forward(self, x: np.ndarray) -> np.ndarray:
        """x (m, 3) normalised inputs -> (n, m, 2) normalised outputs, float64 (batched matmul)."""
        W1, b1, W2, b2, W3, b3 = self._f64
        a = np.tanh(x @ W1 + b1[:, None, :])
        a = np.tanh(a @ W2 + b2[:, None, :])
        return a @ W3 + b3[:, None, :]


@dataclass(frozen=True, eq=False)
class Estimator:
    """A trained estimator: weights and the scalings/ranges of its metadata."""

    weights: Weights
    meta: dict
    margin: float = 0.0

    @property
    def K(self) -> int:
        return int(self.meta["K"])

    @property
    def degree_range(self) -> tuple[float, float]:
        d = self.meta["train_degrees_deg"]
        return float(min(d)), float(max(d))

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Estimator":
        """Load ``weights.npz`` + ``meta.json`` from a directory (default: the shipped one)."""
        path = Path(path) if path is not None else default_path()
        try:
            with np.load(path / "weights.npz") as z:
                w = Weights(*(z[k] for k in ("W1", "b1", "W2", "b2", "W3", "b3")))
            meta = json.loads((path / "meta.json").read_text())
        except (OSError, KeyError, ValueError) as exc:
            raise EstimatorError(f"cannot load an estimator from {path}: {exc}; train one with "
                                 "`python -m envelope.train --db data/mfe.h5 --out DIR` (or `make estimator`)") from None
        return cls(w, meta)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        w = self.weights
        np.savez(path / "weights.npz", W1=w.W1, b1=w.b1, W2=w.W2, b2=w.b2, W3=w.W3, b3=w.b3)
        (path / "meta.json").write_text(json.dumps(self.meta, indent=1, sort_keys=True))

    def conservative(self, margin: float | None = None) -> "Estimator":
        """The same estimator with every boundary point moved inward along its normal by
        ``margin`` (in coordinates normalised by the database's V and psidot ranges; default:
        the margin calibrated at training time). A slice thinner than twice the margin vanishes."""
        m = self.meta.get("conservative_margin", 0.0) if margin is None else margin
        return Estimator(self.weights, self.meta, float(m))

    # -- normalisation
    def _x(self, h, gamma, degree) -> np.ndarray:
        lo, hi = np.array(self.meta["input_lo"]), np.array(self.meta["input_hi"])
        x = np.column_stack([np.ravel(h), np.ravel(gamma), np.ravel(degree)]).astype(float)
        return 2 * (x - lo) / (hi - lo) - 1

    def _check_degree(self, degree: float, allow_extrapolation: bool) -> None:
        if not np.all(np.isfinite(degree)):
            raise EstimatorError("failure degree is NaN or infinite; give the jam angle in degrees")
        lo, hi = self.degree_range
        if not allow_extrapolation and (np.min(degree) < lo - 1e-9 or np.max(degree) > hi + 1e-9):
            raise EstimatorError(f"failure degree {degree} deg is outside the trained range {lo:g} .. {hi:g} deg; "
                                 "pass allow_extrapolation=True to estimate anyway (untrusted)")

    def boundary(self, h, gamma, degree, allow_extrapolation: bool = False):
        """Boundary points at arbitrary (h [m], gamma [rad], degree [deg]) (broadcast, m points):
        V (m, K) [m/s], psidot (m, K) [rad/s], exists (m,) bool."""
        h, gamma, degree = np.broadcast_arrays(*(np.asarray(a, float) for a in (h, gamma, degree)))
        for name, a in (("h", h), ("gamma", gamma)):
            if not np.all(np.isfinite(a)):
                raise EstimatorError(f"{name} contains NaN or infinity")
        self._check_degree(degree, allow_extrapolation)
        y = self.weights.forward(self._x(h, gamma, degree))         # (K+1, m, 2)
        (v0, v1), (p0, p1) = self.meta["V_range"], self.meta["psidot_range"]
        V = v0 + (y[: self.K, :, 0].T + 1) * (v1 - v0) / 2
        P = p0 + (y[: self.K, :, 1].T + 1) * (p1 - p0) / 2
        area = (y[self.K, :, 0] + 1) / 2
        exists = area > EMPTY_AREA
        if self.margin:
            sV, sP = (v1 - v0), (p1 - p0)
            u, w = V / sV, P / sP
            tu, tw = np.roll(u, -1, 1) - np.roll(u, 1, 1), np.roll(w, -1, 1) - np.roll(w, 1, 1)
            nrm = np.hypot(tu, tw) + 1e-12
            u2, w2 = u - self.margin * tw / nrm, w + self.margin * tu / nrm   # inward normal (CCW)
            a0 = 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum(1)
            a1 = 0.5 * (u2 * np.roll(w2, -1, 1) - np.roll(u2, -1, 1) * w2).sum(1)
            exists &= (a1 > 0) & (a1 < a0)
            V, P = u2 * sV, w2 * sP
        return V, P, exists

    def envelope(self, degree: float, allow_extrapolation: bool = False) -> "Envelope":
        """The whole envelope of one failure degree on the database's (h, gamma) grid."""
        self._check_degree(np.asarray(degree, float), allow_extrapolation)
        h, g = np.array(self.meta["h"]), np.array(self.meta["gamma"])
        H, G = np.meshgrid(h, g, indexing="ij")
        V, P, ok = self.boundary(H.ravel(), G.ravel(), np.full(H.size, float(degree)), True)
        shape = (len(h), len(g), self.K)
        return Envelope(self, float(degree), h, g, V.reshape(shape), P.reshape(shape), ok.reshape(shape[:2]))

    # -- CasADi
    def casadi(self):
        """A CasADi Function (h, gamma, degree) -> (V (K,), psidot (K,), area): the same networks."""
        import casadi as ca

        hs, gs, ds = ca.SX.sym("h"), ca.SX.sym("gamma"), ca.SX.sym("degree")
        xs = ca.vertcat(hs, gs, ds)
        lo, hi = np.array(self.meta["input_lo"]), np.array(self.meta["input_hi"])
        x = 2 * (xs - lo) / (hi - lo) - 1
        w = self.weights
        W1, W2, W3 = (np.asarray(a, float) for a in (w.W1, w.W2, w.W3))
        outs = []
        for n in range(W1.shape[0]):
            a = ca.tanh(ca.mtimes(W1[n].T, x) + w.b1[n].astype(float))
            a = ca.tanh(ca.mtimes(W2[n].T, a) + w.b2[n].astype(float))
            outs.append(ca.mtimes(W3[n].T, a) + w.b3[n].astype(float))
        (v0, v1), (p0, p1) = self.meta["V_range"], self.meta["psidot_range"]
        V = ca.vertcat(*[v0 + (o[0] + 1) * (v1 - v0) / 2 for o in outs[: self.K]])
        P = ca.vertcat(*[p0 + (o[1] + 1) * (p1 - p0) / 2 for o in outs[: self.K]])
        if self.margin:
            u, w = V / (v1 - v0), P / (p1 - p0)
            nxt, prv = list(range(1, self.K)) + [0], [self.K - 1] + list(range(self.K - 1))
            tu, tw = u[nxt] - u[prv], w[nxt] - w[prv]
            nrm = ca.sqrt(tu**2 + tw**2) + 1e-12
            V, P = (u - self.margin * tw / nrm) * (v1 - v0), (w + self.margin * tu / nrm) * (p1 - p0)
        area = (outs[self.K][0] + 1) / 2
        return ca.Function("envelope_boundary", [hs, gs, ds], [V, P, area], ["h", "gamma", "degree"],
                           ["V", "psidot", "area"])


def _inside(V, P, bV, bP) -> np.ndarray:
    """Point-in-polygon (even-odd) for m points against m polygons of K vertices."""
    x, y = V[:, None], P[:, None]
    x0, y0 = bV, bP
    x1, y1 = np.roll(bV, -1, axis=1), np.roll(bP, -1, axis=1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < xc)).sum(axis=1) % 2 == 1


@dataclass(frozen=True, eq=False)
class Envelope:
    """The estimated envelope of one failure degree: boundaries on the (h, gamma) grid,
    V, psidot (nh, ng, K) [m/s, rad/s]; exists (nh, ng)."""

    estimator: Estimator
    degree: float
    h: np.ndarray
    gamma: np.ndarray
    V: np.ndarray
    psidot: np.ndarray
    exists: np.ndarray

    def contains(self, h, V, gamma, psidot) -> np.ndarray:
        """Vectorised membership of manoeuvres (SI) in the estimated envelope; the boundary at
        each point's own (h, gamma) is evaluated by the networks (no grid interpolation)."""
        h, V, gamma, psidot = np.broadcast_arrays(*(np.asarray(a, float) for a in (h, V, gamma, psidot)))
        if not all(np.all(np.isfinite(a)) for a in (h, V, gamma, psidot)):
            raise EstimatorError("manoeuvre contains NaN or infinity")
        shape = h.shape
        bV, bP, ok = self.estimator.boundary(h.ravel(), gamma.ravel(), np.full(h.size, self.degree), True)
        inside = _inside(V.ravel(), psidot.ravel(), bV, bP) & ok
        inside &= (h.ravel() >= self.h[0]) & (h.ravel() <= self.h[-1])
        inside &= (gamma.ravel() >= self.gamma[0] - 1e-12) & (gamma.ravel() <= self.gamma[-1] + 1e-12)
        return inside.reshape(shape)

    def limits(self) -> dict[str, np.ndarray]:
        """Per (h, gamma) slice: V_min, V_max [m/s], psidot_min, psidot_max [rad/s] (NaN where empty)."""
        nan = np.where(self.exists, 1.0, np.nan)
        return {"V_min": self.V.min(axis=2) * nan, "V_max": self.V.max(axis=2) * nan,
                "psidot_min": self.psidot.min(axis=2) * nan, "psidot_max": self.psidot.max(axis=2) * nan}
