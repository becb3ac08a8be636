"""One-piece planning with mesh continuation (paper §III; eqs. 36-47).

The whole descent is one NLP, solved first on a coarse mesh and then on finer ones
(default 20 -> 100 -> 200 -> 300 -> 400 nodes of degree-4 LGR intervals), each solution
interpolated as the next initial guess. A final dense check (10 points per node interval)
finds where the path cuts terrain or leaves the envelope between nodes; those intervals are
split and the problem solved again (low node counts cut kilometres into 2 km-wide hills). NLPs are built once per
mesh and reused.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.collocation import Mesh
from planner.guess import initial_guess
from planner.ocp import OCP, Problem, Runway, Solution, State


class NoSafeTrajectory(RuntimeError):
    """The planner found no trajectory satisfying the envelope and terrain constraints."""


def bare_reason(exc) -> str:
    """An exception's message without the "no safe trajectory:" prefixes it may carry."""
    msg = str(exc) or type(exc).__name__
    while msg.startswith("no safe trajectory: "):
        msg = msg[len("no safe trajectory: "):]
    return msg


@dataclass(frozen=True)
class Step:
    nodes: int
    solve_s: float
    build_s: float
    iterations: int
    status: str
    cost: float


def clearance_margin(problem: Problem, X: np.ndarray) -> np.ndarray:
    """Height above terrain minus the required clearance [m] at states X (m, 4)."""
    ter, cl = problem.terrain, problem.clearance
    return X[:, 2] - ter.elevation(X[:, 0], X[:, 1]) - cl.required(X[:, 0], X[:, 1])


class OnePiece:
    """Mesh-continuation solver for one problem; OCPs cached per mesh."""

    def __init__(self, problem: Problem, degree: int = 4, flown: bool = False, max_wall_s: float | None = None):
        """``max_wall_s``: each mesh solve's budget (default :data:`planner.ocp.WALL_S` of the role:
        ``guide`` when ``flown``, else ``one-piece``)."""
        self.problem, self.degree, self.flown, self.max_wall_s = problem, degree, flown, max_wall_s
        self._ocps: dict = {}

    def ocp(self, mesh: Mesh) -> tuple[OCP, float]:
        if mesh not in self._ocps:
            t = time.perf_counter()
            self._ocps[mesh] = (OCP(self.problem, mesh, flown=self.flown, max_wall_s=self.max_wall_s),
                                time.perf_counter() - t)
            return self._ocps[mesh]
        return self._ocps[mesh][0], 0.0

    def mesh(self, nodes: int) -> Mesh:
        return Mesh.uniform(max(1, nodes // self.degree), self.degree)

    def turn(self, h: float) -> tuple[float, float]:
        """(sign, turn rate [rad/s]) of the envelope's centre at ``h`` on a shallow descent: the way
        and how tightly the impaired aircraft turns best."""
        psidot = float(self.problem.envelope.center(h, -0.05)[1])
        return (np.sign(psidot) or 1.0), abs(psidot)

    def first_guess(self, start: State, runway: Runway, V0: float, turn_sign: float | None = None,
                    spiral: bool = False):
        """One descent loop turning the envelope's way (or ``turn_sign``); ``spiral``: loops at the
        radius V0 / psidot of the envelope's centre (planner.guess)."""
        sign, rate = self.turn(start.h)
        radius = V0 / max(rate, np.deg2rad(1.0)) if spiral else None
        return initial_guess(self.problem.terrain, self.problem.clearance, start, runway, V0,
                             turn_sign=sign if turn_sign is None else turn_sign, loop_radius=radius)

    def _guess_on(self, mesh: Mesh, src) -> tuple[np.ndarray, np.ndarray, float]:
        if isinstance(src, Solution):
            tf = src.tf
            ts = (mesh.tau_states + 1) * tf / 2
            return src.states_at(ts), src.controls_at(ts[:-1]), tf
        t, X, U, tf = src
        ts = (mesh.tau_states + 1) * tf / 2
        Xg = np.column_stack([np.interp(ts, t, X[:, i]) for i in range(4)])
        Ug = np.column_stack([np.interp(ts[:-1], t, U[:, i]) for i in range(3)])
        return Xg, Ug, tf

    def solve_mesh(self, mesh: Mesh, start: State, runway: Runway, src) -> tuple[Solution, Step]:
        ocp, build_s = self.ocp(mesh)
        lbx, ubx = ocp.bounds(start, runway)
        sol = ocp.solve(lbx, ubx, self._guess_on(mesh, src), heading=runway.heading)
        return sol, Step(mesh.n_nodes, sol.solve_s, build_s, sol.iterations, sol.status, sol.cost)

    def solve(self, start: State, runway: Runway, V0: float = 60.0, schedule=(20, 100, 200, 300, 400),
              refine_rounds: int = 3, guess=None) -> tuple[Solution, list[Step]]:
        src = guess if guess is not None else self.first_guess(start, runway, V0)
        steps: list[Step] = []
        sol = None
        for nodes in schedule:
            sol, st = self.solve_mesh(self.mesh(nodes), start, runway,
                                      src if sol is None or sol.timed_out_failed else sol)
            steps.append(st)
        sol = self.refine(sol, start, runway, refine_rounds, steps)
        if not sol.success or self.cutting_intervals(sol).size:
            raise NoSafeTrajectory(f"no safe trajectory: IPOPT ended with '{sol.status}' on {sol.mesh.n_nodes} nodes"
                                   + (" and the path still cuts the terrain" if self.cutting_intervals(sol).size else ""))
        return sol, steps

    def refine(self, sol: Solution, start: State, runway: Runway, rounds: int = 3, steps: list | None = None,
               envelope: bool = True) -> Solution:
        """Split the mesh intervals whose dense path cuts the terrain (or, with ``envelope``, leaves
        the envelope) and solve again, up to ``rounds`` times (the last successful solution is kept)."""
        for _ in range(rounds):
            bad = self.bad_intervals(sol) if envelope else self.cutting_intervals(sol)
            if not bad.size:
                break
            breaks = list(sol.mesh.breaks)
            new = sorted(set(breaks) | {0.5 * (breaks[i] + breaks[i + 1]) for i in bad})
            mesh = Mesh(tuple(new), (self.degree,) * (len(new) - 1))
            nxt, st = self.solve_mesh(mesh, start, runway, sol)
            if steps is not None:
                steps.append(st)
            if not nxt.success and sol.success:
                break
            sol = nxt
        return sol

    def bad_intervals(self, sol: Solution, per_interval: int = 10) -> np.ndarray:
        """Mesh intervals whose dense path cuts the terrain or leaves the estimated envelope."""
        t, X, U = sol.dense(per_interval)
        env = self.problem.envelope.envelope
        out = ~env.contains(np.clip(X[:, 2], env.h[0], env.h[-1]), U[:, 0], U[:, 1], U[:, 2])
        leaving = np.unique(sol.mesh.interval_of(sol.tau_of(t[out]))) if out.any() else np.array([], int)
        return np.union1d(self.cutting_intervals(sol, per_interval), leaving).astype(int)

    def cutting_intervals(self, sol: Solution, per_interval: int = 10, tol: float = 1.0) -> np.ndarray:
        """Mesh intervals where the dense path violates the clearance by more than tol [m]."""
        t, X, _ = sol.dense(per_interval)
        bad = clearance_margin(self.problem, X) < -tol
        if not bad.any():
            return np.array([], int)
        return np.unique(sol.mesh.interval_of(sol.tau_of(t[bad])))
