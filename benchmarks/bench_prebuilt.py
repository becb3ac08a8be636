"""What an IPOPT iteration's function evaluations cost with the envelope's data as parameters
(planner.parametric_envelope, issue 12) against the same NLP with them baked in, in one process.

    python benchmarks/bench_prebuilt.py [--scenario scenarios/paper.toml] [--reps 300]

For a segment, a guide, an approach and the 400-node one-piece mesh of the scenario's planning
problem, both NLPs are built, their build timed, and IPOPT's three evaluations (``nlp_g``,
``nlp_jac_g``, ``nlp_hess_l``) timed at one random point, alternating the two NLPs; it checks that
they give the same constraints, Jacobian and Hessian (the largest differences are printed). The last
line is ``iteration_ratio=`` (parametric / baked, the sum of the three evaluations, median over the
meshes) ``one_piece_ratio=``.
"""
from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from planner.collocation import Mesh
from planner.ocp import OCP, SCALE_T, SCALE_U, SCALE_X, clear_built
from planner.plan import load_estimator, problem_for
from planner.roles import APPROACH, GUIDE, ONE_PIECE, SEGMENT
from planner.scenario import Scenario

MESHES = ((SEGMENT, (5, 2)), (GUIDE, (6, 4)), (APPROACH, (10, 4)), (ONE_PIECE, (100, 4)))


def point(n: int, rng) -> np.ndarray:
    X = np.c_[rng.uniform(0, 2e4, n + 1), rng.uniform(-5e3, 5e3, n + 1), rng.uniform(500, 6000, n + 1),
              rng.uniform(-np.pi, np.pi, n + 1)]
    U = np.c_[rng.uniform(45, 75, n), rng.uniform(-0.08, 0.02, n), rng.uniform(-0.05, 0.05, n)]
    return np.r_[(X / SCALE_X).ravel(), (U / SCALE_U).ravel(), 500.0 / SCALE_T]


def timed(f, args, reps: int) -> float:
    f(*args)
    t = time.perf_counter()
    for _ in range(reps):
        f(*args)
    return 1e3 * (time.perf_counter() - t) / reps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--reps", type=int, default=300)
    args = ap.parse_args(argv)
    sc = Scenario.load(args.scenario)
    problem, _, _ = problem_for(sc, load_estimator(sc))
    print(f"the envelope constraint's form: {problem.envelope.form}")
    rng = np.random.default_rng(0)
    print("| NLP | build baked / parametric [s] | constraints [ms] | Jacobian [ms] | Hessian [ms] | iteration ratio |"
          " largest difference (g, J, H) |")
    print("|---|---|---|---|---|---|---|")
    ratios = {}
    for role, (intervals, degree) in MESHES:
        mesh = Mesh.uniform(intervals, degree)
        built = {}
        for parametric in (False, True):
            clear_built()
            t = time.perf_counter()
            built[parametric] = (OCP(problem, mesh, role, parametric=parametric), time.perf_counter() - t)
        n = built[False][0].n
        x = ca.DM(point(n, rng))
        lam = ca.DM(rng.normal(size=len(built[False][0].lbg)))
        reps = max(20, args.reps // (1 + n // 40))
        ms, out = {}, {}
        for parametric, (ocp, _) in built.items():
            p = ca.DM(ocp.parameter_vector())
            fs = [ocp.solver.get_function(k) for k in ("nlp_g", "nlp_jac_g", "nlp_hess_l")]
            calls = [(fs[0], (x, p)), (fs[1], (x, p)), (fs[2], (x, p, 1.0, lam))]
            ms[parametric] = [timed(f, a, reps) for f, a in calls]
            out[parametric] = [np.array(fs[0](x, p)).ravel(), fs[1](x, p)[1], fs[2](x, p, 1.0, lam)]
        dg = np.abs(out[True][0] - out[False][0]).max()
        dJ = float(ca.mmax(ca.fabs(out[True][1] - out[False][1])))
        dH = float(ca.mmax(ca.fabs(out[True][2] - out[False][2])))
        ratio = sum(ms[True]) / sum(ms[False])
        ratios[role.name] = ratio
        cells = [f"{ms[False][k]:.3f} / {ms[True][k]:.3f}" for k in range(3)]
        print(f"| {role.name}, {n} nodes | {built[False][1]:.2f} / {built[True][1]:.2f} | " + " | ".join(cells)
              + f" | {ratio:.2f} | {dg:.0e}, {dJ:.0e}, {dH:.0e} |")
    clear_built()
    print(f"iteration_ratio={np.median(list(ratios.values())):.3f} one_piece_ratio={ratios['one-piece']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
