"""Legendre-Gauss-Radau (LGR) collocation (paper eqs. 36-46; Garg et al. 2010).

On tau in [-1, 1]: the N LGR points tau_1 = -1 < ... < tau_N < 1 are the roots of
P_{N-1} + P_N (eq. 38; the interior ones are the zeros of the Jacobi polynomial
P^{(0,1)}_{N-1}); the state is the Lagrange polynomial through the N + 1 support points
tau_1..tau_N, tau_{N+1} = +1 (eq. 39), so that x_dot(tau_k) = sum_i D_ki x_i with the
N x (N+1) differentiation matrix D (eq. 44); the quadrature int f dtau = sum_k w_k f(tau_k)
is exact to degree 2N - 2 (eq. 46), w_1 = 2/N^2, w_k = (1 - tau_k)/(N P_{N-1}(tau_k))^2.
Time maps as t = (tf - t0)/2 tau + (tf + t0)/2 (eqs. 41-42).

A :class:`Mesh` strings several low-degree intervals together (as GPOPS-II does) on the same
[-1, 1]; each interval's last support point is the next one's first, so the state is
continuous. One interval of degree N reproduces the paper's global method.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import legendre
from scipy.special import roots_jacobi


def lgr_points(N: int) -> np.ndarray:
    """The N LGR points on [-1, 1), ascending, tau_1 = -1."""
    if N < 1:
        raise ValueError("N must be >= 1")
    if N == 1:
        return np.array([-1.0])
    interior, _ = roots_jacobi(N - 1, 0.0, 1.0)
    return np.concatenate([[-1.0], np.sort(interior)])


def lgr_weights(tau: np.ndarray) -> np.ndarray:
    """LGR quadrature weights at the N points ``tau`` (eq. 46)."""
    N = len(tau)
    pn1 = legendre.legval(tau, np.eye(N)[N - 1]) if N > 1 else np.ones(1)
    w = (1 - tau) / (N * pn1) ** 2
    w[0] = 2.0 / N**2
    return w


def barycentric_weights(s: np.ndarray) -> np.ndarray:
    """lambda_j = 1 / prod_{k != j} (s_j - s_k), scaled to max |lambda| = 1 (log domain, no overflow)."""
    diff = s[:, None] - s[None, :]
    np.fill_diagonal(diff, 1.0)
    logw = -np.log(np.abs(diff)).sum(axis=1)
    sign = np.prod(np.sign(diff), axis=1)
    return sign * np.exp(logw - logw.max())


def differentiation_matrix(nodes: np.ndarray, support: np.ndarray) -> np.ndarray:
    """D_ki = dL_i/dtau at nodes[k] for the Lagrange basis on ``support`` (nodes subset of support)."""
    lam = barycentric_weights(support)
    n = len(support)
    Dfull = np.zeros((n, n))
    for i in range(n):
        d = support[i] - support
        d[i] = 1.0
        Dfull[i] = lam / lam[i] / d
        Dfull[i, i] = 0.0
        Dfull[i, i] = -Dfull[i].sum()
    idx = [int(np.argmin(np.abs(support - t))) for t in nodes]
    return Dfull[idx]


def interpolate(support: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Barycentric Lagrange interpolation of values (n, ...) on ``support`` at points t."""
    lam = barycentric_weights(support)
    t = np.atleast_1d(np.asarray(t, float))
    d = t[:, None] - support[None, :]
    exact = np.isclose(d, 0.0, atol=1e-14)
    d[exact] = 1.0
    c = lam / d
    c[exact.any(axis=1)] = exact[exact.any(axis=1)].astype(float)
    c /= c.sum(axis=1, keepdims=True)
    return np.tensordot(c, values, axes=(1, 0))


@dataclass(frozen=True)
class Mesh:
    """Intervals of LGR collocation on [-1, 1]: ``breaks`` (n+1,) and a degree per interval."""

    breaks: tuple[float, ...]
    degrees: tuple[int, ...]

    @classmethod
    def uniform(cls, n_intervals: int, degree: int) -> "Mesh":
        return cls(tuple(np.linspace(-1, 1, n_intervals + 1)), (degree,) * n_intervals)

    @classmethod
    def global_(cls, N: int) -> "Mesh":
        """One interval of N nodes: the paper's global pseudospectral method."""
        return cls((-1.0, 1.0), (N,))

    @property
    def n_nodes(self) -> int:
        """Collocation points (controls live here); states add the final point."""
        return int(sum(self.degrees))

    @cached_property
    def tau(self) -> np.ndarray:
        """All collocation points (n_nodes,) on [-1, 1)."""
        return np.concatenate([self._local(i)[0] for i in range(len(self.degrees))])

    @cached_property
    def tau_states(self) -> np.ndarray:
        """State support points (n_nodes + 1,): the collocation points and +1."""
        return np.append(self.tau, 1.0)

    @cached_property
    def weights(self) -> np.ndarray:
        """Quadrature weights on ``tau`` for int_{-1}^{1} f dtau."""
        return np.concatenate([self._local(i)[1] for i in range(len(self.degrees))])

    def _local(self, i: int):
        a, b = self.breaks[i], self.breaks[i + 1]
        t = lgr_points(self.degrees[i])
        return a + (t + 1) * (b - a) / 2, lgr_weights(t) * (b - a) / 2

    @cached_property
    def D(self) -> np.ndarray:
        """Block differentiation matrix (n_nodes x n_nodes + 1) in d/dtau (global tau)."""
        D = np.zeros((self.n_nodes, self.n_nodes + 1))
        row = 0
        for i, N in enumerate(self.degrees):
            a, b = self.breaks[i], self.breaks[i + 1]
            t = lgr_points(N)
            s = np.append(t, 1.0)
            D[row:row + N, row:row + N + 1] = differentiation_matrix(t, s) * 2 / (b - a)
            row += N
        return D

    def interval_of(self, tau: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.breaks, tau, side="right") - 1, 0, len(self.degrees) - 1)

    def interpolate_states(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """States X (n_nodes + 1, n) anywhere in [-1, 1] by each interval's Lagrange polynomial."""
        tau = np.atleast_1d(np.asarray(tau, float))
        out = np.empty((len(tau),) + X.shape[1:])
        row = 0
        seg = self.interval_of(tau)
        for i, N in enumerate(self.degrees):
            sel = seg == i
            if sel.any():
                support = self.tau_states[row:row + N + 1]
                out[sel] = interpolate(support, X[row:row + N + 1], tau[sel])
            row += N
        return out

    def interpolate_controls(self, U: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Controls U (n_nodes, m) anywhere: each interval's polynomial through its N nodes."""
        tau = np.atleast_1d(np.asarray(tau, float))
        out = np.empty((len(tau),) + U.shape[1:])
        row = 0
        seg = self.interval_of(tau)
        for i, N in enumerate(self.degrees):
            sel = seg == i
            if sel.any():
                out[sel] = interpolate(self.tau[row:row + N], U[row:row + N], tau[sel]) if N > 1 else U[row]
            row += N
        return out
