"""A guide that rides the envelope's corner, solved twice in one process (planner.ocp.RESOLVE_DIVERGED).

    python benchmarks/bench_pivoting.py [--scenario scenarios/corner.toml] [--iterations 60]

The scenario's flight from the failure is started as the main job starts it, up to its first
guide solve; that NLP is then built twice, without the divergence watch: with the planner's
first-solve options (IPOPT's default MUMPS pivot threshold 1e-6, the adaptive barrier) and with
those of its second solve of a guide whose multipliers diverged (``planner.ocp.RESOLVE_DIVERGED``:
threshold 0, pivoting for sparsity, and the monotone barrier). Each is solved for the same number
of IPOPT iterations from the same start and guess. Prints each one's wall, thread CPU and process
CPU time and its largest Hessian regularisation, then the ratio of the wall times. The default
scenario is the default Monte Carlo campaign's case 40 (a 16.5 deg rudder jam planned at 16.6
deg), whose first guide ran at 0.3-0.5 s an iteration with the first-solve options.
The last line is: first_options_s=<t> resolve_diverged_s=<t> ratio=<r>
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import planner.ocp as ocp
import planner.roles as roles
from models.aircraft import load as load_aircraft
from planner.inflight import fly_from_failure
from planner.plan import load_estimator, planning_estimator
from planner.scenario import Scenario

class _Captured(BaseException):
    """The first guide solve, stopped before it runs: its NLP and its arguments."""


def first_guide(scenario: str):
    """(the OCP, its solve's positional and keyword arguments) of the flight's first guide solve."""
    sc = Scenario.load(scenario)
    solve = ocp.OCP.solve

    def capture(self, *a, **k):
        if self.role.name == roles.GUIDE.name:
            raise _Captured(self, a, k)
        return solve(self, *a, **k)

    ocp.OCP.solve = capture
    try:
        fly_from_failure(sc, planning_estimator(sc, load_estimator(sc)), load_aircraft(sc.aircraft), "piecewise")
    except _Captured as c:
        return c.args
    finally:
        ocp.OCP.solve = solve
    raise SystemExit(f"{scenario}: its flight solved no guide")


def timed(nlp: ocp.OCP, second: bool, iterations: int, a, k) -> tuple[float, float, float, ocp.Solution, float]:
    """The NLP rebuilt unwatched, with the second solve's options or not, and an iteration budget, solved:
    wall, thread and process CPU time [s], its solution and its largest Hessian regularisation."""
    saved = dict(roles.ITERATIONS)
    roles.ITERATIONS[nlp.role.budget] = iterations
    try:
        again = ocp.OCP(nlp.problem, nlp.mesh, dataclasses.replace(nlp.role, stop_diverged=False), retry=nlp.retry,
                        repair_points=nlp.repair_points, resolve_diverged=second)
    finally:
        roles.ITERATIONS.clear()
        roles.ITERATIONS.update(saved)
    w, th, cpu = time.perf_counter(), time.thread_time(), time.process_time()
    sol = again.solve(*a, **k)
    out = time.perf_counter() - w, time.thread_time() - th, time.process_time() - cpu
    reg = max(again.solver.stats()["iterations"]["regularization_size"] or [0.0])
    return (*out, sol, reg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/corner.toml")
    ap.add_argument("--iterations", type=int, default=60)
    args = ap.parse_args(argv)
    if args.iterations < 1:
        ap.error("--iterations must be >= 1")
    nlp, a, k = first_guide(args.scenario)
    print(f"{args.scenario}: first guide, {nlp.mesh.n_nodes} nodes, {args.iterations} IPOPT iterations")
    walls = {}
    for name, second in (("first-solve options", False), ("RESOLVE_DIVERGED", True)):
        wall, thread, cpu, sol, reg = timed(nlp, second, args.iterations, a, k)
        walls[second] = wall
        print(f"  {name}: {wall:7.2f} s wall, {thread:7.2f} s thread CPU, {cpu:7.2f} s process CPU; "
              f"{sol.iterations} iterations, {sol.status[:60]}; largest regularisation {reg:.1e}")
    d, r = walls[False], walls[True]
    print(f"first_options_s={d:.3f} resolve_diverged_s={r:.3f} ratio={d / max(r, 1e-9):.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
