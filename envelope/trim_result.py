"""What a trim returns: one :class:`TrimResult` (SI, the CLI's units in ``to_json_dict``) or a
:class:`TrimBatch` of arrays over N manoeuvres, with a status per point."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from models.units import DEG

CONVERGED, NOT_CONVERGED, LIMITS_VIOLATED = 0, 1, 2
STATUS_NAMES = {CONVERGED: "converged", NOT_CONVERGED: "not converged", LIMITS_VIOLATED: "limits violated"}
# the limits every aircraft declares (models.aircraft.Aircraft.trim_limits), in the order of the
# database's violation bits (envelope.sweep)
VIOLATION_NAMES = ("elevator", "aileron", "rudder", "phi", "alpha", "gamma", "throttle")


@dataclass(frozen=True)
class TrimResult:
    """One trimmed steady manoeuvre, SI. Grouped surfaces: the command of the free segments,
    or the jam value for a fully jammed group."""

    failure: str
    h: float
    V: float
    gamma: float
    psidot: float
    alpha: float
    beta: float
    phi: float
    theta: float
    p: float
    q: float
    r: float
    throttle: float
    elevator: float
    aileron: float
    rudder: float
    residual: float
    status: int
    violations: tuple[str, ...]
    eigenvalues: tuple[complex, ...]
    stable: bool
    marginal: bool
    controllable: bool
    controllability_rank: int
    iterations: int
    unknowns: tuple[float, ...] = field(repr=False, default=())

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]

    def to_json_dict(self) -> dict:
        """The CLI face: degrees, deg/s and the throttle fraction (units in the names)."""
        d = {f"{k}_deg": getattr(self, k) / DEG for k in ("alpha", "beta", "phi", "theta")}
        d.update({f"{k}_degps": getattr(self, k) / DEG for k in ("p", "q", "r")})
        d["throttle"] = self.throttle
        d.update({f"{k}_deg": getattr(self, k) / DEG for k in ("elevator", "aileron", "rudder")})
        d.update(residual=self.residual, status=self.status_name, violations=list(self.violations),
                 stable=self.stable, marginal=self.marginal, controllable=self.controllable,
                 controllability_rank=self.controllability_rank,
                 eigenvalues=[[z.real, z.imag] for z in self.eigenvalues if np.isfinite(z)],
                 h_m=self.h, V_mps=self.V, gamma_deg=self.gamma / DEG, psidot_degps=self.psidot / DEG,
                 failure=self.failure)
        # strict JSON: a quantity that does not exist (not converged) is null, never NaN
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class TrimBatch:
    """Arrays over N manoeuvres (SI). ``eigenvalues`` is N x 8 complex (NaN where not converged)."""

    failure: str
    h: np.ndarray
    V: np.ndarray
    gamma: np.ndarray
    psidot: np.ndarray
    x8: np.ndarray            # N x 8 [V, alpha, beta, p, q, r, phi, theta]
    g: np.ndarray             # N x 4 [elevator, aileron, rudder (grouped), throttle]
    z: np.ndarray             # N x 6 unknowns
    residual: np.ndarray
    status: np.ndarray
    violations: np.ndarray    # N x len(VIOLATION_NAMES) bool
    eigenvalues: np.ndarray
    stable: np.ndarray
    marginal: np.ndarray
    controllable: np.ndarray
    controllability_rank: np.ndarray
    iterations: np.ndarray

    def __len__(self):
        return len(self.h)

    def result(self, i: int) -> TrimResult:
        x, g = self.x8[i], self.g[i]
        return TrimResult(
            failure=self.failure, h=float(self.h[i]), V=float(self.V[i]), gamma=float(self.gamma[i]),
            psidot=float(self.psidot[i]), alpha=x[1], beta=x[2], phi=x[6], theta=x[7], p=x[3], q=x[4], r=x[5],
            throttle=g[3], elevator=g[0], aileron=g[1], rudder=g[2], residual=float(self.residual[i]),
            status=int(self.status[i]),
            violations=tuple(n for n, v in zip(VIOLATION_NAMES, self.violations[i]) if v),
            eigenvalues=tuple(complex(e) for e in self.eigenvalues[i]), stable=bool(self.stable[i]),
            marginal=bool(self.marginal[i]), controllable=bool(self.controllable[i]),
            controllability_rank=int(self.controllability_rank[i]), iterations=int(self.iterations[i]),
            unknowns=tuple(float(v) for v in self.z[i]))
