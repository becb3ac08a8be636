"""One-piece planning with mesh continuation (paper §III; eqs. 36-47).

The whole descent is one NLP, solved first on a coarse mesh and then on finer ones
(``[planner] continuation``, default 20 -> 100 -> 200 -> 300 -> 400 nodes of degree-4 LGR
intervals), each solution interpolated as the next initial guess. A final dense check (10
points per node interval) finds where the path cuts terrain or leaves the envelope between
nodes; those intervals are split and the problem solved again (low node counts cut
kilometres into 2 km-wide hills). NLPs are built once per mesh and reused
(:class:`planner.continuation.MeshSolver`).
"""
from __future__ import annotations

from planner.continuation import MeshSolver, Step
from planner.dense import cutting_intervals
from planner.guess import first_guess
from planner.ocp import Problem, Runway, Solution, State
from planner.options import PlannerOptions
from planner.refusal import NoSafeTrajectory
from planner.roles import ONE_PIECE, Role

REFINE_ROUNDS = 3        # dense-check refinements after the finest mesh: each splits the failing intervals


class OnePiece:
    """The one-piece planner: mesh continuation for one problem, in ``role`` (:data:`ONE_PIECE`,
    the reference optimum, or :data:`planner.roles.FLOWN_ONE_PIECE`, the plan the main job flies)."""

    def __init__(self, problem: Problem, options: PlannerOptions = PlannerOptions(), role: Role = ONE_PIECE,
                 max_wall_s: float | None = None):
        self.problem, self.options, self.role = problem, options, role
        self.meshes = MeshSolver(problem, role, options.degree, max_wall_s)

    def prebuild(self) -> None:
        """Build the NLPs of the continuation's schedule before the failure (its refinements are
        built when needed): they serve any failure of the same envelope structure (planner.ocp)."""
        for nodes in self.options.continuation:
            self.meshes.ocp(self.meshes.mesh(nodes))

    def solve(self, start: State, runway: Runway, V0: float, refine_rounds: int = REFINE_ROUNDS,
              guess=None) -> tuple[Solution, list[Step]]:
        """The plan from ``start`` to the runway at about ``V0`` [m/s] (the first guess's speed),
        over the options' continuation schedule; raises :class:`NoSafeTrajectory` when the finest
        solve fails, its dense path still cuts the terrain, or (a flown plan) one of its manoeuvres
        does not trim the impaired aircraft (:mod:`planner.trimmable`)."""
        ms = self.meshes
        src = guess if guess is not None else first_guess(self.problem, start, runway, V0)
        steps: list[Step] = []
        sol = None
        for nodes in self.options.continuation:
            # a solve stopped by its deadline without a usable iterate never seeds the next (Solution.timed_out_failed)
            sol, st = ms.solve_mesh(ms.mesh(nodes), start, runway, src if sol is None or sol.timed_out_failed else sol)
            steps.append(st)
        sol = ms.refine(sol, start, runway, refine_rounds, steps)
        cuts = cutting_intervals(self.problem, sol).size
        if not sol.success or cuts:
            raise NoSafeTrajectory(f"no safe trajectory: IPOPT ended with '{sol.status}' on {sol.mesh.n_nodes} nodes"
                                   + (" and the path still cuts the terrain" if cuts else ""))
        check = self.problem.trim_check
        bad = check.untrimmed(sol) if check is not None and self.role.flown else []
        if bad:      # a flown plan commands only manoeuvres the aircraft can trim (planner.trimmable)
            raise NoSafeTrajectory(f"no safe trajectory: the one-piece plan commands {len(bad)} manoeuvre(s) the "
                                   f"impaired aircraft cannot trim (first: {bad[0].describe()}); the piecewise "
                                   "mode repairs them segment by segment")
        return sol, steps
