"""Piecewise real-time planning (paper §III.B), guided so that it always reaches the runway.

The paper plans greedily, segment by segment (each a fixed altitude loss, few nodes, a
terminal cost toward the runway), which can wander and ends up 25 % costlier than the
one-piece optimum. Here a coarse whole-path *guide* (:mod:`planner.guide`) is solved first;
each *segment* (:mod:`planner.segments`) then starts where the last ended (or where the
aircraft is predicted to be, in flight) and ends at the guide's altitude one step lower, with
a terminal cost on the distance to the guide's position and heading there. The guide is a
cost-to-go: following it keeps the sum of segment costs close to the one-piece optimum. The
*approach*, the last piece, ends exactly at the runway threshold. Segments are capped in
duration so that level stretches of the guide are split too.

``stream()`` yields segment k + 1 while the consumer flies segment k, and records each
segment's planning time against its traverse time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Iterator

import numpy as np

from planner.guide import Guide
from planner.ocp import Problem, Runway, Solution, State, running_cost
from planner.options import PlannerOptions
from planner.refusal import NoSafeTrajectory, bare_reason
from planner.segments import APPROACH_INTERVALS, SEGMENT_INTERVALS, Approach, Leg, Segments

MAX_SEGMENT_S = 150.0     # a segment follows at most this long a stretch of the guide (level stretches split)
GUIDE_SAMPLES = 400       # the guide is searched for a segment's end altitude at this many times
# the rest of the guide is one approach when it ends within MAX_SEGMENT_S or loses less than
# APPROACH_DROPS segment drops: a short last piece would have to dive at the runway
APPROACH_DROPS = 2.0


@dataclass(frozen=True)
class Segment:
    """One planned piece: its solution, planning time [s] and the time it takes to fly [s]."""

    index: int
    solution: Solution
    plan_s: float
    traverse_s: float
    final: bool
    running_cost: float

    @property
    def realtime(self) -> bool:
        """Planned faster than the previous segment takes to fly (the real-time condition)."""
        return self.plan_s < self.traverse_s


@dataclass(frozen=True, eq=False)
class Again:
    """Sent to :meth:`Piecewise.stream` in place of the switch state: the segment it yielded was
    ready too late to be flown from where it starts. Its leg is planned again from ``state``
    (x, y, h, psi[, V, gamma, psidot]), the state predicted at a later switch."""

    state: np.ndarray


@dataclass(frozen=True, eq=False)
class Progress:
    """Where the stream is: the next segment's start ``state`` (x, y, h, psi), on the plan's
    clock ``t`` [s], at the guide's time ``t_guide`` [s] it aims from, the manoeuvre ``u``
    flown there (None: free), and the segment's index. Two clocks: flying a segment faster or
    slower than the guide never desynchronises the two, since each segment aims one altitude
    step below the guide point the last one aimed at."""

    state: np.ndarray
    t: float
    t_guide: float
    u: np.ndarray | None
    index: int = 0

    def after(self, sol: Solution, t_guide: float, flown=None) -> "Progress":
        """The next segment's start: the planned end of ``sol``, or in flight the state ``flown``
        (x, y, h, psi[, V, gamma, psidot]) the aircraft is predicted to have at the switch."""
        state, u = sol.X[-1].copy(), sol.U[-1].copy()
        if flown is not None:
            flown = np.asarray(flown, float)
            state = flown[:4].copy()
            if len(flown) >= 7:
                u = flown[4:7].copy()
        return Progress(state, sol.tf, t_guide, u, self.index + 1)


class Piecewise:
    """The piecewise planner: its guide, segments and approach for one problem, the segment NLPs
    built once (:attr:`build_s`) and reused."""

    def __init__(self, problem: Problem, options: PlannerOptions = PlannerOptions()):
        self.problem, self.options = problem, options
        self.drop = options.segment_drop_m
        t = time.perf_counter()
        self.segments = Segments(problem, options.segment_nodes, self.drop)     # built now: they are flown first
        self.build_s = time.perf_counter() - t
        self.approach = Approach(problem, options.segment_nodes)
        self.guide = Guide(problem, options.degree)

    def prebuild(self) -> None:
        """Build the NLPs a flight plans on first (issue 12): the guide's first mesh and its retry
        on twice the nodes, each segment mesh's repair NLP and every approach's first mesh (the
        segments' own are built with the planner). Built before the failure on another failure's
        envelope, they serve the failure's plan (:mod:`planner.ocp` shares NLPs by structure); the
        rest are built when first needed."""
        ms = self.guide.meshes
        for nodes in (self.guide.nodes, 2 * self.guide.nodes):
            ms.ocp(ms.mesh(nodes))
        for k in SEGMENT_INTERVALS:
            self.segments.repair_ocp(self.segments.ocp(k))
        for m in range(APPROACH_INTERVALS[0], APPROACH_INTERVALS[1] + 1):
            self.approach.ocp(m)

    def leg(self, guide: Solution, at: Progress, runway: Runway) -> Leg:
        """The next piece's leg: to the guide's time one drop below ``at``'s altitude (capped in
        duration), or the approach, to the threshold."""
        ts = np.linspace(at.t_guide, guide.tf, GUIDE_SAMPLES)
        below = np.flatnonzero(guide.states_at(ts)[:, 2] <= at.state[2] - self.drop)
        t_end = min(ts[below[0]] if below.size else guide.tf, at.t_guide + MAX_SEGMENT_S, guide.tf)
        h_left = guide.states_at([t_end])[0][2] - guide.X[-1, 2]
        final = (t_end >= guide.tf - 1e-6 or h_left < APPROACH_DROPS * self.drop
                 or guide.tf - t_end < MAX_SEGMENT_S)
        return Leg(at.state, at.t, at.u, guide, at.t_guide, guide.tf if final else t_end, runway, final)

    def _solve(self, leg: Leg) -> Solution:
        return (self.approach if leg.final else self.segments).plan(leg)

    def stream(self, start: State, runway: Runway, V0: float, guide: Solution | None = None,
               u0: np.ndarray | None = None, first_index: int = 0) -> Iterator[Segment]:
        """Segments in flight order, from ``start`` at about ``V0`` [m/s] (the guide's first guess).

        In flight, the consumer sends the state the aircraft is predicted to have at the switch
        (``gen.send((x, y, h, psi))``, the manoeuvre it flies then as a 5th to 7th entry V, gamma,
        psidot): the next segment starts there instead of at the planned end; sending
        :class:`Again` plans the segment just yielded once more, from a later state. ``u0`` is the
        manoeuvre flown at the start (the hold): the first segment begins near it. A segment
        that fails is tried once more along a fresh guide from its start; failing again, the
        stream raises :class:`NoSafeTrajectory`, naming the segment by its index in the flight
        (``first_index``: that of the stream's first segment, where a flight plans anew)."""
        t_start = time.perf_counter()
        guide = guide or self.guide.solve(start, runway, V0)
        at = Progress(start.array(), 0.0, 0.0, None if u0 is None else np.asarray(u0, float), first_index)
        # the guide and the segment NLPs' construction count toward the first segment
        first_plan = time.perf_counter() - t_start + self.build_s
        while True:
            t0 = time.perf_counter()
            leg = self.leg(guide, at, runway)
            sol = self._solve(leg)
            if not sol.success:
                # recovery: a fresh guide from where the aircraft is now, at the speed it flies
                V_now = at.u[0] if at.u is not None else guide.controls_at([at.t_guide])[0, 0]
                try:
                    guide = self.guide.solve(State(*at.state), runway,
                                             float(np.clip(V_now, *self.problem.envelope.V_bounds)))
                except NoSafeTrajectory as exc:
                    raise NoSafeTrajectory(f"no safe trajectory: segment {at.index} failed ({sol.status}), and "
                                           f"the fresh guide from its start: {bare_reason(exc)}") from exc
                at = replace(at, t_guide=0.0)
                leg = self.leg(guide, at, runway)
                sol = self._solve(leg)
                if not sol.success:
                    raise NoSafeTrajectory(f"no safe trajectory: segment {at.index} failed ({sol.status})")
            plan_s = time.perf_counter() - t0 + (first_plan if at.index == first_index else 0.0)
            first_plan = 0.0
            flown = yield Segment(at.index, sol, plan_s, sol.tf - sol.t0, leg.final, running_cost(self.problem, sol))
            if isinstance(flown, Again):         # the same leg, from further along
                state = np.asarray(flown.state, float)
                at = replace(at, state=state[:4].copy(), u=state[4:7].copy() if len(state) >= 7 else at.u)
                continue
            if leg.final:
                return
            at = at.after(sol, leg.t_guide_end, flown)

    def plan(self, start: State, runway: Runway, V0: float) -> list[Segment]:
        return list(self.stream(start, runway, V0))


def concatenate(segments: list[Segment]):
    """Node times, states and controls of a piecewise plan (segment joints not repeated)."""
    t, X, U = [], [], []
    for s in segments:
        t.append(s.solution.t_nodes)
        X.append(s.solution.X[:-1])
        U.append(s.solution.U)
    last = segments[-1].solution
    t.append(last.t[-1:])
    X.append(last.X[-1:])
    U.append(last.U[-1:])
    return np.concatenate(t), np.vstack(X), np.vstack(U)
