"""The guide: a coarse whole-path plan from the segment's start to the runway (role ``GUIDE``).

The one-piece problem on a coarse mesh with the flown-plan settings (transition limits, the
segment clearance buffer): a fraction of a second. The real-time segments
(:mod:`planner.segments`) follow it; it is their cost-to-go. Its guesses are tried in order
(:meth:`Guide.guesses`) until one solves, every solve within the guide's deadline; it is then
refined where its path cuts terrain between nodes.
"""
from __future__ import annotations

import numpy as np

from planner.continuation import MeshSolver
from planner.guess import MIN_TURN_RATE, envelope_turn, first_guess, other_way_rate
from planner.ocp import Problem, Runway, Solution, State
from planner.refusal import NoSafeTrajectory, envelope_at
from planner.roles import GUIDE, Role

NODES = 20              # the guide's mesh: a few seconds of IPOPT at most, and a loop resolved
REFINE_ROUNDS = 3       # splits of the intervals that cut terrain (a coarse guide cuts kilometres into hills)
GUESS_DESCENT = np.deg2rad(3.5)   # the descent angle by which the spiral's number of loops is estimated
SPIRAL_NODES_PER_LOOP = 8         # a spiral's mesh resolves each loop with this many nodes ...
SPIRAL_MAX_NODES = 160            # ... up to this many in all (a solve within the guide's deadline)


class Guide:
    """The guide's NLPs (cached per mesh) and its guesses, for one problem."""

    def __init__(self, problem: Problem, degree: int, nodes: int = NODES, refine_rounds: int = REFINE_ROUNDS,
                 role: Role = GUIDE):
        self.problem, self.nodes, self.refine_rounds = problem, nodes, refine_rounds
        self.meshes = MeshSolver(problem, role, degree)

    def guesses(self, start: State, runway: Runway, V0: float):
        """The guide's guesses, in order, as (name, nodes, make): one loop turning the envelope's
        way; a spiral at the envelope's turn radius (an aircraft that turns one way only, tightly,
        loses its height where it is); one loop the other way. An envelope that turns the other way
        slower than :data:`planner.guess.MIN_TURN_RATE` at ``start.h`` (a one-way-turning aircraft)
        tries first the spiral with the route flown turning its way only
        (:func:`planner.guess.one_way_path`), on a mesh that resolves all its turning."""
        p = self.problem
        sign, rate = envelope_turn(p, start.h)
        loops = max(1.0, (start.h - runway.h) / np.tan(GUESS_DESCENT) / (2 * np.pi * V0 / max(rate, MIN_TURN_RATE)))
        spiral_nodes = self._spiral_nodes(loops)
        both = (("one loop turning the envelope's way", self.nodes, lambda: first_guess(p, start, runway, V0)),
                ("a spiral at the envelope's turn radius", spiral_nodes,
                 lambda: first_guess(p, start, runway, V0, spiral=True)),
                ("one loop the other way", self.nodes, lambda: first_guess(p, start, runway, V0, -sign)))
        if other_way_rate(p, start.h) >= MIN_TURN_RATE:
            return both
        one_way = first_guess(p, start, runway, V0, one_way=True)
        turns = abs(np.unwrap(one_way[1][:, 3])[-1] - one_way[1][0, 3]) / (2 * np.pi)
        return (("a spiral and a route turning the envelope's way only", self._spiral_nodes(turns),
                 lambda: one_way),) + both

    def _spiral_nodes(self, loops: float) -> int:
        """A mesh resolving ``loops`` full turns (:data:`SPIRAL_NODES_PER_LOOP` nodes each)."""
        return int(np.clip(SPIRAL_NODES_PER_LOOP * np.ceil(loops) + self.nodes, 2 * self.nodes, SPIRAL_MAX_NODES))

    def solve(self, start: State, runway: Runway, V0: float) -> Solution:
        """The whole-path guide: each guess of :meth:`guesses` in turn (the first one retried with
        IPOPT's retry options, then also on twice the nodes), every solve within its deadline;
        refused only when all fail."""
        ms = self.meshes
        tried = []
        sol = None
        for name, nodes, make in self.guesses(start, runway, V0):
            # only the first guess's first solve is retried with IPOPT's retry options: each retry
            # can cost a deadline more, and a refusal must not take twice as long (MeshSolver)
            sol, _ = ms.solve_mesh(ms.mesh(nodes), start, runway, make(), retry=not tried)
            # a guess whose solve ran away (met its hang guard, or diverged and failed again with
            # planner.ocp.RESOLVE_DIVERGED) is given up: its retry ran away too (Monte Carlo case 85:
            # 283 + 290 s), and a mesh twice as fine would cost more an iteration
            if not sol.success and not tried and not sol.ran_away:
                # a deadline-stopped iterate never seeds another solve (Solution.timed_out_failed)
                sol, _ = ms.solve_mesh(ms.mesh(2 * nodes), start, runway, make() if sol.timed_out_failed else sol,
                                       retry=False)
            if sol.success:
                break
            tried.append(f"{name} ({sol.status})")
        if not sol.success:
            raise NoSafeTrajectory("no safe trajectory: no descent to the runway within the estimated envelope and "
                                   "the terrain clearance was found from " + "; ".join(tried)
                                   + f" ({envelope_at(self.problem.envelope.envelope, start.h)})")
        # segments that follow a guide cutting a hill get cornered on the slope: split its cutting
        # intervals (the segments themselves are checked against the envelope between their nodes).
        # A failed refinement keeps the guide it refines, so it is not retried: each retry can cost a
        # deadline more (Monte Carlo case 19 of configs/montecarlo.toml spent minutes of wall time in
        # refinements and their retries in flight, and met the campaign's 900 s timeout)
        return ms.refine(sol, start, runway, self.refine_rounds, envelope=False, retry=False)
