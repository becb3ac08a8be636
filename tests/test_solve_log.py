"""The solve ledger (planner.solve_log): what a flight's summary says about its NLP solves."""
from __future__ import annotations

import pytest

from planner import solve_log
from planner.solve_log import SolveRecord
from tests.test_deadlines import paper  # noqa: F401  (the fixture: paper.toml's problem)


def _rec(role, cpu_s, success=True, iterations=10):
    return SolveRecord(role, 20, iterations, cpu_s, success, "Solve_Succeeded" if success else "failed")


def test_the_summary_adds_up_per_role_and_names_the_slowest_solve():
    recs = [_rec("guide", 2.0, iterations=100), _rec("segment", 0.1), _rec("guide", 200.0, False, 2500),
            _rec("segment", 0.3, False)]
    s = solve_log.summary(recs)
    assert s["by_role"]["guide"] == {"solves": 2, "failed": 1, "iterations": 2600, "cpu_s": 202.0}
    assert s["by_role"]["segment"]["solves"] == 2 and s["by_role"]["segment"]["failed"] == 1
    assert s["by_role"]["segment"]["cpu_s"] == pytest.approx(0.4)
    assert s["slowest"] == {"role": "guide", "nodes": 20, "iterations": 2500, "cpu_s": 200.0, "success": False,
                            "status": "failed"}
    assert solve_log.summary([]) == {"by_role": {}, "slowest": None}


def test_a_recording_gets_only_the_solves_made_while_it_is_open(paper):
    """Every OCP.solve is recorded in each open ledger, nested ones included; one made outside
    is not (the negative control)."""
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, problem = paper
    ms = MeshSolver(problem, GUIDE, 4)
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    mesh = ms.mesh(20)
    ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)          # outside: not recorded
    with solve_log.recording() as outer:
        sol, _ = ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)
        with solve_log.recording() as inner:
            ms.solve_mesh(mesh, sc.start, sc.runway, sol, retry=False)
    ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)          # after: not recorded
    assert len(outer) == 2 and len(inner) == 1 and inner[0] == outer[1]
    r = outer[0]
    assert (r.role, r.nodes, r.iterations, r.success) == ("guide", mesh.n_nodes, sol.iterations, sol.success)
    assert r.status == sol.status and r.cpu_s > 0


def test_a_flight_sees_only_the_solves_of_its_own_thread(paper):
    """Flights flown side by side in one process (a Dask worker's threads) keep apart: a solve made in
    another thread while a flight's ledger, allowance check and solve count are open reaches none of
    them. Control: the same solve made in the flight's own thread reaches all three."""
    import threading

    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.ocp import before_every_solve, solves_so_far
    from planner.roles import GUIDE

    sc, problem = paper
    ms = MeshSolver(problem, GUIDE, 4)
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    mesh = ms.mesh(20)

    def solve():
        ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)

    checked = []
    with solve_log.recording() as ledger, before_every_solve(lambda: checked.append(1)):
        before = solves_so_far()
        other = threading.Thread(target=solve)
        other.start()
        other.join()
        assert (len(ledger), len(checked), solves_so_far() - before) == (0, 0, 0)
        solve()                                                              # control: this thread's
        assert (len(ledger), len(checked), solves_so_far() - before) == (1, 1, 1)
