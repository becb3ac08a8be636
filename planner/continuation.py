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

    def ocp(self, mesh: Mesh, retry: bool = False, warmup: bool = False) -> tuple[OCP, float]:
        """The mesh's NLP (``retry``: with IPOPT's retry options, :data:`planner.ocp.IPOPT_RETRY`;
        ``warmup``: the limited-memory warm-up, :class:`planner.ocp.OCP`) and the time its build took
        now (0 when it was built before)."""
        key = (mesh, retry, warmup)
        if key not in self._ocps:
            t = time.perf_counter()
            self._ocps[key] = (OCP(self.problem, mesh, self.role, self.max_wall_s, retry, warmup=warmup),
                               time.perf_counter() - t)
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

        - A solve stopped because its multipliers diverged (a role with ``stop_diverged``,
          :data:`planner.ocp.DIVERGED_LAMBDA`) is solved again: first a limited-memory warm-up from
          the same guess (:data:`planner.roles.WARMUP_ITERATIONS` iterations), then the exact Hessian
          from the warm-up's last iterate. Where that fails too, the solve is run once more from the
          guess without the stop: exactly the solve the watch had stopped, to its own budgets, so that
          a solve that converges slowly through its divergence (the default campaign's case 9, 16.0 deg)
          is never lost to the watch.
        - With ``retry``, a failed solve (IPOPT's failure, or its deadline without a usable iterate)
          is retried once from the same guess with IPOPT's retry options (:data:`planner.ocp.IPOPT_RETRY`),
          without the stop: a solve that succeeds is exactly what it was, and the retry never starts
          from a stopped iterate."""
        guess = self.guess_on(mesh, src)
        ocp, build_s = self.ocp(mesh)
        lbx, ubx = ocp.bounds(start, runway)
        sol = ocp.solve(lbx, ubx, guess, heading=runway.heading)
        solve_s, iterations = sol.solve_s, sol.iterations
        if sol.diverged:
            stopped = sol
            warm, b = self.ocp(mesh, warmup=True)
            w = warm.solve(lbx, ubx, guess, heading=runway.heading)
            build_s, solve_s, iterations = build_s + b, solve_s + w.solve_s, iterations + w.iterations
            again = None
            if np.all(np.isfinite(w.X)) and np.all(np.isfinite(w.U)) and np.isfinite(w.tf):
                again = ocp.solve(lbx, ubx, (w.X, w.U, w.tf), heading=runway.heading)
                solve_s, iterations = solve_s + again.solve_s, iterations + again.iterations
            if again is not None and again.success:
                sol = replace(again, status=f"{again.status} (after a limited-memory warm-up of {w.iterations} "
                                            f"iterations; the first solve: {stopped.status})")
            else:
                plain = ocp.solve(lbx, ubx, guess, heading=runway.heading, stop_diverged=False)
                solve_s, iterations = solve_s + plain.solve_s, iterations + plain.iterations
                from_warm = "no usable iterate" if again is None else again.status
                sol = replace(plain, status=f"{plain.status} (without the divergence stop; its warm-up gave "
                                            f"'{from_warm}')")
        if sol.success or not retry or self.role.slow_decay:     # (a slow-decay role solved with the retry's options)
            return sol, Step(mesh.n_nodes, solve_s, build_s, iterations, sol.status, sol.cost)
        first = sol
        again, retry_build_s = self.ocp(mesh, retry=True)
        sol = again.solve(lbx, ubx, guess, heading=runway.heading, stop_diverged=False)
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
