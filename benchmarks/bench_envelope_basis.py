"""Issue 12: can a failure's envelope enter an NLP built before the failure through a *fixed*
basis, so that only a few numbers, not the spline's 7040 coefficients, are NLP parameters?

The envelope row of :class:`planner.envelope_constraint.EnvelopeConstraint` is a smooth_linear
B-spline r(theta, h, gamma) on fixed knots, linear in its radius data. Were every failure's data
(one kind, its trained degrees) close to c0 + sum_m z_m c_m for a few fixed vectors c_m, the NLP
could hold the m + 1 splines of those vectors as constants (one interpolant with m + 1 outputs)
and take the weights z as parameters. A datum off the span by e moves the row by at most max|e|
(a B-spline's basis is a partition of unity), so the row would have to be lowered by that much
to stay conservative. This benchmark measures, in one process, for the scenario's failure kind:

* the polar radius data of the planning envelope (its margins, its bulge correction; the polar form
  at every degree, also where the planner takes the band form) at degrees
  ``--start .. --stop`` in ``--step`` (a degree whose envelope is empty ends the sweep);
* the largest and rms residual of the data off their first m principal directions (all degrees
  in the basis, and each degree left out of it), and of linear interpolation between neighbours
  two steps apart (the table over the degree that the ninth stop tried);
* the cost of the row's value, Jacobian and Hessian on N nodes with an (m + 1)-output spline,
  against the one-output spline of today, and the first build of its derivatives.

    python benchmarks/bench_envelope_basis.py [--scenario scenarios/paper.toml] [--step 0.5]

Last line: ``typical_radius= basis_max_residual_m16= loo_max_residual_m16= interpolation_max_residual=
cost_ratio_m16_30_nodes= cost_ratio_m16_400_nodes=``.
"""
from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np


def radius_data(scenario: str, degrees: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The planning envelope's corrected radius data (flattened) at each degree, and the degrees reached."""
    from planner.envelope_constraint import EnvelopeConstraint
    from planner.plan import load_estimator, margins_for
    from planner.scenario import Scenario

    sc = Scenario.load(scenario)
    est = load_estimator(sc)
    m = margins_for(sc, est)
    cons = est.conservative(m.boundary) if m.flight else est
    rows, done = [], []
    for d in degrees:
        env = cons.envelope(float(d))
        if not env.exists.any():
            print(f"  {d:g} deg: the planning envelope is empty; the sweep ends here")
            break
        t = time.perf_counter()
        ec = EnvelopeConstraint(env, margin=m.constraint, form="polar")   # the polar radius data, at every degree
        rows.append(ec.radius_data.ravel())
        done.append(d)
        print(f"  {d:6.2f} deg: {int(env.exists.sum())} slices, built in {time.perf_counter() - t:.2f} s", flush=True)
    return np.array(rows), np.array(done)


def residuals(R: np.ndarray, modes: int) -> tuple[float, float, float]:
    """(largest, rms) residual of R's rows off their mean and first ``modes`` principal directions,
    and the largest residual of each row off the basis of the others (leave one out)."""
    mu = R.mean(axis=0)
    _, _, Vt = np.linalg.svd(R - mu, full_matrices=False)
    B = Vt[:modes]
    E = (R - mu) - ((R - mu) @ B.T) @ B
    loo = []
    for i in range(len(R)):
        keep = np.arange(len(R)) != i
        mu_i = R[keep].mean(axis=0)
        _, _, Vt_i = np.linalg.svd(R[keep] - mu_i, full_matrices=False)
        e = (R[i] - mu_i) - ((R[i] - mu_i) @ Vt_i[:modes].T) @ Vt_i[:modes]
        loo.append(np.abs(e).max())
    return float(np.abs(E).max()), float(np.sqrt((E ** 2).mean())), float(max(loo))


def row_cost(outputs: int, nodes: int, repeats: int = 30) -> tuple[float, float]:
    """(first build of value + Jacobian + Hessian [s], one evaluation [ms]) of sum_m z_m r_m(x_k)
    on ``nodes`` nodes, r an ``outputs``-output smooth_linear spline of the envelope's size."""
    rng = np.random.default_rng(0)
    th = np.linspace(-np.pi - 0.35, np.pi + 0.35, 80)
    grid = [th, np.linspace(0.0, 6000.0, 8), np.linspace(-0.087, 0.087, 11)]
    data = rng.random(80 * 8 * 11 * outputs)
    r = ca.interpolant("r", "bspline", grid, data, {"algorithm": "smooth_linear"})
    x1, z = ca.SX.sym("x", 3), ca.SX.sym("z", outputs)
    row = ca.Function("row", [x1, z], [ca.dot(r(x1), z)])
    x, lam = ca.SX.sym("X", 3, nodes), ca.SX.sym("lam", nodes)
    g = row.map(nodes)(x, ca.repmat(z, 1, nodes)).T
    t = time.perf_counter()
    xs = ca.vec(x)
    f = ca.Function("f", [xs, z, lam], [g, ca.jacobian(g, xs), ca.hessian(ca.dot(lam, g), xs)[0]])
    build = time.perf_counter() - t
    X = np.column_stack([rng.uniform(-3, 3, nodes), rng.uniform(0, 6000, nodes), rng.uniform(-0.08, 0.08, nodes)]).ravel()
    args = (X, rng.random(outputs), rng.random(nodes))
    f(*args)
    t = time.perf_counter()
    for _ in range(repeats):
        f(*args)
    return build, (time.perf_counter() - t) / repeats * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--start", type=float, default=0.0)
    ap.add_argument("--stop", type=float, default=25.0)
    ap.add_argument("--step", type=float, default=0.5)
    a = ap.parse_args(argv)
    R, degs = radius_data(a.scenario, np.arange(a.start, a.stop + 1e-9, a.step))
    typical = float(np.median(R[R > 0]))
    print(f"{len(degs)} degrees, {R.shape[1]} radius data each; median radius {typical:.3f} (normalised)")
    out = {}
    for modes in (4, 8, 16, 24):
        mx, rms, loo = residuals(R, modes)
        print(f"  {modes:2d} modes: largest residual {mx:.4f}, rms {rms:.5f}, largest left out {loo:.4f}")
        out[modes] = (mx, loo)
    mid = np.abs(R[1:-1] - 0.5 * (R[:-2] + R[2:])).max(axis=1)
    print(f"  linear in the degree over {2 * a.step:g} deg: largest residual per degree "
          f"{mid.min():.4f} .. {mid.max():.4f} (median {np.median(mid):.4f})")
    cost = {}
    for nodes in (30, 400):
        b1, e1 = row_cost(1, nodes)
        b16, e16 = row_cost(16, nodes)
        cost[nodes] = e16 / e1
        print(f"  {nodes} nodes: 1 output {e1:.2f} ms (first build {b1:.2f} s), 16 outputs {e16:.2f} ms "
              f"(first build {b16:.2f} s): ratio {e16 / e1:.2f}")
    print(f"typical_radius={typical:.3f} basis_max_residual_m16={out[16][0]:.4f} loo_max_residual_m16={out[16][1]:.4f} "
          f"interpolation_max_residual={mid.max():.4f} cost_ratio_m16_30_nodes={cost[30]:.2f} "
          f"cost_ratio_m16_400_nodes={cost[400]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
