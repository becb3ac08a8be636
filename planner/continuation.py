"""The NLPs of one role on meshes of one degree, and how a solution moves from mesh to mesh.

Shared by the one-piece plan (:mod:`planner.onepiece`: 20 -> ... -> 400 nodes) and the guide
(:mod:`planner.guide`: a coarse mesh, refined where it cuts terrain). Each mesh's NLP is built
once, when first needed, and kept.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from planner.collocation import Mesh
from planner.dense import bad_intervals, cutting_intervals
from planner.ocp import OCP, Problem, Runway, Solution, State
from planner.roles import Role


@dataclass(frozen=True)
class Step:
    """One mesh solve: its nodes, solve and build times [s], IPOPT iterations and status, cost."""

    nodes: int
    solve_s: float
    build_s: float
    iterations: int
    status: str
    cost: float

    def as_dict(self) -> dict:
        return {"nodes": self.nodes, "solve_s": self.solve_s, "build_s": self.build_s,
                "iterations": self.iterations, "status": self.status}


class MeshSolver:
    """The NLPs of ``role`` on meshes of degree-``degree`` LGR intervals, cached per mesh."""

    def __init__(self, problem: Problem, role: Role, degree: int, max_wall_s: float | None = None):
        """``max_wall_s``: each mesh solve's budget (default: the role's)."""
        self.problem, self.role, self.degree, self.max_wall_s = problem, role, degree, max_wall_s
        self._ocps: dict[Mesh, tuple[OCP, float]] = {}

    @property
    def build_s(self) -> float:
        """The time spent building the NLPs so far [s]."""
        return sum(b for _, b in self._ocps.values())

    def ocp(self, mesh: Mesh, retry: bool = False, resolve_diverged: bool = False) -> tuple[OCP, float]:
        """The mesh's NLP (``retry``: with IPOPT's retry options, :data:`planner.ocp.IPOPT_RETRY`;
        ``resolve_diverged``: MUMPS pivoting for sparsity, the monotone barrier,
        :data:`planner.ocp.RESOLVE_DIVERGED`) and the time its build took now (0 when it was built
        before)."""
        key = (mesh, retry, resolve_diverged)
        if key not in self._ocps:
            t = time.perf_counter()
            self._ocps[key] = (OCP(self.problem, mesh, self.role, self.max_wall_s, retry,
                                   resolve_diverged=resolve_diverged), time.perf_counter() - t)
            return self._ocps[key]
        return self._ocps[key][0], 0.0

    def mesh(self, nodes: int) -> Mesh:
        """A uniform mesh of about ``nodes`` nodes."""
        return Mesh.uniform(max(1, nodes // self.degree), self.degree)

    @staticmethod
    def guess_on(mesh: Mesh, src) -> tuple[np.ndarray, np.ndarray, float]:
        """States, controls and tf on ``mesh`` from a Solution or a sampled path (t, X, U, tf)."""
        if isinstance(src, Solution):
            tf = src.tf
            ts = (mesh.tau_states + 1) * tf / 2
            return src.states_at(ts), src.controls_at(ts[:-1]), tf
        t, X, U, tf = src
        ts = (mesh.tau_states + 1) * tf / 2
        Xg = np.column_stack([np.interp(ts, t, X[:, i]) for i in range(4)])
        Ug = np.column_stack([np.interp(ts[:-1], t, U[:, i]) for i in range(3)])
        return Xg, Ug, tf

    def solve_mesh(self, mesh: Mesh, start: State, runway: Runway, src, retry: bool = True
                   ) -> tuple[Solution, Step]:
        """From ``start`` to the runway threshold on ``mesh``, from the guess ``src``.

        - A solve stopped because its multipliers diverged (a role with ``stop_diverged``:
          :class:`planner.ocp.DivergenceWatch`) is solved again from the same guess, MUMPS pivoting
          for sparsity and the barrier monotone (:data:`planner.ocp.RESOLVE_DIVERGED`). A solve the
          watch does not stop is exactly what it was.
        - With ``retry``, a failed solve (IPOPT's failure, or its deadline without a usable iterate)
          is retried once from the same guess with IPOPT's retry options
          (:data:`planner.ocp.IPOPT_RETRY`); the retry never starts from a stopped iterate. A solve
          that ran away (:attr:`planner.ocp.Solution.ran_away`) is not retried."""
        guess = self.guess_on(mesh, src)
        ocp, build_s = self.ocp(mesh)
        lbx, ubx = ocp.bounds(start, runway)
        sol = ocp.solve(lbx, ubx, guess, heading=runway.heading)
        solve_s, iterations = sol.solve_s, sol.iterations
        if sol.diverged:
            sparse, b = self.ocp(mesh, resolve_diverged=True)
            first, sol = sol, sparse.solve(lbx, ubx, guess, heading=runway.heading)
            build_s, solve_s, iterations = build_s + b, solve_s + sol.solve_s, iterations + sol.iterations
            sol = replace(sol, status=f"{sol.status} (solved again pivoting for sparsity, barrier monotone, "
                                      f"after '{first.status}')")
        # a slow-decay role solved with the retry's options; a solve stopped by its hang guard ran away
        # (the default campaign's case 85: its retry met the guard too, 283 + 290 s of CPU time)
        if sol.success or not retry or self.role.slow_decay or sol.ran_away:
            return sol, Step(mesh.n_nodes, solve_s, build_s, iterations, sol.status, sol.cost)
        first = sol
        again, retry_build_s = self.ocp(mesh, retry=True)
        sol = again.solve(lbx, ubx, guess, heading=runway.heading)
        sol = replace(sol, status=f"{sol.status} (retried after '{first.status}')")
        return sol, Step(mesh.n_nodes, solve_s + sol.solve_s, build_s + retry_build_s,
                         iterations + sol.iterations, sol.status, sol.cost)

    def refine(self, sol: Solution, start: State, runway: Runway, rounds: int, steps: list | None = None,
               envelope: bool = True, retry: bool = True) -> Solution:
        """Split the mesh intervals whose dense path cuts the terrain (or, with ``envelope``, leaves
        the envelope) and solve again, up to ``rounds`` times (the last successful solution is kept;
        ``retry``: a failed refinement is retried, :meth:`solve_mesh`)."""
        for _ in range(rounds):
            bad = bad_intervals(self.problem, sol) if envelope else cutting_intervals(self.problem, sol)
            if not bad.size:
                break
            breaks = list(sol.mesh.breaks)
            new = sorted(set(breaks) | {0.5 * (breaks[i] + breaks[i + 1]) for i in bad})
            mesh = Mesh(tuple(new), (self.degree,) * (len(new) - 1))
            nxt, st = self.solve_mesh(mesh, start, runway, sol, retry=retry)
            if steps is not None:
                steps.append(st)
            if not nxt.success and sol.success:
                break
            sol = nxt
        return sol
