"""Issue 12: can the envelope row be an NLP *parameter*, so that solvers are built before the
failure? The polar radius r(theta, h, gamma) of planner.envelope_constraint is a tensor cubic
B-spline of 80 x 8 x 11 = 7040 coefficients. This benchmark builds one NLP of N nodes whose rows
are r(x_k) >= 0.45 (a toy with the envelope row's size and smoothness) three ways, and solves it:

* ``fixed``: the coefficients numeric (today: the NLP is built for the failure, after it);
* ``parametric``: ``casadi.bspline`` with the coefficients an MX parameter (built once, the
  failure's coefficients passed at solve time);
* ``parametric, mapped``: the same as one Function mapped over the nodes, the coefficients shared;
* ``parametric, gathered`` (thirteenth stop): a uniform cubic B-spline written out, each node's 64
  coefficients gathered from the parameter vector by a symbolic index (``C[idx]``, an MX
  parametric getter: no derivative of the coefficient vector is ever formed), the basis weights
  of its cell an SX Function of the node; the same size of data, on uniform knots.

It also times the parametric *interpolant* (``casadi.interpolant(..., "bspline", grid, 1)``, the
data an input), the route the ninth and tenth stops tried (docs/planner.md).

    python benchmarks/bench_parametric_envelope.py [--nodes 100]

Prints each way's build time, solve time and time per IPOPT iteration, and the ratio of each
per-iteration time to the fixed one's, measured in the same process.
"""
from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

SHAPE = (80, 8, 11)        # planner.envelope_constraint: 72 polar angles + 2 x 4 padding, 8 altitudes, 11 angles


def _knots(a: float, b: float, n: int, degree: int = 3) -> list[float]:
    """A clamped knot vector of ``n`` cubic basis functions on [a, b]."""
    return list(np.r_[[a] * degree, np.linspace(a, b, n - degree + 1), [b] * degree])


KNOTS = [_knots(-np.pi - 0.35, np.pi + 0.35, SHAPE[0]), _knots(0.0, 6000.0, SHAPE[1]), _knots(-0.087, 0.087, SHAPE[2])]
LBX, UBX, X0 = [-3.0, 0.0, -0.087], [3.0, 6000.0, 0.087], [0.3, 3000.0, 0.01]


def _gathered(n: int, C: ca.MX) -> tuple[ca.MX, ca.MX]:
    """``parametric, gathered``: the rows r(x_k) of n nodes, r a uniform cubic B-spline of the
    coefficients C (SHAPE, C order; the cardinal basis, the first and last coefficient of each
    axis outside its range)."""
    lo, hi = np.array(LBX), np.array(UBX)
    lo[0], hi[0] = KNOTS[0][0], KNOTS[0][-1]
    step = (hi - lo) / (np.array(SHAPE) - 3)
    strides = np.array([SHAPE[1] * SHAPE[2], SHAPE[2], 1])
    offsets = ca.DM([a * strides[0] + b * strides[1] + c * strides[2]
                     for a in range(4) for b in range(4) for c in range(4)])
    xs = ca.SX.sym("x", 3)
    ws, base = [], 0
    for d in range(3):
        s = (xs[d] - lo[d]) / step[d]
        i = ca.fmin(ca.fmax(ca.floor(s), 0), SHAPE[d] - 4)     # the cell (no derivative)
        f = s - i
        ws.append(ca.vertcat((1 - f) ** 3, 3 * f**3 - 6 * f**2 + 4, -3 * f**3 + 3 * f**2 + 3 * f + 1, f**3) / 6)
        base = base + i * strides[d]
    cell = ca.Function("cell", [xs], [ca.kron(ca.kron(ws[0], ws[1]), ws[2]), base + offsets])
    x = ca.MX.sym("x", 3, n)
    w, idx = cell.map(n)(x)
    return x, ca.sum1(ca.reshape(C[ca.vec(idx)], 64, n) * w).T


def _solve(rows, x, p=None, coefficients=None) -> tuple[float, float, int, str]:
    n = x.shape[1]
    nlp = {"x": ca.vec(x), "f": ca.sumsqr(x[0, :] - 1.0), "g": rows}
    if p is not None:
        nlp["p"] = p
    t = time.perf_counter()
    solver = ca.nlpsol("toy", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    build = time.perf_counter() - t
    kw = {"x0": np.tile(np.array(X0)[:, None], (1, n)).ravel(order="F"), "lbg": 0.45, "ubg": np.inf,
          "lbx": np.tile(np.array(LBX)[:, None], (1, n)).ravel(order="F"),
          "ubx": np.tile(np.array(UBX)[:, None], (1, n)).ravel(order="F")}
    if p is not None:
        kw["p"] = coefficients
    t = time.perf_counter()
    solver(**kw)
    solve = time.perf_counter() - t
    stats = solver.stats()
    return build, solve, int(stats["iter_count"]), str(stats["return_status"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", type=int, default=100)
    args = ap.parse_args(argv)
    n, m = args.nodes, int(np.prod(SHAPE))
    coefficients = np.random.default_rng(0).uniform(0.4, 0.6, m)
    C = ca.MX.sym("C", m)
    rows = {}
    x = ca.MX.sym("x", 3, n)
    rows["fixed"] = _solve(ca.vertcat(*[ca.bspline(x[:, k], ca.DM(coefficients), KNOTS, [3, 3, 3], 1, {})
                                        for k in range(n)]), x)
    rows["parametric"] = _solve(ca.vertcat(*[ca.bspline(x[:, k], C, KNOTS, [3, 3, 3], 1, {}) for k in range(n)]),
                                x, C, coefficients)
    x1 = ca.MX.sym("x1", 3)
    per_node = ca.Function("r", [x1, C], [ca.bspline(x1, C, KNOTS, [3, 3, 3], 1, {})])
    rows["parametric, mapped"] = _solve(per_node.map(n, [False, True], [False])(x, C).T, x, C, coefficients)
    xg, rg = _gathered(n, C)
    rows["parametric, gathered"] = _solve(rg, xg, C, coefficients)
    base = rows["fixed"][1] / max(rows["fixed"][2], 1)
    print(f"| {n} nodes, {m} coefficients | build | solve | iterations | per iteration | ratio to fixed |")
    print("|---|---|---|---|---|---|")
    for name, (build, solve, it, status) in rows.items():
        per = solve / max(it, 1)
        print(f"| {name} | {build:.2f} s | {solve:.3f} s ({status}) | {it} | {1e3 * per:.2f} ms | {per / base:.1f} |")
    grid = [np.linspace(k[0], k[-1], s) for k, s in zip(KNOTS, SHAPE)]
    interp = ca.interpolant("r", "bspline", grid, 1, {"algorithm": "smooth_linear"})
    point = ca.DM(X0)
    t = time.perf_counter()
    for _ in range(5):
        interp(point, coefficients)
    print(f"parametric interpolant (data an input): one evaluation {1e3 * (time.perf_counter() - t) / 5:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
