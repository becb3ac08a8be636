"""The one-piece plan side by side with YAPSS (issue 12), in one process.

    python benchmarks/bench_yapss.py [--scenario scenarios/paper.toml] [--cold]

YAPSS (Steven R. Hall's Python port of GPOPS-II's LGR method; the optional ``yapss`` extra of
``pyproject.toml``) transcribes the same optimal control problem, and IPOPT (CasADi's, the same
library) solves both. The same problem, by construction:

- the same per-node rows: the envelope, the stall margin and the terrain clearance are the very
  SX Functions the project's NLP is built from (:func:`planner.ocp.node_rows`), called inside
  YAPSS's traced callback; eqs. 27-30 through :func:`planner.ocp.dynamics`, the cost
  int u^T R u dt through the problem's weights;
- the same bounds (:meth:`planner.ocp.OCP.bounds`' values), the same meshes (degree-4 LGR
  intervals on the same breaks), the same first guess, and the same continuation: YAPSS's
  solves are driven by the project's own one-piece algorithm (:class:`planner.onepiece.OnePiece`:
  20 -> 400 nodes, each solution interpolated into the next mesh's guess, then the dense-check
  refinement), with YAPSS's NLP in place of the project's on every mesh;
- the same IPOPT options (tolerances, barrier strategy, MUMPS, the one-piece role's slow
  regularisation decay, and its deadline: YAPSS's solves get the role's wall-clock seconds, and a
  solve stopped by them does not seed the next mesh, the project's rule for a solve stopped without a
  usable iterate); the scalings differ, as they do in use: the project's NLP is scaled
  by its own variable scales and IPOPT's gradient-based row scaling, YAPSS's by its user
  scaling, given the project's variable and defect scales.

Each side is timed from the failure's envelope (built once, before either, and printed apart)
to its plan: the project's NLP builds and solves, YAPSS's problem set-up, derivative tracing
and solves. The ratio is printed three ways: without the envelope's time (the two
transcriptions and solvers alone), with it charged to both (each needs it), and charged to the
project only (the strictest reading of issue 12's "from the failure" against "YAPSS's build +
solve"). ``--cold`` adds both solved once on the finest uniform mesh from the first guess,
without the continuation (minutes). The last line is
``project_s= yapss_s= envelope_s= ratio= ratio_envelope_both= ratio_envelope_project= project_cost=
yapss_cost=``; issue 12's target is a ratio <= 0.5.

Only a still-air problem is transcribed (the wind's drift is a function of altitude the YAPSS
callback would need written again); a windy scenario is refused with that reason.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import tempfile
import time

import numpy as np

from envelope.estimator import Estimator, shipped_path
from planner.continuation import MeshSolver, Step
from planner.ocp import (IPOPT, IPOPT_RETRY, SCALE_T, SCALE_U, SCALE_X, TF_MAX_S, Problem, Runway, Solution, State,
                         box_bounds, dynamics, final_heading, node_rows, running_cost)
from planner.onepiece import OnePiece
from planner.plan import envelope_for, planning_estimator, prebuild, problem_for
from planner.refusal import NoSafeTrajectory
from planner.roles import ONE_PIECE, Role
from planner.scenario import Scenario

NOT_OPTIONS = ("ipopt.print_level", "ipopt.sb", "ipopt.linear_solver")   # set by hand below, or YAPSS's own
# YAPSS's user scaling: "project": the project's variable scales (planner.ocp.SCALE_X, SCALE_U, SCALE_T),
# each state's defect by its state's scale (the project's defect rows); "rates": the defects by the
# state's scale per time scale; "none": YAPSS's default, no scaling. Measured on paper.toml:
# 18.1, 37.6 and 38.7 s (project/YAPSS 0.48, 0.25, 0.24), so "project", YAPSS's best, is the default
SCALINGS = ("project", "rates", "none")
DEADLINE_CODES = (-4, -5)      # IPOPT's Maximum_CpuTime_Exceeded, Maximum_WallTime_Exceeded
ITERATIONS = re.compile(r"Number of Iterations\.*:\s*(\d+)")


def _ipopt_options(role: Role) -> dict:
    """The project's IPOPT options for ``role`` as YAPSS takes them (no ``ipopt.`` prefix)."""
    opts = {**IPOPT, **(IPOPT_RETRY if role.slow_decay else {}), "ipopt.max_wall_time": float(role.max_wall_s)}
    return {k.removeprefix("ipopt."): v for k, v in opts.items() if k.startswith("ipopt.") and k not in NOT_OPTIONS}


class YapssMeshSolver(MeshSolver):
    """:class:`planner.continuation.MeshSolver` with YAPSS's NLP on every mesh: the same guesses,
    continuation and refinement, another transcription."""

    def __init__(self, problem: Problem, role: Role, degree: int, scaling: str = "project"):
        """``scaling`` (:data:`SCALINGS`): YAPSS's user scaling."""
        super().__init__(problem, role, degree)
        self.scaling = scaling
        if problem.wind is not None and not problem.wind.calm:
            raise SystemExit("bench_yapss: the scenario has wind; only still air is transcribed for YAPSS "
                             "(see the module docstring)")
        if role.flown:
            raise SystemExit("bench_yapss: only the reference one-piece role (no transition rows) is transcribed")
        self.rows = node_rows(problem, role)
        self.options = _ipopt_options(role)
        self.wall_s = 0.0            # every YAPSS set-up and solve, as timed around Problem.solve
        self.ipopt_s = 0.0           # of which in IPOPT (its solve call: iterations and function evaluations)

    def _continuous(self, arg) -> None:
        """YAPSS's traced callback ("auto" derivatives): eqs. 27-30, the integrand and the path rows."""
        from yapss.math.wrapper import SXW, sx_array
        x, y, h, psi = arg.phase[0].state
        V, g, r = arg.phase[0].control
        arg.phase[0].dynamics[:] = dynamics([x, y, h, psi], [V, g, r])
        R = self.problem.weights.array()
        arg.phase[0].integrand[:] = (R[0] * V**2 + R[1] * g**2 + R[2] * r**2,)
        sx = [a[0]._value for a in (x, y, h, psi, V, g, r)]          # the SX symbols YAPSS traces with
        out = [self.rows.envelope(sx[2], sx[4], sx[5], sx[6])]
        if self.rows.stall_margin is not None:
            out.append(self.rows.stall_margin(sx[2], sx[4], sx[6], self.problem.speed_floor.eas))
        out.append(self.rows.clearance(sx[0], sx[1], sx[2]))
        arg.phase[0].path[:] = tuple(sx_array([SXW(e[i])]) for e in out for i in range(e.numel()))

    @property
    def n_path(self) -> int:
        r = self.rows
        return (r.envelope.numel_out(0) + (r.stall_margin.numel_out(0) if r.stall_margin is not None else 0)
                + r.clearance.numel_out(0))

    def yapss_problem(self, mesh, start: State, runway: Runway, guess):
        """The YAPSS problem of one mesh, with the project's bounds and guess."""
        import yapss
        prob = self.problem
        ocp = yapss.Problem(name="mfeplan one-piece", nx=[4], nu=[3], nq=[1], nh=[self.n_path])
        ocp.functions.objective = lambda arg: setattr(arg, "objective", arg.phase[0].integral[0])
        ocp.functions.continuous = self._continuous
        b = ocp.bounds.phase[0]
        b.initial_time.lower = b.initial_time.upper = 0.0
        b.final_time.lower, b.final_time.upper = 1.0, TF_MAX_S
        (b.state.lower[:], b.state.upper[:]), (b.control.lower[:], b.control.upper[:]) = box_bounds(prob)
        b.initial_state.lower[:] = b.initial_state.upper[:] = start.array()
        X0, U0, tf0 = guess
        end = [runway.x, runway.y, runway.h]
        b.final_state.lower[:3] = b.final_state.upper[:3] = end
        if runway.heading is not None:
            b.final_state.lower[3] = b.final_state.upper[3] = final_heading(runway.heading, X0[-1, 3])
        b.path.lower[:] = 0.0
        s = ocp.scale.phase[0]
        if self.scaling != "none":
            s.state[:] = SCALE_X
            s.dynamics[:] = SCALE_X if self.scaling == "project" else SCALE_X / SCALE_T
            s.control[:] = SCALE_U
            s.time = SCALE_T
        ocp.mesh.phase[0].collocation_points = list(mesh.degrees)
        ocp.mesh.phase[0].fraction = list(np.diff(mesh.breaks) / 2)
        ts = (mesh.tau_states + 1) * tf0 / 2                 # the guess at the mesh's own points: exact
        gp = ocp.guess.phase[0]
        gp.time = ts
        gp.state = X0.T
        gp.control = np.vstack([U0, U0[-1:]]).T
        gp.integral = (running_cost(prob, Solution(mesh, 0.0, tf0, X0, U0, 0.0, False, "", 0, 0.0)),)
        ocp.spectral_method = "lgr"
        ocp.derivatives.method = "auto"
        ocp.derivatives.order = "second"
        for k, v in self.options.items():
            setattr(ocp.ipopt_options, k, v)
        ocp.ipopt_options.print_level = 0
        ocp.ipopt_options.linear_solver = "mumps"
        return ocp

    @contextlib.contextmanager
    def _timing_ipopt(self):
        """Time YAPSS's IPOPT call apart from its set-up (its internal ``_solve_ipopt_problem``;
        where a YAPSS version has none, only the totals are reported)."""
        from yapss._private import solver
        inner = getattr(solver, "_solve_ipopt_problem", None)
        if inner is None:
            yield
            return

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return inner(*a, **k)
            finally:
                self.ipopt_s += time.perf_counter() - t

        solver._solve_ipopt_problem = timed
        try:
            yield
        finally:
            solver._solve_ipopt_problem = inner

    def solve_mesh(self, mesh, start: State, runway: Runway, src, retry: bool = True) -> tuple[Solution, Step]:
        guess = self.guess_on(mesh, src)
        with tempfile.TemporaryDirectory() as tmp:
            log = os.path.join(tmp, "ipopt.out")
            t = time.perf_counter()
            ocp = self.yapss_problem(mesh, start, runway, guess)
            ocp.ipopt_options.output_file = log
            ocp.ipopt_options.file_print_level = 3
            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null), self._timing_ipopt():
                res = ocp.solve()
            wall = time.perf_counter() - t
            m = ITERATIONS.search(open(log).read())
        self.wall_s += wall
        ph = res.phase[0]
        X, U = np.asarray(ph.state).T, np.asarray(ph.control).T
        status = str(res.nlp_info.ipopt_status_message)
        ok = res.nlp_info.ipopt_status in (0, 1)
        if res.nlp_info.ipopt_status in DEADLINE_CODES:
            # the project's rule for a solve stopped by its deadline without a usable iterate
            # (Solution.timed_out_failed): it does not seed the next mesh; YAPSS's iterate is not checked
            status = f"deadline of {self.options['max_wall_time']:g} s (YAPSS: {status})"
        sol = Solution(mesh, 0.0, float(ph.final_time), X, U, float(res.objective), ok, status,
                       int(m.group(1)) if m else -1, wall)
        return sol, Step(mesh.n_nodes, wall, 0.0, sol.iterations, status, sol.cost)


def _cold(problem: Problem, sc: Scenario, meshes: MeshSolver):
    """(seconds, iterations, cost, status) of one solve on the finest uniform mesh from the first guess."""
    from planner.guess import first_guess
    mesh = meshes.mesh(sc.options.continuation[-1])
    t = time.perf_counter()
    sol, st = meshes.solve_mesh(mesh, sc.start, sc.runway, first_guess(problem, sc.start, sc.runway, sc.V0), retry=False)
    return time.perf_counter() - t, sol.iterations, sol.cost, sol.status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--cold", action="store_true", help="also both solved once on the finest mesh, no continuation")
    ap.add_argument("--yapss-scaling", choices=SCALINGS, default="project", help="YAPSS's user scaling (SCALINGS)")
    ap.add_argument("--prebuilt", action="store_true", help="the project's NLPs built before the failure, on another "
                    "failure's envelope (planner.plan.prebuild), as the main job flies: its time from the failure")
    args = ap.parse_args(argv)
    try:
        import yapss
    except ImportError:
        print("bench_yapss: YAPSS is not installed: pip install --no-deps 'yapss==0.2.3' "
              "(it pins casadi <= 3.7.2; with --no-deps it runs on the project's casadi)", file=sys.stderr)
        return 2
    sc = Scenario.load(args.scenario)
    est = planning_estimator(sc, Estimator.load(shipped_path(sc.options.control_reserve, sc.failure_kind)))
    t = time.perf_counter()
    env = envelope_for(sc, est)
    problem, _, _ = problem_for(sc, est, env)
    envelope_s = time.perf_counter() - t
    print(f"{sc.name}: the failure's planning envelope and problem, shared by both: {envelope_s:.2f} s")
    if args.prebuilt:
        pre = prebuild(sc, est, None, "one-piece", ONE_PIECE)
        print(f"project: {pre.nlps} NLPs built before the failure in {pre.seconds:.2f} s (not timed)")
    results = {}
    for name in ("project", "yapss"):
        op = OnePiece(problem, sc.options)
        if name == "yapss":
            op.meshes = YapssMeshSolver(problem, op.role, sc.options.degree, args.yapss_scaling)
        t = time.perf_counter()
        try:
            sol, steps = op.solve(sc.start, sc.runway, sc.V0)
        except NoSafeTrajectory as exc:
            print(f"{name}: refused after {time.perf_counter() - t:.1f} s: {exc}")
            return 1
        total = time.perf_counter() - t
        results[name] = (total, sol)
        print(f"{name}: {total:.2f} s to the plan on {sol.mesh.n_nodes} nodes, cost {sol.cost:.6f}; per mesh "
              + ", ".join(f"{s.nodes}: {s.iterations} it {s.solve_s + s.build_s:.2f} s" for s in steps)
              + (f" (NLP builds {sum(s.build_s for s in steps):.2f} s)" if name == "project" else
                 f" (each a YAPSS set-up, tracing and solve; in IPOPT {op.meshes.ipopt_s:.2f} s, set-up "
                 f"{op.meshes.wall_s - op.meshes.ipopt_s:.2f} s)"))
    (tp, sp), (ty, sy) = results["project"], results["yapss"]
    same = sp.mesh == sy.mesh
    dx = float(np.max(np.abs(sp.X - sy.X)[:, :3])) if same else float("nan")
    print(f"the two plans: costs differ by {abs(sp.cost - sy.cost) / abs(sy.cost):.1e} (relative), "
          f"final times {sp.tf:.2f} and {sy.tf:.2f} s, " + (f"positions by at most {dx:.2f} m" if same else
                                                           "on different refined meshes"))
    if args.cold:
        for name, ms in (("project", MeshSolver(problem, ONE_PIECE, sc.options.degree)),
                         ("yapss", YapssMeshSolver(problem, ONE_PIECE, sc.options.degree, args.yapss_scaling))):
            s, it, cost, status = _cold(problem, sc, ms)
            print(f"cold, {name}: {s:.2f} s, {it} iterations, cost {cost:.6f}, {status}")
    ratio, both, strict = tp / ty, (tp + envelope_s) / (ty + envelope_s), (tp + envelope_s) / ty
    print(f"project / YAPSS: {ratio:.3f} (issue 12 target <= 0.5); with the envelope's {envelope_s:.2f} s charged to "
          f"both {both:.3f}, to the project only {strict:.3f}")
    print(f"project_s={tp:.3f} yapss_s={ty:.3f} envelope_s={envelope_s:.3f} ratio={ratio:.3f} "
          f"ratio_envelope_both={both:.3f} ratio_envelope_project={strict:.3f} "
          f"project_cost={sp.cost:.6f} yapss_cost={sy.cost:.6f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
