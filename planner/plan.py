"""Plan a scenario end to end: envelope estimate, trajectory (one piece or piecewise),
re-trim of every manoeuvre, dense verification; results as a summary and histories."""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from envelope.estimator import Estimator
from envelope.trim import Trimmer
from planner.envelope_constraint import EmptyEnvelope, EnvelopeConstraint
from planner.margins import PlanningMargins
from planner.ocp import UDOT_MAX, Problem, builds_so_far
from planner.onepiece import OnePiece
from planner.piecewise import Piecewise, concatenate
from planner.refusal import NoSafeTrajectory, bare_reason
from planner.result import NO_SAFE_TRAJECTORY, PLAN_FOUND, PlanResult, Stopwatch
from planner.retrim import retrim
from planner.scenario import Scenario
from planner.speed_floor import SpeedFloor
from planner.terrain import OutsideTerrain
from planner.transitions import rate_limits
from planner.trimmable import TrimCheck
from planner.verify import verify

PAPER_TABLE2 = {"one_piece_planning_s": 844.0, "segment_planning_s": 1.2, "retrim_s_per_manoeuvre": 0.35,
                "envelope_estimate_s": 2.2, "piecewise_cost_ratio": 1.25}


def load_estimator(sc: Scenario, path=None) -> Estimator:
    """The estimator of ``path``, or the shipped one that learned the envelope of the scenario's
    failure kind with its ``[planner] control_reserve``; checked against the scenario (:func:`check_scenario`)."""
    from envelope.estimator import load_shipped

    est = (Estimator.load(path) if path is not None
           else load_shipped(sc.options.control_reserve, sc.failure_kind, sc.aircraft))
    check_scenario(sc, est)
    return est


def check_scenario(sc: Scenario, estimator: Estimator) -> None:
    """Refuse (EstimatorError) a scenario the estimator cannot answer: another failure kind, a
    degree outside its training, a start outside its altitude or speed range, an envelope of
    another control reserve than the scenario's."""
    estimator.check_aircraft(sc.aircraft)
    estimator.check_reserve(sc.options.control_reserve)
    estimator.check_covers(sc.failure_kind, sc.failure_degree_deg)
    estimator.check_covers(sc.failure_kind, sc.planned_degree_deg)
    estimator.check_start(sc.start.h, sc.V0)


def margins_for(sc: Scenario, estimator: Estimator) -> PlanningMargins:
    """The planning margins (:mod:`planner.margins`): the estimator's own (0 for a plain one) and
    the scenario's flight margin, and the constraint's slack."""
    return PlanningMargins(estimator.margin, sc.options.flight_margin)


def planning_degrees(sc: Scenario) -> tuple[float, ...]:
    """The failure degrees a plan of ``sc`` reads the estimate at: the one it believes and, where it is
    told its estimate is uncertain, the bounds of that (:func:`envelope_for`); the degrees whose
    calibrated margin the planning estimator takes (``Estimator.conservative(at=...)``)."""
    u = sc.options.estimate_uncertainty_deg if sc.failure_kind != "damage" else 0.0
    d = sc.planned_degree_deg
    return (d - u, d, d + u) if u > 0 else (d,)


def planning_estimator(sc: Scenario, estimator: Estimator) -> Estimator:
    """The estimator a plan of ``sc`` flies: ``estimator`` eroded by its calibrated conservative margin at
    the degrees planned (:func:`planning_degrees`); what the main job, the campaign and the planner's CLI
    plan in, but for ``--plain-envelope``."""
    return estimator.conservative(at=planning_degrees(sc))


def envelope_for(sc: Scenario, estimator: Estimator, h=None, degree_deg: float | None = None):
    """The planning envelope: the estimate for the degree the planner believes (or
    ``degree_deg``), its slices eroded by the estimator's margin and the scenario's flight margin
    (:mod:`planner.margins`), and intersected with the estimate's at the bounds of its uncertainty
    (``[planner] estimate_uncertainty_deg``); on the database's grid, or at the altitudes ``h`` [m]
    only (Estimator.envelope)."""
    check_scenario(sc, estimator)
    m = margins_for(sc, estimator)
    if m.flight:
        estimator = estimator.conservative(m.boundary)
    # the planner knows the estimate, not the truth
    uncertainty = sc.options.estimate_uncertainty_deg if sc.failure_kind != "damage" else 0.0
    return estimator.envelope(sc.planned_degree_deg if degree_deg is None else degree_deg, h=h,
                              uncertainty_deg=uncertainty)


@dataclass(frozen=True)
class Prebuilt:
    """What was built before the failure (:func:`prebuild`): the seconds it took, the NLPs built,
    the failure degree whose envelope they were built on, and the envelope constraint's forms."""

    seconds: float
    nlps: int
    degree_deg: float
    forms: tuple[str, ...]

    def as_dict(self) -> dict:
        return {"seconds": self.seconds, "nlps": self.nlps, "built_on_degree_deg": self.degree_deg,
                "envelope_forms": list(self.forms)}


def prebuild(sc: Scenario, estimator: Estimator, trimmer: Trimmer | None, mode: str = "piecewise",
             role=None) -> Prebuilt:
    """Before any failure (issue 12): the NLPs the planner in ``mode`` plans on first, for every
    candidate runway of ``sc`` (:meth:`planner.piecewise.Piecewise.prebuild`; one-piece, the
    continuation's meshes, :meth:`planner.onepiece.OnePiece.prebuild`), in both forms of the
    envelope constraint (the failure's is known only at the failure), built for the world on the
    envelope of the estimator's middle trained degree (or the nearest with a manoeuvre), with
    ``trimmer``'s (the unimpaired aircraft's) transition limits and stall margin (None: the
    problem without them, as ``problem_for`` makes it). The failure's own envelope data,
    transition limits and stall margin are parameters of those NLPs (:mod:`planner.ocp`), so the
    failure's plan is solved on them; the rest are built when first needed, after the failure.
    ``role``: the one-piece plan's (default the flown one's, :data:`planner.roles.FLOWN_ONE_PIECE`)."""
    from planner.roles import FLOWN_ONE_PIECE

    t = time.perf_counter()
    degrees = np.asarray(estimator.meta["train_degrees_deg"], float)
    mid = len(degrees) // 2
    for degree in sorted(map(float, degrees), key=lambda d: abs(list(degrees).index(d) - mid)):
        try:     # each form, whatever that envelope's own: only the structure is kept, never the plans
            problem, _, _ = problem_for(sc, estimator, envelope_for(sc, estimator, degree_deg=degree), trimmer,
                                        form="polar")
            break
        except EmptyEnvelope:            # no manoeuvre at all at that degree: the next one out
            continue
    else:
        return Prebuilt(time.perf_counter() - t, 0, float("nan"), ())
    before = builds_so_far()
    for ec in (problem.envelope, replace(problem.envelope, form="band")):
        for name, _ in sc.candidates:
            p = replace(problem, envelope=ec, clearance=sc.for_runway(name).clearance)
            one_piece = mode == "one-piece"
            (OnePiece(p, sc.options, role or FLOWN_ONE_PIECE) if one_piece else Piecewise(p, sc.options)).prebuild()
    return Prebuilt(time.perf_counter() - t, builds_so_far() - before, degree, ("polar", "band"))


def problem_for(sc: Scenario, estimator: Estimator, env=None, trimmer: Trimmer | None = None,
                form: str | None = None) -> tuple[Problem, object, float]:
    """The planner's problem; with the planning ``trimmer``, the stall margin of
    ``[planner] trim_alpha_margin_deg`` on the airspeed (planner.speed_floor), the transition
    limits of the authority left (planner.transitions.rate_limits) and the re-trim check of every
    flown piece (planner.trimmable). ``form``: the envelope constraint's, forced (default: the one
    that represents the envelope faithfully, planner.envelope_constraint)."""
    t = time.perf_counter()
    env = env if env is not None else envelope_for(sc, estimator)
    ec = EnvelopeConstraint(env, frozen_h=sc.start.h if sc.options.frozen_envelope else None,
                            margin=margins_for(sc, estimator).constraint, form=form)
    floor, rates = None, None
    if trimmer is not None and sc.options.trim_alpha_margin_deg > 0:
        floor = SpeedFloor.compute(trimmer, env.h, ec.V_bounds, np.deg2rad(sc.options.trim_alpha_margin_deg))
    if trimmer is not None:                  # transitions no faster than the authority left allows
        rates = rate_limits(trimmer, env, sc.start.h, UDOT_MAX)
    # a fixed planning latency makes a run reproducible: its solves' budgets are then iterations
    return (Problem(sc.terrain, sc.clearance, ec, wind=sc.wind, speed_floor=floor,
                    udot_max=rates.used if rates else UDOT_MAX, rate_limits=rates,
                    iteration_budgets=sc.flight.planning_latency_s is not None,
                    trim_check=TrimCheck(trimmer, ec) if trimmer is not None else None,
                    tracking_buffer_m=sc.options.tracking_buffer_m,
                    resolve_diverged=sc.options.resolve_diverged_guides), env,
            time.perf_counter() - t)


def _plan(sc: Scenario, mode: str, problem: Problem):
    """The plan in ``mode``: node times, states, controls (the last manoeuvre held at the end),
    the solutions, the segments, and the planner's own figures."""
    if mode == "one-piece":
        sol, steps = OnePiece(problem, sc.options).solve(sc.start, sc.runway, sc.V0)
        figures = {"nodes": int(sol.mesh.n_nodes), "segments": 1, "cost": float(sol.cost),
                   "continuation": [s.as_dict() for s in steps]}
        return sol.t, sol.X, np.vstack([sol.U, sol.U[-1:]]), [sol], [], figures
    segments = list(Piecewise(problem, sc.options).stream(sc.start, sc.runway, sc.V0))
    tn, X, U = concatenate(segments)
    ps = [s.plan_s for s in segments]
    later = ps[1:] if len(ps) > 1 else ps
    figures = {"nodes": int(sum(s.solution.mesh.n_nodes for s in segments)), "segments": len(segments),
               "cost": float(sum(s.running_cost for s in segments)), "segment_planning_s": ps,
               "segment_traverse_s": [s.traverse_s for s in segments],
               "segment_median_ms": 1e3 * float(np.median(later)), "segment_max_ms": 1e3 * float(max(later)),
               "first_segment_s": ps[0], "realtime": all(s.realtime for s in segments[1:])}
    return tn, X, U, [s.solution for s in segments], segments, figures


def run(sc: Scenario, mode: str, estimator: Estimator, trimmer: Trimmer, trim_check: bool = True) -> PlanResult:
    """Plan ``sc``; raises nothing for an infeasible request: the result's verdict is "no safe
    trajectory" and its reason (which always begins "no safe trajectory:") says why. A scenario
    the estimator does not cover raises :class:`envelope.estimator.EstimatorError`."""
    from planner.guess import NoRoute

    watch = Stopwatch()
    t_all = time.perf_counter()
    with watch.stage("envelope"):
        problem, env, _ = problem_for(sc, estimator, trimmer=trimmer)
    base = {"failure": sc.failure_label, "planning_margins": margins_for(sc, estimator).as_dict()}

    def result(verdict: str, reason: str, figures: dict, cause: str | None = None, **parts) -> PlanResult:
        return PlanResult(sc.name, mode, verdict, reason, {**base, **figures}, watch.as_dict(), envelope=env,
                          problem=problem, cause=cause, **parts)

    ground = float(sc.terrain.elevation(sc.start.x, sc.start.y))
    if sc.start.h < ground + 1.0:
        return result(NO_SAFE_TRAJECTORY, f"no safe trajectory: the aircraft starts inside the terrain (h = "
                      f"{sc.start.h:.0f} m, ground {ground:.0f} m)", {"planning_time_s": 0.0}, "start")
    try:
        with watch.stage("plan"):
            tn, X, U, sols, segments, planned = _plan(sc, mode, problem)
    except (NoSafeTrajectory, NoRoute) as exc:          # NoRoute: the guess's route search
        return result(NO_SAFE_TRAJECTORY, f"no safe trajectory: {bare_reason(exc)}",
                      {"planning_time_s": watch.get("plan")}, "no-plan")
    planned["planning_time_s"] = watch.get("plan")
    with watch.stage("retrim"):
        hist = retrim(trimmer, tn, X, U)
    parts = {"histories": hist, "solutions": sols, "segments": segments}
    try:
        with watch.stage("verify"):
            check = verify(problem, env, sols, trimmer if trim_check else None)
    except OutsideTerrain as exc:
        return result(NO_SAFE_TRAJECTORY, f"no safe trajectory: the plan leaves the terrain data: {exc}", planned,
                      "check", **parts)
    ok = check.passed
    reason = ("every dense point clears the terrain, lies in the estimated envelope"
              + (" and trims the impaired aircraft" if trim_check else " (trim check skipped)")) if ok else (
        f"no safe trajectory: {check.failures}")
    c = check.as_dict()
    figures = {**planned, "trim_check": trim_check, "traverse_time_s": float(tn[-1] - tn[0]),
               **{k: c[k] for k in ("min_clearance_m", "envelope_violations", "trim_envelope_violations",
                                    "clearance_violations", "dense_points", "max_trim_alpha_deg",
                                    "stall_margin_violations")},
               "retrim_failures": hist.failures, "retrim_ms_per_manoeuvre": hist.ms_per_manoeuvre,
               "envelope_estimate_ms": 1e3 * watch.get("envelope"), "total_s": time.perf_counter() - t_all,
               "paper_table2": PAPER_TABLE2}
    return result(PLAN_FOUND if ok else NO_SAFE_TRAJECTORY, reason, figures, None if ok else "check", check=check,
                  **parts)
