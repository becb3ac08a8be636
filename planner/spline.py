"""Uniform tensor-product cubic B-splines whose coefficients are data, not structure.

A spline of this module is defined by its grid (first node, step and number of nodes per axis,
and which axes are periodic); its coefficients are a vector that any evaluation takes as an
argument. So one CasADi Function, and one NLP built on it, serves every set of coefficients: the
planner's NLPs are built before the failure and are given the failure's envelope at solve time
(issue 12; :mod:`planner.envelope_constraint`).

The basis is the uniform (cardinal) cubic B-spline (de Boor, *A Practical Guide to Splines*,
1978, ch. IX): on the cell [k, k + 1) of the grid, at the fraction f of it, the four coefficients
k - 1 .. k + 2 weigh (1 - f)^3 / 6, (3 f^3 - 6 f^2 + 4) / 6, (-3 f^3 + 3 f^2 + 3 f + 1) / 6 and
f^3 / 6. The coefficients are the data at the grid's nodes with one pad on each side: on a
periodic axis the data wrapped around, otherwise extrapolated linearly, so that linear data are
reproduced exactly (the basis reproduces polynomials of degree 1 from their samples). Otherwise it
smooths rather than interpolates, by at most a sixth of the data's second difference at a node.

Three evaluations, one definition:

* :meth:`UniformSpline.value`: numerically at many points (numpy);
* :meth:`UniformSpline.mx`: symbolically, the coefficients an MX symbol: each point's 4^d
  coefficients are gathered by a symbolic index (CasADi's parametric getter). No derivative of
  the coefficient vector is ever formed, so an IPOPT iteration costs what it costs with fixed data
  (measured in ``benchmarks/bench_parametric_envelope.py``: 0.7 times, where CasADi's ``bspline``
  with symbolic coefficients costs 7-9 times);
* the cell and its weights (:meth:`UniformSpline.cell`), an SX Function of the point: the part
  that is differentiated.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import product

import casadi as ca
import numpy as np


def cubic_weights(f):
    """The four cubic weights at fraction ``f`` of a cell (numpy or CasADi)."""
    return ((1 - f) ** 3 / 6, (3 * f**3 - 6 * f**2 + 4) / 6, (-3 * f**3 + 3 * f**2 + 3 * f + 1) / 6, f**3 / 6)


@dataclass(frozen=True)
class UniformSpline:
    """A cubic B-spline on a uniform grid: ``nodes[d]`` nodes from ``lo[d]`` every ``step[d]``
    on axis d (periodic axes: period ``nodes[d] * step[d]``)."""

    lo: tuple[float, ...]
    step: tuple[float, ...]
    nodes: tuple[int, ...]
    periodic: tuple[bool, ...]

    def __post_init__(self):
        d = len(self.nodes)
        if not (len(self.lo) == len(self.step) == len(self.periodic) == d):
            raise ValueError(f"a spline's axes disagree: lo {self.lo}, step {self.step}, nodes {self.nodes}, "
                             f"periodic {self.periodic}")
        if any(n < (3 if p else 2) for n, p in zip(self.nodes, self.periodic)) or any(s <= 0 for s in self.step):
            raise ValueError(f"a spline needs at least 2 nodes per axis (3 periodic) and positive steps: "
                             f"nodes {self.nodes}, step {self.step}")

    @property
    def shape(self) -> tuple[int, ...]:
        """The coefficient tensor's shape (C order): the nodes and their pads (one each side; a
        periodic axis two after its last node)."""
        return tuple(n + 3 if p else n + 2 for n, p in zip(self.nodes, self.periodic))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def coefficients(self, data: np.ndarray) -> np.ndarray:
        """The coefficient vector (C order) of ``data`` sampled at the grid's nodes (shape ``nodes``)."""
        c = np.asarray(data, float)
        if c.shape != tuple(self.nodes):
            raise ValueError(f"spline data of shape {c.shape}, the grid's is {tuple(self.nodes)}")
        for ax, per in enumerate(self.periodic):
            first, second = np.take(c, [0], ax), np.take(c, [1], ax)
            last, before = np.take(c, [-1], ax), np.take(c, [-2], ax)
            if per:
                c = np.concatenate([last, c, first, second], axis=ax)
            else:
                c = np.concatenate([2 * first - second, c, 2 * last - before], axis=ax)
        return c.ravel()

    @cached_property
    def _strides(self) -> np.ndarray:
        return np.array([int(np.prod(self.shape[k + 1:])) for k in range(len(self.shape))])

    @cached_property
    def _offsets(self) -> np.ndarray:
        """The flat offsets of a cell's 4^d coefficients from its first."""
        return np.array([int(np.dot(o, self._strides)) for o in product(range(4), repeat=len(self.nodes))])

    def _cell_of(self, x, floor, clip, lib):
        """The cell's first coefficient (flat) and the 4^d weights, for numpy or CasADi."""
        base, ws = 0, []
        for ax in range(len(self.nodes)):
            s = (x[ax] - self.lo[ax]) / self.step[ax]
            i = clip(floor(s), 0, self.nodes[ax] - (1 if self.periodic[ax] else 2))
            ws.append(cubic_weights(s - i))
            base = base + i * int(self._strides[ax])
        w = ws[0]
        for nxt in ws[1:]:
            w = [a * b for a in w for b in nxt]
        return base, w

    def value(self, points: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """The spline at ``points`` (d, N) with ``coefficients`` (size :attr:`size`): (N,).
        Points outside the grid take the polynomial of the nearest cell (clamp them first)."""
        x = np.atleast_2d(np.asarray(points, float))
        base, w = self._cell_of(x, np.floor, np.clip, np)
        idx = base.astype(int)[None, :] + self._offsets[:, None]
        return np.einsum("kn,kn->n", np.asarray(coefficients, float)[idx], np.array(w))

    def weights(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each point's coefficient indices and weights ((4^d, N) each): the spline is linear in
        its coefficients, value = sum(coefficients[idx] * w)."""
        x = np.atleast_2d(np.asarray(points, float))
        base, w = self._cell_of(x, np.floor, np.clip, np)
        return base.astype(int)[None, :] + self._offsets[:, None], np.array(w)

    @cached_property
    def cell(self) -> ca.Function:
        """SX Function: point (d) -> (weights (4^d), coefficient indices (4^d, as reals))."""
        x = ca.SX.sym("x", len(self.nodes))
        base, w = self._cell_of(ca.vertsplit(x), ca.floor, lambda v, a, b: ca.fmin(ca.fmax(v, a), b), ca)
        return ca.Function("spline_cell", [x], [ca.vertcat(*w), base + ca.DM(self._offsets)])

    def mx(self, points: ca.MX, coefficients: ca.MX) -> ca.MX:
        """The spline at ``points`` (MX, d x N) with symbolic ``coefficients``: (1 x N) MX."""
        n = points.shape[1]
        w, idx = self.cell.map(n)(points)
        k = 4 ** len(self.nodes)
        return ca.sum1(ca.reshape(coefficients[ca.vec(idx)], k, n) * w)
