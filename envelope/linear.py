"""Linear analysis of trims (SPEC §10): the 8-state linearisation as named matrices, its
eigenvalues, stability and PBH controllability with the lost controls removed.

:class:`LinearModels` holds N linearisations dx/dt = A dx + B du, with the names and units of
their states and inputs (as JSBSim's linearisation and python-control's state-space systems
name them), so that a caller asks for ``models.entry("B", "q", "elevator")`` rather than an
index into a reshaped array.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.aircraft import COMMANDS

STATES8 = ("V", "alpha", "beta", "p", "q", "r", "phi", "theta")
STATE_UNITS = ("m/s", "rad", "rad", "rad/s", "rad/s", "rad/s", "rad", "rad")
INPUT_UNITS = {"elevator": "rad", "aileron": "rad", "rudder": "rad", "throttle": "1"}
MARGINAL = 0.01          # |Re lambda| below this is marginal [1/s] (SPEC §10, §15.1)
PBH_RTOL = 1e-7          # singular values below this x max|[A B]| count as zero (PBH rank)


@dataclass(frozen=True, eq=False)
class LinearModels:
    """N linearisations at trims: A (N, 8, 8) over :data:`STATES8`, B (N, 8, m) over ``inputs``
    (grouped controls, :data:`models.aircraft.COMMANDS` by default), SI."""

    A: np.ndarray
    B: np.ndarray
    inputs: tuple[str, ...] = COMMANDS
    states: tuple[str, ...] = STATES8

    @classmethod
    def from_columns(cls, A: np.ndarray, B: np.ndarray) -> "LinearModels":
        """From the batched Function's horizontally stacked output: A (8, 8N), B (8, 4N)."""
        n = A.shape[1] // 8
        return cls(A.reshape(8, n, 8).transpose(1, 0, 2), B.reshape(8, n, len(COMMANDS)).transpose(1, 0, 2))

    def __len__(self) -> int:
        return self.A.shape[0]

    @property
    def state_units(self) -> tuple[str, ...]:
        return tuple(STATE_UNITS[STATES8.index(s)] for s in self.states)

    @property
    def input_units(self) -> tuple[str, ...]:
        return tuple(INPUT_UNITS[c] for c in self.inputs)

    def entry(self, matrix: str, row: str, col: str) -> np.ndarray:
        """One entry over the N models: ``entry("A", "q", "alpha")`` is dq_dot/dalpha [1/s]."""
        if matrix == "A":
            return self.A[:, self.states.index(row), self.states.index(col)]
        if matrix == "B":
            return self.B[:, self.states.index(row), self.inputs.index(col)]
        raise ValueError(f"matrix must be 'A' or 'B', got {matrix!r}")

    def with_inputs(self, inputs: tuple[str, ...]) -> "LinearModels":
        """The same models with only ``inputs`` (e.g. the lost controls removed)."""
        return LinearModels(self.A, self.B[:, :, [self.inputs.index(c) for c in inputs]], tuple(inputs), self.states)


def linear_analysis(A: np.ndarray, B: np.ndarray, V: np.ndarray):
    """Eigenvalues, stability and controllability of N linear models (N x 8 x 8, N x 8 x m).

    stable: every Re lambda < MARGINAL (marginal roots, |Re| < MARGINAL, count as stable and
    are flagged). Controllability by the PBH (Popov-Belevitch-Hautus) eigenvector test on the
    V-normalised model: a mode lambda is uncontrollable iff a left eigenvector w (w^T A =
    lambda w^T) has w^T B = 0; rank = n - number of uncontrollable modes. Points with nearly
    repeated eigenvalues use the rank test of [A - lambda I, B] instead (:func:`_pbh_rank`).
    """
    n = A.shape[1]
    A, B = A.copy(), B.copy()
    A[:, 0, :] /= V[:, None]          # V normalised by the trim speed: all states O(1)
    A[:, :, 0] *= V[:, None]
    B[:, 0, :] /= V[:, None]
    finite = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    A[~finite], B[~finite] = 0.0, 0.0
    lam, W = np.linalg.eig(A.transpose(0, 2, 1))          # columns of W: left eigenvectors of A
    scale = np.maximum(1.0, np.abs(np.concatenate([A, B], axis=2)).max(axis=(1, 2)))
    wb = np.linalg.norm(np.einsum("nik,nij->nkj", W, B), axis=2) / np.linalg.norm(W, axis=1)
    uncontrollable = wb < PBH_RTOL * scale[:, None]
    rank = n - uncontrollable.sum(axis=1)
    gap = np.where(np.eye(n, dtype=bool), np.inf, np.abs(lam[:, :, None] - lam[:, None, :]))
    repeated = (gap < 1e-6 * np.maximum(1.0, np.abs(lam))[:, :, None]).any(axis=(1, 2)) & finite
    if repeated.any():
        rank[repeated] = _pbh_rank(A[repeated], B[repeated], lam[repeated], scale[repeated])
    lam = np.where(finite[:, None], lam, np.nan)
    re = lam.real
    stable = finite & (np.nanmax(re, axis=1) < MARGINAL)
    marginal = finite & (np.abs(re) < MARGINAL).any(axis=1)
    rank = np.where(finite, rank, 0)
    return lam, stable, marginal, finite & (rank == n), rank


def _pbh_rank(A, B, lam, scale):
    """Controllability-matrix rank by the PBH rank test: n - sum over distinct eigenvalues of
    (n - rank [A - lambda I, B]), the rank from the eigenvalues (sigma^2) of M M^H."""
    n = A.shape[1]
    rank = np.full(A.shape[0], n)
    for i in range(A.shape[0]):
        distinct = []
        for z in lam[i]:
            if all(abs(z - w) > 1e-6 * max(1.0, abs(z)) for w in distinct):
                distinct.append(z)
        for z in distinct:
            M = np.hstack([A[i] - z * np.eye(n), B[i]])
            s = np.linalg.svd(M, compute_uv=False)
            rank[i] -= n - int((s > PBH_RTOL * scale[i]).sum())
    return rank
