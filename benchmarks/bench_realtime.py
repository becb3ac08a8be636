"""Real time, as ratios of this machine's speed (issue 12), in one process.

    python benchmarks/bench_realtime.py [--scenario scenarios/paper.toml]

``calib_s`` is the solve time of a fixed reference NLP, defined here and never to be changed,
so that every figure reads as a ratio on any machine: the kinematic descent of paper eqs.
27-30 on 100 degree-4 LGR intervals (400 nodes) over three fixed Gaussian peaks, with box
bounds on V, gamma and psidot (no envelope), cost int u^T R u dt, free final time, from a fixed
descending-helix guess, IPOPT with MUMPS at its defaults (print level 0 only). Its build is
not timed; its solve is (the median of ``--calib-runs``). It writes eqs. 27-30 and the cost out
again on purpose rather than through ``planner.ocp``: a yardstick must not move when the planner
it measures changes.

Then, on the scenario, from the failure (its degree known), twice in the same process: first
with every NLP built after the failure, its build part of the time; then with the NLPs built
before it (:func:`planner.plan.prebuild`, on another failure's envelope: the estimator's middle
trained degree), as the main job flies by default. The NLPs the second run still builds after the
failure (refinement meshes) are counted and their builds are in its time. The last line is the
second run's:

- ``first_command_ms``: what the flight does first (planner.inflight.first_command): the
  envelope estimate at the start's altitude and the hold manoeuvre, terrain-clear and trimmed by
  the planning trimmer (built, as the main job builds it, before the failure);
- ``first_segment_s``: from the failure to the first flyable segment: the planning envelope
  (the polar-spline constraint with its bulge correction), the segment NLPs, the guide and the
  first segment (its share of NLP builds is printed too). The problem is the one the flight plans
  (planner.plan.problem_for with the planning trimmer): the stall margin's rows, the transition
  limits of the authority left and every flown piece re-trimmed (until the sixteenth stop the
  benchmark planned without them, an easier problem than the flight's);
- ``one_piece_s``: the one-piece plan, continuation 20 -> 400 nodes (builds included, and
  printed apart; ``nan`` where it is refused, with the reason): the reference optimum, planned
  as the paper's, without the planning trimmer's rows and checks;
- ``segment_median_ms`` / ``segment_max_ms``: every later segment (the last, the approach,
  includes its NLP's build).

The ratios to calib_s (the second run's) are printed against issue 12's targets; the last line is:
first_command_ms= first_segment_s= one_piece_s= segment_median_ms= segment_max_ms= calib_s=
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from envelope.estimator import Estimator, shipped_path
from planner.collocation import Mesh
from envelope.trim import Trimmer
from models.aircraft import load as load_aircraft
from planner.inflight import first_command, first_plan_lead_s
from planner.onepiece import OnePiece
from planner.piecewise import Piecewise
from planner.refusal import NoSafeTrajectory
from planner.ocp import builds_so_far, clear_built
from planner.plan import envelope_for, planning_estimator, prebuild, problem_for
from planner.roles import ONE_PIECE
from planner.scenario import Scenario

# --- the reference NLP: fixed forever (changing it breaks every recorded ratio)
CALIB_PEAKS = ((12_000.0, 4_000.0, 2_500.0, 3_000.0, 3_000.0),      # x, y, height, sx, sy [m]
               (6_000.0, -6_000.0, 2_000.0, 2_500.0, 2_000.0),
               (18_000.0, -3_000.0, 3_000.0, 2_000.0, 2_500.0))
CALIB_START = (25_000.0, 0.0, 5_000.0, np.pi)                       # x, y, h [m], psi [rad]
CALIB_CLEARANCE_M = 300.0
CALIB_BOUNDS = ((40.0, 90.0), (-5 * np.pi / 180, 5 * np.pi / 180), (-3 * np.pi / 180, 3 * np.pi / 180))
CALIB_R = (1 / 100.0**2, 1 / (20 * np.pi / 180) ** 2, 1 / (20 * np.pi / 180) ** 2)


def calibration_nlp():
    """(solver, x0, lbx, ubx, lbg, ubg) of the reference NLP (see the module docstring)."""
    mesh = Mesh.uniform(100, 4)
    n = mesh.n_nodes
    X = ca.SX.sym("X", 4, n + 1)
    U = ca.SX.sym("U", 3, n)
    tf = ca.SX.sym("tf")
    V, g, r = U[0, :], U[1, :], U[2, :]
    f = ca.vertcat(V * ca.cos(g) * ca.cos(X[3, :-1]), V * ca.cos(g) * ca.sin(X[3, :-1]), V * ca.sin(g), r)
    scale = ca.DM([1e4, 1e4, 1e3, 1.0])
    defect = (ca.DM(mesh.D) @ X.T - tf / 2 * f.T) @ ca.diag(1 / scale)
    rows = []
    for k in range(1, n):
        for x, y, a, sx, sy in CALIB_PEAKS:
            z = a * ca.exp(-((X[0, k] - x) / sx) ** 2 - ((X[1, k] - y) / sy) ** 2)
            rows.append((X[2, k] - z - CALIB_CLEARANCE_M) / 100.0)
    J = tf / 2 * ca.dot(ca.DM(mesh.weights), (sum(CALIB_R[j] * U[j, :] ** 2 for j in range(3))).T)
    g_all = ca.vertcat(ca.vec(defect), *rows)
    solver = ca.nlpsol("calib", "ipopt", {"x": ca.vertcat(ca.vec(X), ca.vec(U), tf), "f": J, "g": g_all},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    # the helix guess: two descending turns of radius 4 km about the start's south, then straight in
    ts = (mesh.tau_states + 1) / 2
    turns, radius, t_f = 2.0, 4_000.0, 1_250.0
    ang = CALIB_START[3] - np.pi / 2 + 2 * np.pi * turns * np.minimum(ts / 0.7, 1.0)
    cx, cy = CALIB_START[0], CALIB_START[1] - radius
    xg = np.where(ts < 0.7, cx + radius * np.cos(ang), CALIB_START[0] * (1 - (ts - 0.7) / 0.3))
    yg = np.where(ts < 0.7, cy + radius * np.sin(ang), 0.0)
    hg = CALIB_START[2] * (1 - ts)
    psig = np.unwrap(np.r_[CALIB_START[3], np.arctan2(np.diff(yg), np.diff(xg))])
    Xg = np.vstack([xg, yg, hg, psig])
    Ug = np.vstack([np.full(n, 60.0), np.full(n, -2 * np.pi / 180), np.gradient(psig, ts * t_f)[:-1]])
    x0 = np.concatenate([Xg.ravel(order="F"), Ug.ravel(order="F"), [t_f]])
    lbx = np.full(x0.size, -np.inf)
    ubx = np.full(x0.size, np.inf)
    nx = 4 * (n + 1)
    lbx[:4] = ubx[:4] = CALIB_START
    lbx[nx - 4:nx - 1] = ubx[nx - 4:nx - 1] = 0.0                    # the runway: x = y = h = 0
    for j, (lo, hi) in enumerate(CALIB_BOUNDS):
        lbx[nx + j:nx + 3 * n:3], ubx[nx + j:nx + 3 * n:3] = lo, hi
    lbx[-1], ubx[-1] = 100.0, 1e5
    ng = g_all.shape[0]
    lbg = np.r_[np.zeros(4 * n), np.zeros(ng - 4 * n)]
    ubg = np.r_[np.zeros(4 * n), np.full(ng - 4 * n, np.inf)]
    return solver, np.clip(x0, lbx, ubx), lbx, ubx, lbg, ubg


def calibrate(runs: int = 3) -> tuple[float, str, int]:
    """(median solve time [s], IPOPT status, iterations) of the reference NLP."""
    solver, x0, lbx, ubx, lbg, ubg = calibration_nlp()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        times.append(time.perf_counter() - t)
    st = solver.stats()
    return float(np.median(times)), str(st["return_status"]), int(st["iter_count"])


@dataclass(frozen=True)
class Figures:
    """One run from the failure: its times [s] and how many NLPs it built."""

    first_command_s: float
    first_segment_s: float
    first_build_s: float
    later: np.ndarray
    segments: int
    slowest: str
    one_piece_s: float
    one_piece: str
    nlps_built: int

    def report(self) -> None:
        print(f"  piecewise: {self.segments} segments; first segment {self.first_segment_s:.2f} s after the failure "
              f"(NLP builds {self.first_build_s:.2f} s of it); "
              f"later segments median {1e3 * np.median(self.later):.0f} ms, "
              f"max {1e3 * self.later.max():.0f} ms ({self.slowest})")
        print(f"  one-piece: {self.one_piece}")
        print(f"  NLPs built after the failure: {self.nlps_built}")


def from_the_failure(sc: Scenario, est: Estimator, trimmer: Trimmer) -> Figures:
    """The first command, the piecewise plan and the one-piece plan from the failure, timed."""
    n_built = builds_so_far()
    t_fail = time.perf_counter()
    hold = first_command(sc, est, trimmer, first_plan_lead_s(sc)[1])
    first_command_s = time.perf_counter() - t_fail
    env = envelope_for(sc, est)                  # every slice: the first plan's, as in the flight
    # -- the first segment, from the start, beginning near the hold manoeuvre
    problem, env, _ = problem_for(sc, est, env, trimmer)    # the flight's own problem (see the docstring)
    pw = Piecewise(problem, sc.options)
    gen = pw.stream(sc.start, sc.runway, hold.V, u0=hold.u)
    first = next(gen)
    first_segment_s = time.perf_counter() - t_fail
    first_build_s = pw.build_s + pw.guide.meshes.build_s
    segs = [first] + list(gen)
    later = np.array([s.plan_s for s in segs[1:]]) if len(segs) > 1 else np.array([np.nan])
    slow = segs[1 + int(np.nanargmax(later))] if len(segs) > 1 else first
    slowest = (f"segment {slow.index}{', the approach' if slow.final else ''}, {slow.solution.mesh.n_nodes} nodes, "
               f"{slow.solution.iterations} iterations in its last solve")
    # -- the one-piece plan
    t = time.perf_counter()
    problem1, _, _ = problem_for(sc, est, env)
    op = OnePiece(problem1, sc.options)
    try:
        sol, steps = op.solve(sc.start, sc.runway, sc.V0)
        one_piece_s = time.perf_counter() - t
        one = (f"{sol.mesh.n_nodes} nodes, {one_piece_s:.2f} s (NLP builds {sum(s.build_s for s in steps):.2f} s, "
               f"solves {sum(s.solve_s for s in steps):.2f} s), cost {sol.cost:.2f}")
    except NoSafeTrajectory as exc:           # reported, not hidden: its time is no plan's
        one_piece_s = float("nan")
        one = f"refused after {time.perf_counter() - t:.1f} s: {exc}"
    return Figures(first_command_s, first_segment_s, first_build_s, later, len(segs), slowest, one_piece_s, one,
                   builds_so_far() - n_built)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--calib-runs", type=int, default=1)
    args = ap.parse_args(argv)
    calib_s, calib_status, calib_iter = calibrate(args.calib_runs)
    print(f"calibration NLP (400 nodes, no envelope): {calib_s:.3f} s, {calib_status}, {calib_iter} iterations")
    if calib_status != "Solve_Succeeded":
        print("the reference NLP did not converge: its time is no calibration")
        return 1

    sc = Scenario.load(args.scenario)
    est = planning_estimator(sc, Estimator.load(shipped_path(sc.options.control_reserve, sc.failure_kind)))
    aircraft = load_aircraft(sc.aircraft)
    trimmer = Trimmer(aircraft, sc.failure(planned=True), jit=False)
    clear_built()
    after = from_the_failure(sc, est, trimmer)
    print("every NLP built after the failure:")
    after.report()
    clear_built()
    pre = prebuild(sc, est, Trimmer(aircraft, "none", jit=False))
    pre_one = prebuild(sc, est, None, "one-piece", ONE_PIECE)      # the reference plan's, as timed here
    print(f"built before the failure (planner.plan.prebuild, on the {pre.degree_deg:g} deg envelope): "
          f"{pre.nlps} NLPs in {pre.seconds:.2f} s for the piecewise plan, {pre_one.nlps} in {pre_one.seconds:.2f} s "
          "for the one-piece plan")
    before = from_the_failure(sc, est, trimmer)
    print("NLPs built before the failure:")
    before.report()
    figures = {"first_command_ms": 1e3 * before.first_command_s, "first_segment_s": before.first_segment_s,
               "one_piece_s": before.one_piece_s, "segment_median_ms": 1e3 * float(np.median(before.later)),
               "segment_max_ms": 1e3 * float(before.later.max()), "calib_s": calib_s}
    targets = {"first_segment_s": 0.2, "one_piece_s": 2.0, "segment_median_ms": 0.01, "segment_max_ms": 0.05}
    for k, target in targets.items():
        v = figures[k] / (1e3 if k.endswith("_ms") else 1.0) / calib_s
        print(f"  {k:<18} {v:8.3f} x calib_s   (issue 12 target <= {target:g})")
    print(" ".join(f"{k}={v:.3f}" for k, v in figures.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
