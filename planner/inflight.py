"""Fly it as it will be flown: from the failure itself, planning in flight.

One co-simulation on one clock, t = 0 at the failure:

1. Before t = 0 the aircraft is trimmed, unimpaired, in the scenario's ``[start]`` manoeuvre.
   At t = 0 the surface jams: it runs at its servo rate to the jam angle (the flown aircraft
   has the true failure degree; the planner knows the estimate, degree + ``estimate_error_deg``).
2. The first command is the *hold* (:mod:`planner.hold`), chosen in milliseconds: the
   controller flies it while the first plan is computed. Where the tracking loop could not hold
   it in the design turbulence (``[planner] design_turbulence``, :mod:`planner.gust_response`),
   the failure is refused there, with the figures that say why.
3. The first segment is planned from the hold's state predicted ``hold_s`` ahead. Its planning
   time is charged to the clock (the measured wall time, or ``planning_latency_s``): if it is
   not ready by then, the aircraft keeps holding and the first segment is planned again from
   further along (a *replan*).
4. Every later segment is planned while the current one is flown, from the flown state
   predicted to the switch: the state flown ``L`` seconds before the switch (``L`` the planning
   time budget), carried forward along the plan. A segment that is late starts late, at the
   point of its plan the aircraft has reached (:func:`plan_clock`); one whose tracking error
   passes ``replan_error_m`` is cut short and re-planned from where the aircraft is.
5. The approach ends at the threshold; the flight is flown to touchdown.

In one-piece mode the whole plan is one segment, flown the same way. The verdict is the
flight's (:func:`assess_flight`): clearance flown outside the approach zone, limits, touchdown
within ``TOUCHDOWN_LATERAL_M`` of the centreline and ``TOUCHDOWN_ALONG_M`` of the threshold.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, fields, replace

import numpy as np

from envelope.reserve import CONTROLS, travel_left
from envelope.trim import CONVERGED, Trimmer
from models.atmosphere import H_RANGE_M
from planner import solve_log
from planner.allowance import AllowanceSpent, PlanningClock
from planner.closedloop import ClosedLoop, Corrections, FlownState, Schedule
from planner.dense import CLEARANCE_TOL_M
from planner.disturbances import Turbulence
from planner.gust_response import gust_response
from planner.hold import Hold, NoHold, choose_hold, descent_hold, escape_hold
from planner.ocp import State, before_every_solve, builds_so_far, solves_so_far
from planner.piecewise import Again, Piecewise
from planner.refusal import NoSafeTrajectory, bare_reason
from planner.result import FLOWN_SAFELY, NO_SAFE_TRAJECTORY, UNSAFE, PlanResult
from planner.retrim import retrim
from planner.roles import SAFE_TAIL_S
from planner.simulate import Flight, diverged, flight_from_samples
from planner.sites import rank_runways

TOUCHDOWN_LATERAL_M = 50.0
TOUCHDOWN_ALONG_M = 150.0
# "Touchdown" is where the flown path reaches the runway's elevation. Neither the planner nor the
# flight models a flare or a landing (the paper plans to the threshold, eq. 47): the aircraft arrives
# in its final manoeuvre, at its airspeed, sink rate and bank, which the summary reports
# (sim_touchdown_*: the sink rate over the last ARRIVAL_S), so that no one reads the verdict as a landing
ARRIVAL_S = 1.0
PATH_STEP_S = 2.0            # a flown piece's position reference follows its polynomials at this spacing
HOLD_NODE_S = 5.0            # node spacing of a hold's reference
TAIL_S = 120.0               # each segment's last manoeuvre is continued this long, should the next be late
MAX_FIRST_TRIES = 4          # the first plan is retried from further along the hold this often
H_REFERENCE = (H_RANGE_M[0] + 100.0, H_RANGE_M[1] - 100.0)   # [m] reference altitudes kept inside the atmosphere's
SPIRAL_DROP_M = 1000.0       # a spiral down loses this much before the planner tries again ...
MAX_SPIRALS = 5              # ... at most this often
LATE_TOL_S = 1.0             # a segment ready later than this after its switch (about 50 m flown past its
                             # start) is planned again from further along ...
MAX_LATE_REPLANS = 2         # ... at most this often; then it is flown late (a try that fails: a recovery)
MAX_RECOVERIES = 2           # a failed segment: hold a fresh manoeuvre and plan anew, this often per flight
APPROACH_OVERRUN_S = 60.0    # flown past the approach's planned end before the flight is called short
FIRST_PLAN_SOLVES = 2        # a first plan solves at least a guide and its first segment (fixed latency: its least charge)
REFUSED_FLOWN_S = 60.0       # a refusal is flown on this long: what happens to the aircraft then is part of the record
FIXED_FIRST_COMMAND_S = 0.5  # a fixed-latency run charges the first command this long (it measures 10-250 ms),
                             # so that no measured time enters its clock; one longer is charged as measured


@dataclass
class FlownSegment:
    index: int
    start_s: float            # sim clock at which it began to be flown
    planning_s: float         # charged planning time
    solves: int               # NLPs solved to plan it (every try, retry, fresh guide and trim repair)
    late_s: float             # how much later than planned it could begin
    prediction_error_m: float  # predicted against flown position at its start


def _helix_histories(trimmer: Trimmer, hold: Hold, start: State, t0: float, duration: float, wind):
    n = max(int(np.ceil(duration / HOLD_NODE_S)), 1) + 1
    t = np.linspace(0.0, duration, n)
    X = hold.state_at(start, t, wind)
    # a descending tail past the end of the plan (after touchdown, or below ground) would leave the
    # atmosphere model's range (SPEC §8): its reference altitude is held within it; the flight itself
    # ends where it meets the ground (planner.simulate.flight_from_samples)
    X[:, 2] = np.clip(X[:, 2], H_REFERENCE[0], H_REFERENCE[1])
    U = np.tile(hold.u, (n, 1))
    return retrim(trimmer, t + t0, X, U)


def _extend(trimmer, hist, wind):
    """The histories plus a tail that continues their last manoeuvre (a steady helix)."""
    last = State(hist.x[-1], hist.y[-1], hist.h[-1], hist.psi[-1])
    tail = Hold(float(hist.V[-1]), float(hist.gamma[-1]), float(hist.psidot[-1]), TAIL_S, 0.0)
    return _join([hist, _helix_histories(trimmer, tail, last, float(hist.t[-1]), TAIL_S, wind)])


def _join(parts):
    """Concatenate Histories as flown: each part up to the next one's start, with its values there
    (interpolated between its nodes, as the controller flies them) as its last node, then the next
    part from its first node at the same time. A change of command at a switch is a step, at two
    nodes of the same time, for the transition check to judge (:mod:`planner.transitions`); without
    the first part's values there, a step hid as a ramp from its last node seconds before."""
    from planner.retrim import Histories

    fields = [f for f in Histories.__dataclass_fields__ if f != "retrim_s"]
    out = {f: [] for f in fields}
    for i, h in enumerate(parts):
        t = np.asarray(h.t, float)
        if i + 1 == len(parts):
            for f in fields:
                out[f].append(np.asarray(getattr(h, f)))
            continue
        t_next = float(parts[i + 1].t[0])
        keep = t < t_next - 1e-9
        for f in fields:
            v = np.asarray(getattr(h, f))
            out[f].append(v[keep])
            if keep.any():               # the part's values at the switch: a float interpolated, a flag held
                at = np.interp(t_next, t, v) if v.dtype.kind == "f" else v[keep][-1]
                out[f].append(np.array([at], v.dtype))
        if keep.any():
            out["t"][-1] = np.array([t_next])
    return Histories(**{f: np.concatenate(v) for f, v in out.items()}, retrim_s=sum(h.retrim_s for h in parts))


def _predicted(state, sched, full, t: float, predictor: ClosedLoop | None = None) -> np.ndarray:
    """The flown state predicted to time ``t``: (x, y, h, psi, V, gamma, psidot), the manoeuvre
    being the one the plan (``sched``, its histories ``full``) commands then. Between two nodes that is their
    manoeuvres interpolated in time, as the controller flies them
    (:class:`planner.closedloop.Schedule`); the next node's manoeuvre, taken here before, made an
    early replan start up to a whole node interval's change away from what was flown (the 0-deg
    jam of the sweep: 51 m/s planned from 39 flown, the aircraft 60 m low after it).

    The position and track are the planner's own closed loop (``predictor``: the aircraft with the
    failure it plans for, in the known wind, without turbulence or dispersion, which it does not
    know) flown from the flown state to ``t`` under the plan. Without one, or where that flight
    diverges, the flown position and track are carried along the plan: an error from the plan
    kept as it is, where the tracking controller closes it (the F-16's early replans: predictions
    up to 650 m wrong, one rotated with the plan's turn; 200 m, one kept fixed in north-east)."""
    if predictor is not None:
        ghost = FlownState(state.t, np.array(state.X, float))
        predictor.fly(ghost, sched, t, np.random.default_rng(0))
        if np.all(np.isfinite(ghost.X)) and ghost.t >= t - 1e-6:
            return np.r_[ghost.X[12], ghost.X[13], ghost.X[8], _flown_track(ghost.X), _commanded(full, t)]
    now_pos = np.array([state.X[12], state.X[13], state.X[8]])
    dp = sched.position(t)[0] - sched.position(state.t)[0]
    dpsi = float(np.interp(t, full.t, np.unwrap(full.psi)) - np.interp(state.t, full.t, np.unwrap(full.psi)))
    return np.r_[now_pos[:2] + dp[:2], now_pos[2] + dp[2], _flown_track(state.X) + dpsi, _commanded(full, t)]


def plan_clock(t_switch: float, late: float) -> float:
    """The flight time at which a segment's plan starts: the time it was planned for, its switch
    less how late it was ready. A late segment is flown from the point of its plan that the
    aircraft has reached meanwhile (flying on along the last plan's steady tail, the manoeuvre the
    segment begins with), on the clock it was planned on. Begun at its own start instead, its clock
    shifted by its lateness, its reference was that many seconds of flight behind the aircraft:
    damage case 6 flew a recovery's segment 9 s late, its reference 310 m behind, and the
    along-track loop slowed the aircraft to meet it until alpha passed its limit."""
    return t_switch - late


def _solution(seg, mode: str):
    """A planned piece's solution: the one-piece plan is one, a segment holds one."""
    return seg if mode == "one-piece" else seg.solution


def _nodes_from(sol, offset: float, t_switch: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A piece's nodes on the flight's clock (``offset`` after the plan's) from its switch
    ``t_switch`` on: times (m,), states (m, 4), manoeuvres (m, 3). Its first node is its plan at the
    switch (its collocation polynomials, the manoeuvres blended as flown); on time, that is its own
    first node. The last manoeuvre is held at the final state (LGR has no control at tau = +1)."""
    t = sol.t + offset
    U = np.vstack([sol.U, sol.U[-1:]])
    ahead = t > t_switch + 1e-9
    tau = t_switch - offset
    u0 = np.array([np.interp(tau, sol.t, U[:, j]) for j in range(U.shape[1])])
    return np.r_[t_switch, t[ahead]], np.vstack([sol.states_at(tau), sol.X[ahead]]), np.vstack([u0, U[ahead]])


def _polynomial_path(sol, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """A flown piece's position and heading every :data:`PATH_STEP_S` along its collocation
    polynomials, on the flight's clock (``offset`` after the plan's): times (m,), states (m, 4)."""
    ts = np.arange(sol.t0, sol.tf, PATH_STEP_S)[1:]
    return ts + offset, sol.states_at(ts)


def _commanded(hist, t: float) -> np.ndarray:
    """The manoeuvre (V, gamma, psidot) the histories ``hist`` command at time ``t``: their
    nodes' interpolated in time, as :class:`planner.closedloop.Schedule` flies them."""
    return np.array([float(np.interp(t, hist.t, np.asarray(v, float))) for v in (hist.V, hist.gamma, hist.psidot)])


def _continuous(U: np.ndarray, flying, t_switch: float) -> np.ndarray:
    """A piece's commanded manoeuvres ``U`` made continuous at its switch ``t_switch``: its first
    node commands what the histories ``flying`` command there, and its first interval blends that
    into its second node's. The piece's own first manoeuvre, within udot_max times half its first
    interval of the one flown (:data:`planner.segments.FIRST_CONTROL_SPAN`), was a step at the
    switch: 21 of the 22 transitions flagged in paper.toml's flight were such steps, 2-20 ms apart."""
    U = U.copy()
    U[0] = _commanded(flying, t_switch)
    return U


def _flown_place(X) -> State:
    """Where the flown state ``X`` is: north, east, altitude and track."""
    return State(float(X[12]), float(X[13]), float(X[8]), _flown_track(X))


def _flown_track(X) -> float:
    from models.eom import dcm_body_from_ned

    C = np.array(dcm_body_from_ned(X[9], X[10], X[11]))
    v = C.T @ X[0:3]
    return float(np.arctan2(v[1], v[0]))


def arrival(flight: Flight) -> dict:
    """The state in which the flight reaches its end (at touchdown: the runway's elevation; see
    :data:`ARRIVAL_S`): sink rate [m/s, down positive] over its last ARRIVAL_S, flight-path angle
    of the air-relative velocity [deg] from that sink and the airspeed, and bank [deg]."""
    t, h = np.asarray(flight.t, float), np.asarray(flight.h, float)
    if len(t) < 2 or not np.all(np.isfinite(h[-2:])):
        return {"sim_touchdown_sink_mps": None, "sim_touchdown_gamma_deg": None, "sim_touchdown_bank_deg": None}
    j = min(int(np.searchsorted(t, t[-1] - ARRIVAL_S)), len(t) - 2)
    sink = float((h[j] - h[-1]) / (t[-1] - t[j]))
    V = float(flight.V[-1])
    gamma = float(np.rad2deg(np.arcsin(np.clip(-sink / V, -1.0, 1.0)))) if V > 0 else None
    return {"sim_touchdown_sink_mps": sink, "sim_touchdown_gamma_deg": gamma,
            "sim_touchdown_bank_deg": float(np.rad2deg(flight.phi[-1]))}


def first_plan_lead_s(sc) -> tuple[float, float]:
    """How long after the failure the first plan starts [s], and its share per candidate runway:
    ``hold_s`` for each runway it plans to or, where each solve is charged a fixed latency, at least
    what a guide and its first segment are charged (:data:`FIRST_PLAN_SOLVES`), after the first
    command's fixed charge (:data:`FIXED_FIRST_COMMAND_S`). Returns (per runway, lead)."""
    fo = sc.flight
    fixed = fo.planning_latency_s is not None
    per = max(fo.hold_s, FIRST_PLAN_SOLVES * fo.planning_latency_s) if fixed else fo.hold_s
    return per, per * len(sc.candidates) + (FIXED_FIRST_COMMAND_S if fixed else 0.0)


def nearest_runway(sc):
    """The candidate runway nearest the start (the hold turns toward it)."""
    return min(sc.candidates, key=lambda c: np.hypot(c[1].x - sc.start.x, c[1].y - sc.start.y))[1]


def first_command(sc, estimator, trimmer: Trimmer, lead_s: float) -> Hold:
    """The first command at the failure (issue 12 item 2), without any NLP: the hold of
    :func:`planner.hold.choose_hold` in the estimated envelope at the start's altitude (its grid's
    nearest), terrain-clear for max(SAFE_TAIL_S, 4 ``lead_s``), turning toward the nearest candidate
    runway, trimmed by the planning ``trimmer`` where it starts and where its horizon ends. What the
    flight flies first and what ``benchmarks/bench_realtime.py`` times. Raises NoHold."""
    from planner.plan import envelope_for

    grid_h = np.asarray(estimator.meta["h"], float)
    row = envelope_for(sc, estimator, h=grid_h[np.argmin(np.abs(grid_h - sc.start.h))])   # the hold's altitude
    return choose_hold(row, sc.terrain, sc.clearance, sc.start, sc.V0, sc.gamma0, nearest_runway(sc),
                       horizon_s=max(SAFE_TAIL_S, 4 * lead_s), wind=sc.wind, trimmer=trimmer)


def assess_flight(flight: Flight, terrain, clearance, runway, final_track: float, aircraft) -> dict:
    """The verdict of the flight from the failure: the 6-DoF limits and clearance of ``aircraft``
    (:func:`planner.simulate.assess`) and the touchdown."""
    from planner.simulate import assess

    a = assess(flight, terrain, clearance, aircraft=aircraft)
    heading = runway.heading if runway.heading is not None else final_track
    dn, de = flight.x[-1] - runway.x, flight.y[-1] - runway.y
    along = dn * np.cos(heading) + de * np.sin(heading)
    lateral = -dn * np.sin(heading) + de * np.cos(heading)
    if a["sim_diverged_at_s"] is not None:          # no touchdown to measure: where it ended is not a place
        along = lateral = float("nan")
    reached = bool(a["sim_diverged_at_s"] is None and flight.h[-1] <= runway.h + 1.0)
    a.update(sim_touchdown_error_m={"along": float(along), "lateral": float(lateral)}, sim_touchdown=reached,
             sim_touchdown_speed_mps=float(flight.V[-1]), **arrival(flight))
    if a["verdict"] == "flyable":
        if not reached:
            a["verdict"] = "the flight did not reach the runway"
        elif abs(lateral) > TOUCHDOWN_LATERAL_M or abs(along) > TOUCHDOWN_ALONG_M:
            a["verdict"] = (f"touchdown {along:+.0f} m along and {lateral:+.0f} m across the threshold (limits "
                            f"{TOUCHDOWN_ALONG_M:.0f} m, {TOUCHDOWN_LATERAL_M:.0f} m)")
    # every surface as flown (the jammed one too): the same fraction as the database's travel_left_*
    left = travel_left(flight.controls, CONTROLS, aircraft.flown_travel) if len(flight.controls) else None
    a["sim_min_control_reserve"] = {name: (float(np.nanmin(left[:, j])) if left is not None else None)
                                    for j, name in enumerate(CONTROLS)}
    return a


class _Diverged(Exception):
    """The flown 6-DoF state has left the physics (planner.simulate.diverged): the flight ends where
    it was (unsafe, diverged)."""


def fly_from_failure(sc, estimator, aircraft, mode: str = "piecewise", trimmer: Trimmer | None = None,
                     progress=None, debug: bool = False) -> PlanResult:
    """Co-simulate ``sc`` from its failure (see the module docstring): the result's verdict is
    the flight's, its ``histories`` everything commanded (on the flight's clock)."""
    ctx: dict = {}
    # the flight's planning allowance is checked before every solve, not only between planning calls
    with before_every_solve(lambda: ctx["clock"].check() if "clock" in ctx else None), solve_log.recording() as solves:
        res = _fly(sc, estimator, aircraft, mode, trimmer, progress, debug, ctx)
    return res.adding(figures={"solves": solve_log.summary(solves)}, problem=ctx.get("problem"))


def _fly(sc, estimator, aircraft, mode, trimmer, progress, debug, ctx) -> PlanResult:
    from planner.plan import envelope_for, margins_for, prebuild, problem_for

    fo = sc.flight
    rng = np.random.default_rng(fo.seed)
    true_failure, plan_failure = sc.failure(), sc.failure(planned=True)
    trimmer = trimmer or Trimmer(aircraft, plan_failure, jit=False)
    loop = ClosedLoop(aircraft, true_failure, sc.wind, sc.turbulence, sc.dispersion, terrain=sc.terrain)
    # the planner's own model of the flight, to predict the state at a switch (see _predicted)
    model_loop = ClosedLoop(aircraft, plan_failure, sc.wind, terrain=sc.terrain)
    predictor = model_loop if model_loop.n_x == loop.n_x else None
    summary = {"failure_time_s": 0.0, "failure": true_failure.label, "planned_failure": plan_failure.label,
               "estimate_error_deg": sc.estimate_error_deg, "wind": sc.wind.as_dict(),
               "turbulence": sc.turbulence.as_dict(), "dispersion": sc.dispersion.as_dict(),
               "planning_latency_mode": "measured" if fo.planning_latency_s is None else
               f"fixed {fo.planning_latency_s:g} s"}

    # 0. before the failure: the planner's NLPs, built for the world (planner.plan.prebuild)
    unimpaired = Trimmer(aircraft, "none", jit=False)
    summary["prebuilt"] = prebuild(sc, estimator, unimpaired, mode).as_dict() if fo.prebuild else None
    ctx["builds_at_failure"] = builds_so_far()
    clock = ctx["clock"] = PlanningClock(fo.planning_latency_s, fo.max_planning_wall_s)
    charge = clock.charge

    # 1. before the failure: the unimpaired aircraft, trimmed in its start manoeuvre
    pre = unimpaired.trim(sc.start.h, sc.V0, sc.gamma0, sc.turn_rate0)
    if pre.status != CONVERGED:
        return PlanResult(sc.name, mode, NO_SAFE_TRAJECTORY, f"no safe trajectory: the unimpaired aircraft cannot "
                          f"trim the start manoeuvre (h {sc.start.h:.0f} m, V {sc.V0:.1f} m/s)", summary,
                          cause="start")
    g_pre = np.array([pre.elevator, pre.aileron, pre.rudder, pre.throttle])
    x8_pre = [pre.V, pre.alpha, pre.beta, pre.p, pre.q, pre.r, pre.phi, pre.theta]
    state = loop.trimmed_state(0.0, sc.start.x, sc.start.y, sc.start.h, sc.start.psi, x8_pre, g_pre,
                               jam_now=loop.jam_segments_at(g_pre))
    samples = [np.r_[0.0, state.X][None, :]]

    # 2. the hold, the first command; the first plan starts ``lead`` after the failure
    fixed = fo.planning_latency_s is not None
    per, lead = first_plan_lead_s(sc)
    nearest = nearest_runway(sc)                 # of every candidate: the holds turn toward it
    t_wall = time.perf_counter()
    summary["planning_margins"] = margins_for(sc, estimator).as_dict()
    try:
        hold = first_command(sc, estimator, trimmer, lead)
    except NoHold as exc:
        r = sc.options.control_reserve
        why = (f" (the envelope of trims that keep {r:.0%} of every working control's travel: "
               "[planner] control_reserve; 0 plans in the plain MFE)") if r > 0 else ""
        full = envelope_for(sc, estimator)
        return PlanResult(sc.name, mode, NO_SAFE_TRAJECTORY, f"no safe trajectory: {exc}{why}; {_where_any(full)}",
                          summary, envelope=full, cause="no-hold")
    first_command_s = time.perf_counter() - t_wall          # measured always: it is milliseconds
    setup = clock.mark()
    env = envelope_for(sc, estimator)                       # every slice: charged to the first plan
    env_s = time.perf_counter() - setup.wall_s
    problem, env, _ = problem_for(sc, estimator, env, trimmer)
    summary["envelope_constraint"] = problem.envelope.as_dict()
    ctx["problem"] = problem
    sc0, problem0 = sc, problem               # the candidates' scenario and problem, before a runway is chosen
    clock.defer(setup)
    if problem.rate_limits is not None:
        summary["transition_limits"] = problem.rate_limits.as_dict()
    if problem.speed_floor is not None:
        summary["stall_margin"] = problem.speed_floor.as_dict(aircraft)
    summary.update(time_to_first_command_ms=1e3 * first_command_s, envelope_estimate_ms=1e3 * env_s,
                   hold={"V_mps": hold.V, "gamma_deg": float(np.rad2deg(hold.gamma)),
                         "psidot_degps": float(np.rad2deg(hold.psidot))})
    hold_hist = _helix_histories(trimmer, hold, sc.start, 0.0, MAX_FIRST_TRIES * 4 * lead + TAIL_S, sc.wind)
    planned_parts = [hold_hist]
    sched = Schedule.from_histories(trimmer, hold_hist)
    refs = [sched]                  # the schedules flown, one per planned part: their paths are the reference
    # the flight time up to which what is flown now was checked terrain-clear: a hold's horizon, a
    # segment's safe tail beyond its end (past it, a recovery with no hold flies the escape)
    checked_until = hold.horizon_s
    summary["escapes"] = []

    def take(h: Hold, duration: float):
        """Fly the steady manoeuvre ``h`` from the flown state on, for up to ``duration`` (then
        its tail): its histories, now the command, and the flight time it is checked to."""
        nonlocal sched, checked_until
        now = _flown_place(state.X)
        hh = _helix_histories(trimmer, h, now, state.t, duration, sc.wind)
        sched = Schedule.from_histories(trimmer, hh)
        planned_parts.append(hh)
        refs.append(sched)
        checked_until = state.t + h.horizon_s
        if h.least_margin_m is not None:
            summary["escapes"].append({"t_s": state.t, "V_mps": h.V, "gamma_deg": float(np.rad2deg(h.gamma)),
                                       "psidot_degps": float(np.rad2deg(h.psidot)),
                                       "least_margin_m": h.least_margin_m, "horizon_s": h.horizon_s})
        return now, hh

    def escape(horizon_s: float) -> Hold | None:
        """The terrain escape from the flown state (:func:`planner.hold.escape_hold`), or None."""
        try:
            return escape_hold(env, sc.terrain, sc.clearance, _flown_place(state.X), float(loop.airspeed(state.X)[0]),
                               horizon_s, wind=sc.wind, trimmer=trimmer)
        except NoHold:
            return None

    def finish(klass, reason, cause=None) -> PlanResult:
        """The flight's result; a refusal (with its ``cause``, planner.result.REFUSAL_CAUSES) flown on
        past the time its command was checked for flies the escape instead, from where the aircraft is."""
        if klass is not None and state.t + REFUSED_FLOWN_S > checked_until and np.all(np.isfinite(state.X)):
            esc = escape(REFUSED_FLOWN_S)
            if esc is not None:
                take(esc, REFUSED_FLOWN_S + TAIL_S)
        summary.update(clock.as_dict(), nlps_built_after_failure=builds_so_far() - ctx["builds_at_failure"])
        return _finish(loop, state, samples, sched, planned_parts, refs, summary, sc, segs, sols, replans, klass,
                       reason, cause, rng, env, mode)

    def fly(t_end: float) -> None:
        """Fly the current schedule to ``t_end``, recorded; a 6-DoF state that has left the physics
        (not finite, or past the speed of sound: :func:`planner.simulate.diverged`) ends the flight
        there (:class:`_Diverged`), assessed as it was flown: nothing is planned or held from it."""
        chunk = loop.fly(state, sched, t_end, rng)
        samples.append(chunk)
        X = np.vstack([chunk[:, 1:], state.X[None, :]]) if len(chunk) else state.X[None, :]
        if not np.all(np.isfinite(state.X)) or diverged(X[:, 8], loop.airspeed(X)).any():
            raise _Diverged

    # the hold is only as good as the loop that holds it: in the design turbulence (planner.gust_response)
    summary["gust_response"] = None
    if sc.options.design_turbulence != "none":
        mark = clock.mark()
        gust = gust_response(model_loop, sched, hold.u,
                             Turbulence(sc.options.design_turbulence, scaling=sc.turbulence.scaling))
        clock.defer(mark)
        summary["gust_response"] = gust.as_dict()
        if not gust.acceptable:
            replans, segs, sols = 0, [], []
            return finish(NO_SAFE_TRAJECTORY, f"no safe trajectory: {gust.reason()}", "turbulence")

    # 3.-4. planning and flying, within the flight's planning allowance (a refusal past it, never a hang)
    try:
        # 3. the first plan, from the hold predicted hold_s ahead; its time is flown. A plan ready too
        # late is tried again from further along the hold; where none is found, the aircraft spirals
        # down in place (descent_hold) and the planner tries again from lower down.
        replans, t_switch, segs, sols = 0, lead, [], []
        gen, seg = None, None
        hold_origin, hold_t0 = sc.start, 0.0            # the hold being flown: its helix starts there, at that time
        t_ready = max(first_command_s, FIXED_FIRST_COMMAND_S) if fixed else first_command_s
        late_tries, spirals, failures, rechecked = 0, 0, [], 0
        summary["rechecked_holds"] = 0
        while True:
            pred = hold.state_at(hold_origin, [t_switch - hold_t0], sc.wind)[0]
            mark = clock.mark()
            failed = None
            try:
                # every candidate runway planned from the same state, ranked; the best is flown
                ranking = rank_runways(sc0, problem0, State(*pred), hold.V, mode)
                summary["runways"] = [r.as_dict() for r in ranking.table]
                if ranking.best is None:
                    raise NoSafeTrajectory(ranking.refusal() if len(ranking.table) > 1 else ranking.table[0].reason)
                sc = sc0.for_runway(ranking.best.name)
                planner, first = ranking.plans[ranking.best.name]
                problem = ctx["problem"] = planner.problem
                if mode == "one-piece":
                    seg = first
                else:
                    gen = planner.stream(State(*pred), sc.runway, hold.V, guide=first, u0=hold.u)
                    seg = next(gen)
            except (NoSafeTrajectory, RuntimeError) as exc:
                failed = exc
            last_charge = charge(mark)
            solves = solves_so_far() - mark.solves
            t_ready += last_charge
            if debug:
                print(f"first plan from {pred[2]:.0f} m for t={t_switch:.1f} s: ready at {t_ready:.1f} s "
                      f"({solves} solves"
                      f"): {'ok' if failed is None else bare_reason(failed)}",
                      flush=True)
            if failed is None and t_ready <= t_switch:
                break
            if failed is None:
                late_tries, replans = late_tries + 1, replans + 1
                if late_tries >= MAX_FIRST_TRIES:
                    return finish(NO_SAFE_TRAJECTORY, "no safe trajectory: the first plan was never ready before the "
                                  f"aircraft reached the point it was planned from ({MAX_FIRST_TRIES} tries)", "late")
                # too late: keep holding, and plan from as much further along as the last plan took
                t_switch = t_ready + last_charge + per
                if t_switch - hold_t0 > hold.horizon_s:
                    # that is past the time the hold was checked terrain-clear for: from where the
                    # aircraft is when the plan was ready, a steady manoeuvre checked for as long again
                    fly(max(t_ready, state.t))
                    try:
                        hold = choose_hold(env, sc.terrain, sc.clearance, _flown_place(state.X),
                                           float(loop.airspeed(state.X)[0]), 0.0, nearest,
                                           horizon_s=max(SAFE_TAIL_S, 4 * (last_charge + per)), wind=sc.wind,
                                           trimmer=trimmer)
                    except NoHold as exc:
                        return finish(NO_SAFE_TRAJECTORY, "no safe trajectory: the first plan was late past the time "
                                      "its hold was checked terrain-clear for, and no steady manoeuvre is safe to hold "
                                      f"from there: {exc}", "late")
                    rechecked += 1
                    summary["rechecked_holds"] = rechecked
                    hold_t0 = state.t
                    hold_origin, _ = take(hold, MAX_FIRST_TRIES * 4 * (last_charge + per) + TAIL_S)
                continue
            failures.append(f"{pred[2]:.0f}")

            def refused(extra: str = "") -> PlanResult:
                tried = (f"no plan to the runway was found from {', '.join(failures)} m"
                         + (" (spiralling down in between)" if spirals else "") + f"; the last: {bare_reason(failed)}")
                return finish(NO_SAFE_TRAJECTORY, f"no safe trajectory: {tried}{extra}", "no-plan")

            if spirals >= MAX_SPIRALS or pred[2] - sc.runway.h < SPIRAL_DROP_M + sc.clearance.h_cl:
                return refused()
            # nothing found from there: fly on to it, then spiral down in place while the planner tries
            # again from lower down
            fly(max(t_ready, t_switch, state.t))
            try:
                spiral = descent_hold(env, sc.terrain, sc.clearance, _flown_place(state.X), SPIRAL_DROP_M,
                                      float(loop.airspeed(state.X)[0]), sc.wind, trimmer)
            except NoHold as exc:
                return refused(f"; and no spiral down: {exc}")
            spirals, replans = spirals + 1, replans + 1
            hold, hold_t0 = spiral, state.t
            hold_origin, _ = take(spiral, spiral.horizon_s + MAX_FIRST_TRIES * 4 * per + TAIL_S)
            t_switch, t_ready, late_tries = state.t + spiral.horizon_s, state.t, 0
        latency = t_ready
        summary["spirals"] = spirals
        summary["runway"] = sc.runway_name
        summary.update(planning_latency_s=last_charge, time_to_first_segment_s=latency)
        fly(t_switch)
        summary["altitude_lost_before_plan_m"] = float(sc.start.h - state.X[8])

        # 4. fly segment after segment, planning each from the flown state predicted to its switch
        budget = last_charge if fo.planning_latency_s is None else fo.planning_latency_s
        # ``used``: the charged time of the planning call that gave the segment; ``spent``: of all its tries
        k, used, spent, recoveries, late = 0, last_charge, last_charge, 0, 0.0
        summary["recoveries"] = 0
        while True:
            sol = _solution(seg, mode)
            sols.append(sol)
            offset = plan_clock(t_switch, late) - sol.t0
            t_nodes, X_nodes, U = _nodes_from(sol, offset, t_switch)
            hist = retrim(trimmer, t_nodes, X_nodes, _continuous(U, planned_parts[-1], t_switch))
            final = mode == "one-piece" or seg.final
            full = _extend(trimmer, hist, sc.wind)
            sched = Schedule.from_histories(trimmer, full).with_path(*_polynomial_path(sol, offset))
            start_pos = np.array([state.X[12], state.X[13], state.X[8]])
            segs.append(FlownSegment(k, t_switch, spent, solves, late,
                                     float(np.linalg.norm(start_pos - X_nodes[0, :3]))))
            planned_parts.append(full)
            refs.append(sched)
            t_end = float(hist.t[-1])
            checked_until = np.inf if final else t_end + SAFE_TAIL_S
            if progress is not None:
                progress(k, t_switch, t_end)
            if debug:
                print(f"seg {k} start {t_switch:.1f} end {t_end:.1f} pred_err {segs[-1].prediction_error_m:.0f} "
                      f"budget {budget:.2f}", flush=True)
            if final:
                fly(t_end + APPROACH_OVERRUN_S)
                break
            # fly until the next plan must start; re-plan early if the tracking error grows
            t_plan = max(t_end - budget, state.t)
            early = False
            while state.t < t_plan - 1e-9:
                fly(min(state.t + 10.0, t_plan))
                err = float(np.linalg.norm(np.array([state.X[12], state.X[13], state.X[8]])
                                           - sched.position(state.t)[0]))
                if err > fo.replan_error_m and t_end - state.t > 2 * budget + 10.0:
                    early, replans = True, replans + 1
                    t_plan = state.t
                    break
            t_target = t_plan + budget if early else t_end
            mark = clock.mark()                                     # the prediction is planning time too
            pred = _predicted(state, sched, full, t_target, predictor)
            n_segment = mark.solves
            try:
                seg, failed = gen.send(pred), None
            except (NoSafeTrajectory, RuntimeError, StopIteration) as exc:
                # a refusal of the stream names its segment (by its index in this flight); anything else does
                # not. The failed call took its time: the aircraft flies on along the current plan meanwhile
                seg, failed = None, (f"in flight: {bare_reason(exc)}" if isinstance(exc, NoSafeTrajectory)
                                     else f"in flight, segment {k + 1}: {bare_reason(exc)}")
                fly(state.t + charge(mark))
            while True:
                while seg is None and recoveries < MAX_RECOVERIES:
                    # recovery: fly a fresh hold from where the aircraft is and plan anew from it
                    recoveries, replans = recoveries + 1, replans + 1
                    summary["recoveries"] = recoveries
                    t_target = state.t + per
                    horizon = max(SAFE_TAIL_S, 4 * per)
                    try:
                        hold2 = choose_hold(env, sc.terrain, sc.clearance, _flown_place(state.X),
                                            float(loop.airspeed(state.X)[0]), 0.0, sc.runway, horizon_s=horizon,
                                            wind=sc.wind, trimmer=trimmer)
                    except NoHold as exc2:
                        # no steady manoeuvre is safe to hold here (low, near the terrain): fly on along the
                        # current plan (its steady tail beyond) where it is checked up to where the
                        # recovery's plan starts, and plan anew from along it; past that, fly the escape
                        failed += f"; no hold to recover in: {exc2}"
                        hold2 = escape(horizon) if t_target > checked_until else None
                        if hold2 is not None:
                            failed += (f"; the escape flown from {state.X[8]:.0f} m (least margin over the clearance "
                                       f"{hold2.least_margin_m:+.0f} m in {horizon:.0f} s)")
                        else:
                            pred = _predicted(state, sched, full, t_target, predictor)
                    if hold2 is not None:
                        now, full = take(hold2, 4 * per + TAIL_S)
                        pred = np.r_[hold2.state_at(now, [per], sc.wind)[0], hold2.u]
                    mark = clock.mark()
                    try:
                        gen = Piecewise(problem, sc.options).stream(State(*pred[:4]), sc.runway, float(pred[4]),
                                                                    u0=pred[4:7], first_index=k + 1)
                        seg = next(gen)
                    except (NoSafeTrajectory, RuntimeError, StopIteration) as exc2:
                        failed += f"; recovery {recoveries}: {bare_reason(exc2)}"
                        fly(state.t + charge(mark))
                if seg is None:
                    return finish(NO_SAFE_TRAJECTORY, f"no safe trajectory: {failed}", "in-flight")
                used = charge(mark)
                spent, t_ready = used, state.t + used
                for _ in range(MAX_LATE_REPLANS):
                    if t_ready - t_target <= LATE_TOL_S:
                        break
                    # ready too late: the aircraft has flown on, along the current plan's steady tail, past
                    # where the segment starts. Plan its leg again from the state predicted further along,
                    # as far ahead as the last try took
                    fly(t_ready)
                    replans += 1
                    t_again = t_ready + max(budget, used)
                    mark = clock.mark()
                    try:
                        again = gen.send(Again(_predicted(state, sched, full, t_again, predictor)))
                    except (NoSafeTrajectory, RuntimeError, StopIteration) as exc:
                        # the late segment starts behind the aircraft (case 23 of the windy campaign flew one
                        # 27 s late, 1229 m from where it was): never flown; a recovery instead
                        fly(state.t + charge(mark))
                        seg, failed = None, (f"in flight, segment {k + 1}: ready {t_ready - t_target:.0f} s late, and "
                                             f"planned again from further along: {bare_reason(exc)}")
                        break
                    used = charge(mark)
                    seg, t_target, t_ready, spent = again, t_again, state.t + used, spent + used
                if seg is not None and t_ready >= t_target + float(np.ptp(_solution(seg, mode).t)) - PATH_STEP_S:
                    # ready after (nearly) all of it should have been flown: nothing of it is left to fly
                    fly(t_ready)
                    seg, failed = None, (f"in flight, segment {k + 1}: ready {t_ready - t_target:.0f} s late, "
                                         f"past its end")
                if seg is not None:
                    break
            late, solves = max(0.0, t_ready - t_target), solves_so_far() - n_segment
            fly(t_target + late)
            t_switch = t_target + late
            k += 1
            # the next plan starts earlier where this one took longer (a fixed latency: as many solves)
            budget = max(budget, 1.5 * used + 0.2 if fo.planning_latency_s is None else used)
        return finish(None, None)
    except _Diverged:
        return finish(None, None)
    except AllowanceSpent as exc:
        # what the planning had come to when its time ran out
        where = f"{len(segs)} segment(s) flown" if segs else "no segment flown"
        tried = f"; first plans found none from {', '.join(failures)} m" if failures else ""
        last = f"; the last failure: {bare_reason(failed)}" if failed else ""
        return finish(NO_SAFE_TRAJECTORY, f"{exc} ({where}, {spirals} spiral(s) down{tried}{last})", "allowance")


def _finish(loop, state, samples, sched, planned_parts, refs, summary, sc, segs, sols, replans, klass, reason, cause,
            rng, envelope, mode) -> PlanResult:
    """Fly on (a refusal keeps the current command for a minute: what happens to the aircraft
    then is part of the record), assess, and assemble the result."""
    t_refused = state.t
    if klass is not None:
        samples.append(loop.fly(state, sched, state.t + REFUSED_FLOWN_S, rng))
    S = np.vstack([s for s in samples if len(s)])
    planned = _join(planned_parts) if len(planned_parts) > 1 else planned_parts[0]
    rw = sc.runway
    # the tracking error is measured against the reference the controller was given: each schedule's
    # path, a later one from its start on
    keep = [_flown_with(refs, r.t) == i for i, r in enumerate(refs)]
    t_ref = np.concatenate([r.t[k] for r, k in zip(refs, keep)])
    path = np.vstack([r.path[k] for r, k in zip(refs, keep)])
    m = len(t_ref)
    reference = Schedule(t_ref, np.zeros((m, 1, 8)), np.zeros((m, 8)), np.zeros((m, 4)), path)
    flight = flight_from_samples(S, reference, (rw.x, rw.y, rw.h), loop, sc.terrain)
    flight = replace(flight, corrections=_corrections(loop, S[: len(flight.t)], refs))
    final_track = float(np.arctan2(np.diff(flight.y[-20:]).sum(), np.diff(flight.x[-20:]).sum())) \
        if len(flight.x) > 20 else 0.0
    a = assess_flight(flight, sc.terrain, sc.clearance, rw, final_track, loop.model)
    a.update(alpha_exceedance(flight, planned, loop.model, sc.options.trim_alpha_margin_deg, a))
    summary.update(a, replans=replans, segments=len(segs),
                   segment_start_s=[s.start_s for s in segs],
                   segment_planning_s=[s.planning_s for s in segs], segment_solves=[s.solves for s in segs],
                   segment_late_s=[s.late_s for s in segs],
                   segment_prediction_error_m=[s.prediction_error_m for s in segs])
    klass, reason = verdict_of(klass, reason, a, t_refused, lambda: _criteria_met(a, sc.clearance, loop.model))
    return PlanResult(sc.name, mode, klass, reason, summary, histories=planned, flight=flight, segments=segs,
                      solutions=sols, envelope=envelope, cause=cause if klass == NO_SAFE_TRAJECTORY else None)


ALPHA_LOOKBACK_S = 60.0     # the flown mean alpha before an exceedance is taken over this long


def alpha_exceedance(flight: Flight, planned, aircraft, margin_deg: float, a: dict) -> dict:
    """Where the flight first passed its alpha limit (the assessment ``a`` says whether it did), what
    an engineer needs to act on it: the planned trim alpha then (the ``planned`` histories), the mean
    flown in the :data:`ALPHA_LOOKBACK_S` before (above the trim: model error and the controller's
    corrections; the rest to the peak: gusts), and the stall margin planned with. The verdict's
    reason (``a["verdict"]``) says it too. Nothing where alpha stayed within its limit."""
    limit = aircraft.trim_limits["alpha"][1]
    over = np.flatnonzero(np.nan_to_num(flight.alpha) > limit)
    if a["sim_diverged_at_s"] is not None:      # as the assessment: what came before the divergence
        over = over[flight.t[over] < a["sim_diverged_at_s"]]
    if not len(over):
        return {"sim_alpha_exceedance": None}
    i = int(over[0])
    t = float(flight.t[i])
    before = (flight.t >= t - ALPHA_LOOKBACK_S) & (flight.t <= t)
    deg = np.rad2deg
    e = {"at_s": t, "planned_trim_alpha_deg": float(deg(np.interp(t, planned.t, planned.alpha))),
         "flown_mean_alpha_deg": float(deg(np.mean(flight.alpha[before]))), "lookback_s": ALPHA_LOOKBACK_S,
         "limit_deg": float(deg(limit)), "stall_margin_deg": float(margin_deg)}
    note = (f" [at {t:.1f} s the plan's trim alpha was {e['planned_trim_alpha_deg']:.1f} deg (stall margin "
            f"{margin_deg:g} deg: [planner] trim_alpha_margin_deg), and the aircraft flew "
            f"{e['flown_mean_alpha_deg']:.1f} deg on average over the {ALPHA_LOOKBACK_S:.0f} s before]")
    v = a["verdict"]
    k = v.find("alpha > ")
    if k >= 0:                                  # after the alpha event's own words
        end = v.find("deg)", k)
        end = len(v) if end < 0 else end + len("deg)")
        v = v[:end] + note + v[end:]
    return {"sim_alpha_exceedance": e, "verdict": v}


def _where_any(env) -> str:
    """Where the planning envelope ``env`` holds a manoeuvre, in the database's altitudes: what a
    refusal at the failure's altitude cannot show (at a large jam the reserved envelope closes
    from the top down)."""
    h = env.h[env.exists.any(axis=1)]
    if not h.size:
        return f"for this failure it holds no manoeuvre at any of its altitudes ({env.h[0]:.0f}-{env.h[-1]:.0f} m)"
    return (f"for this failure it holds manoeuvres at {', '.join(f'{x:.0f}' for x in h)} m of its altitudes "
            f"({', '.join(f'{x:.0f}' for x in env.h)} m)")


def _flown_with(refs: list[Schedule], t) -> np.ndarray:
    """Which of the schedules ``refs`` (in the order they were taken) was flown at each time
    ``t``: a schedule is flown from its first node until the next one's (a later one from a time
    within 1e-9 s of its start)."""
    starts = np.array([r.t[0] for r in refs])
    return np.clip(np.searchsorted(starts, np.asarray(t, float) + 1e-9, side="right") - 1, 0, len(refs) - 1)


def _corrections(loop: ClosedLoop, S: np.ndarray, refs: list[Schedule]) -> Corrections:
    """The outer loops' corrections at every flown sample ``S``, each under the schedule it was
    flown with (:func:`_flown_with`, as the tracking error's reference in _finish)."""
    which = _flown_with(refs, S[:, 0])
    parts = [(np.flatnonzero(which == i), loop.corrections(S[which == i], refs[i])) for i in np.unique(which)]
    order = np.argsort(np.concatenate([k for k, _ in parts]))
    return Corrections(*(np.concatenate([getattr(c, f.name) for _, c in parts])[order] for f in fields(Corrections)))


def verdict_of(klass, reason, a: dict, t_refused: float, criteria) -> tuple[str, str]:
    """The flight's class and reason from its assessment ``a`` (:func:`assess_flight`): flown
    safely (``criteria()`` lists the margins) or unsafe; a refusal (``klass``) stays one, unless
    the aircraft had already flown unsafely before it was refused (at ``t_refused``): then it is
    unsafe, with the refusal after."""
    if klass is None:
        return (FLOWN_SAFELY, criteria()) if a["verdict"] == "flyable" else (UNSAFE, a["verdict"])
    if a["sim_first_event_s"] is not None and a["sim_first_event_s"] < t_refused:
        return UNSAFE, f"{a['verdict']}; and later {reason}"
    return klass, reason


def _criteria_met(a: dict, clearance, aircraft) -> str:
    """The reason of a flight flown safely: each criterion with its margin."""
    td = a["sim_touchdown_error_m"]
    cl = a["sim_min_clearance_m"]
    return (f"touchdown {td['along']:+.0f} m along and {td['lateral']:+.0f} m across the threshold (limits "
            f"{TOUCHDOWN_ALONG_M:.0f} m, {TOUCHDOWN_LATERAL_M:.0f} m); least clearance flown outside the approach "
            + ("zone -" if cl is None else f"zone {cl:.1f} m (required {clearance.h_cl:.1f} m, to "
                                           f"{CLEARANCE_TOL_M:g} m)")
            + f"; largest alpha {a['sim_max_alpha_deg']:.1f} deg (limit "
            f"{np.rad2deg(aircraft.trim_limits['alpha'][1]):.1f}), largest bank {a['sim_max_phi_deg']:.1f} deg "
            f"(limit {np.rad2deg(aircraft.trim_limits['phi'][1]):.0f}); every control within its travel")


def check_commanded(res: PlanResult, problem, trimmer) -> dict:
    """The dense checks of every segment as it was commanded in flight (terrain, estimated
    envelope, re-trim) and of the transitions between its manoeuvres
    (:mod:`planner.transitions`), on top of the flight's verdict."""
    from planner.verify import verify

    from planner.transitions import check_transitions

    if not res.solutions:
        return {}
    try:
        c = verify(problem, res.envelope, res.solutions, trimmer).as_dict()
    except ValueError as exc:                        # a commanded path left the terrain data
        return {"commanded_check_error": str(exc)}
    c.update(check_transitions(trimmer, res.histories).as_dict())
    return {f"commanded_{k}": v for k, v in c.items()}
