"""The side-by-side with YAPSS (benchmarks/bench_yapss.py, issue 12) compares one problem.

Its figures mean something only if YAPSS's transcription and the project's NLP have the same
optimum. Here on ``paper.toml``'s one-piece problem on a 20-node mesh: YAPSS started at the project's
optimum stays at its cost. Control: the same with YAPSS's clearance rows raised by 100 m, a
different problem, moves the cost by more than 1 %.
"""
from __future__ import annotations

import os
from dataclasses import replace

import casadi as ca
import pytest

from envelope.estimator import Estimator, shipped_path
from planner.continuation import MeshSolver
from planner.guess import first_guess
from planner.plan import envelope_for, problem_for
from planner.roles import ONE_PIECE
from planner.scenario import Scenario

try:
    import yapss  # noqa: F401  (installed by make setup, without its casadi pin)
except ImportError:          # pragma: no cover - CI has it
    if os.environ.get("CI"):
        raise
    pytest.skip("YAPSS is not installed (make setup installs it)", allow_module_level=True)

from benchmarks.bench_yapss import YapssMeshSolver  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")   # YAPSS warns on an unconverged solve


@pytest.fixture(scope="module")
def paper(tables):
    sc = Scenario.load("scenarios/paper.toml")
    est = Estimator.load(shipped_path(sc.options.control_reserve, sc.failure_kind)).conservative()
    problem, _, _ = problem_for(sc, est, envelope_for(sc, est))
    project = MeshSolver(problem, ONE_PIECE, sc.options.degree)
    mesh = project.mesh(20)
    sol, _ = project.solve_mesh(mesh, sc.start, sc.runway, first_guess(problem, sc.start, sc.runway, sc.V0),
                                retry=False)
    assert sol.success, sol.status
    return sc, problem, mesh, sol


def _yapss_from(paper, raise_m: float = 0.0):
    sc, problem, mesh, sol = paper
    ys = YapssMeshSolver(problem, ONE_PIECE, sc.options.degree)
    if raise_m:
        x, y, h = (ca.SX.sym(a) for a in "xyh")
        ys.rows = replace(ys.rows, clearance=ca.Function("raised", [x, y, h],
                                                         [ys.rows.clearance(x, y, h) - raise_m / 100.0]))
    out, _ = ys.solve_mesh(mesh, sc.start, sc.runway, sol)
    return out, sol


def test_yapss_keeps_the_projects_optimum(paper):
    out, sol = _yapss_from(paper)
    assert out.success, out.status
    assert abs(out.cost - sol.cost) / sol.cost < 1e-5
    assert abs(out.tf - sol.tf) < 1.0
    assert out.iterations < 100         # measured: 17 (from its own first guess: 325)


def test_control_a_different_problem_moves_the_cost(paper):
    out, sol = _yapss_from(paper, raise_m=100.0)
    assert abs(out.cost - sol.cost) / sol.cost > 0.01     # measured: +5.7 %
