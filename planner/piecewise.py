"""Piecewise real-time planning (paper §III.B), guided so that it always reaches the runway.

The paper plans greedily, segment by segment (each a fixed altitude loss, few nodes, a
terminal cost toward the runway), which can wander and ends up 25 % costlier than the
one-piece optimum. Here a coarse whole-path *guide* is solved first (the one-piece problem
on a 20-node mesh: a fraction of a second); each segment then starts where the last ended
(warm-started from the guide) and ends at the guide's altitude one step lower, with a
terminal cost on the distance to the guide's position and heading there. The guide is a
cost-to-go: following it keeps the sum of segment costs close to the one-piece optimum, and
the last segment ends exactly at the runway threshold. Segments are capped in duration so
that level stretches of the guide are split too.

``stream()`` yields segment k + 1 while the consumer flies segment k, and records each
segment's planning time against its traverse time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from planner.collocation import Mesh
from planner.ocp import OCP, WALL_S, Problem, Runway, Solution, State
from planner.onepiece import NoSafeTrajectory, OnePiece

W_POSITION = 50.0      # terminal weight on squared distance to the guide [1/km^2] (altitude counted 10x)
W_HEADING = 20.0       # terminal weight on 1 - cos(heading error)
FINAL_INTERVAL_S = 50.0  # approach mesh: one collocation interval per 50 s of the approach


@dataclass(frozen=True)
class Segment:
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


def running_cost(problem: Problem, sol: Solution) -> float:
    """int u^T R u dt of a solution (without terminal costs)."""
    R = problem.weights.array()
    L = (sol.U**2 * R).sum(axis=1)
    return float((sol.tf - sol.t0) / 2 * sol.mesh.weights @ L)


class Piecewise:
    """Segment-by-segment planner; the segment NLP is built once and reused."""

    def __init__(self, problem: Problem, drop_m: float = 200.0, nodes: int = 5, max_segment_s: float = 150.0,
                 guide_nodes: int = 20, degree: int = 4, guide_refine: int = 3):
        self.problem, self.drop, self.max_s = problem, drop_m, max_segment_s
        self.mesh = Mesh.uniform(1, nodes)
        t = time.perf_counter()
        self.seg_ocp = OCP(problem, self.mesh, terminal_cost=True)
        # the finer segment NLP too, now: built mid-flight it would cost one segment 0.1 s
        self._fine_ocp = OCP(problem, Mesh.uniform(2, nodes), terminal_cost=True)
        self._finest_ocp = OCP(problem, Mesh.uniform(3, nodes), terminal_cost=True)
        self._final_ocps: dict[int, OCP] = {}
        self.build_s = time.perf_counter() - t
        self.onepiece = OnePiece(problem, degree, flown=True)      # the guide: flown-plan settings
        self.guide_nodes, self.guide_refine = guide_nodes, guide_refine

    def _final(self, duration: float) -> tuple:
        """The approach NLPs, as builders: one interval per ``FINAL_INTERVAL_S`` of the approach
        (then 1.5 times as many), so that its manoeuvres stay ~10 s apart however long it is.
        Each is built when first needed; the build counts in the approach segment's time."""
        m = int(np.clip(np.ceil(duration / FINAL_INTERVAL_S), 2, 12))

        def build(k: int) -> OCP:
            if k not in self._final_ocps:
                self._final_ocps[k] = OCP(self.problem, Mesh.uniform(k, self.mesh.degrees[0]), terminal_cost=True,
                                          max_wall_s=WALL_S["approach"])
            return self._final_ocps[k]

        return (lambda: build(m)), (lambda: build(int(np.ceil(1.5 * m))))

    def _dense_ok(self, sol: Solution) -> bool:
        """Between its nodes too, the segment clears the terrain and stays in the estimated envelope."""
        return not self.onepiece.bad_intervals(sol).size

    def guide_guesses(self, start: State, runway: Runway, V0: float):
        """The guide's guesses, in order, as (name, nodes, make): one loop turning the envelope's
        way; a spiral at the envelope's turn radius (an aircraft that turns one way only, tightly,
        loses its height where it is); one loop the other way."""
        op = self.onepiece
        sign, rate = op.turn(start.h)
        loops = max(1.0, (start.h - runway.h) / np.tan(np.deg2rad(3.5))
                    / (2 * np.pi * V0 / max(rate, np.deg2rad(1.0))))
        spiral_nodes = int(np.clip(8 * np.ceil(loops) + self.guide_nodes, 2 * self.guide_nodes, 160))
        return (("one loop turning the envelope's way", self.guide_nodes, lambda: op.first_guess(start, runway, V0)),
                ("a spiral at the envelope's turn radius", spiral_nodes,
                 lambda: op.first_guess(start, runway, V0, spiral=True)),
                ("one loop the other way", self.guide_nodes, lambda: op.first_guess(start, runway, V0, -sign)))

    def guide(self, start: State, runway: Runway, V0: float) -> Solution:
        """The whole-path guide: each guess of :meth:`guide_guesses` in turn (the first one also
        on twice the nodes), every solve within its deadline; refused only when all fail."""
        op = self.onepiece
        tried = []
        sol = None
        for name, nodes, make in self.guide_guesses(start, runway, V0):
            sol, _ = op.solve_mesh(op.mesh(nodes), start, runway, make())
            if not sol.success and not tried:
                sol, _ = op.solve_mesh(op.mesh(2 * nodes), start, runway, make() if sol.timed_out_failed else sol)
            if sol.success:
                break
            tried.append(f"{name} ({sol.status})")
        if not sol.success:
            raise NoSafeTrajectory("no safe trajectory: no descent to the runway within the estimated envelope and "
                                   "the terrain clearance was found from " + "; ".join(tried))
        # a coarse guide cuts kilometres into hills between its nodes, and segments that follow
        # it get cornered on the slope: split its cutting intervals as the one-piece solve does
        # (the segments themselves are checked against the envelope between their nodes)
        return op.refine(sol, start, runway, self.guide_refine, envelope=False)

    def _final_h(self, h_now: float, h_target: float) -> tuple[float, float]:
        """A segment ends within -drop/2 .. +drop/10 of the guide's altitude step, never above
        where it starts (and at most drop/2 below that, should it already be under the step)."""
        hi = min(h_now, h_target + 0.1 * self.drop)
        return min(h_target, hi) - 0.5 * self.drop, hi

    def _target_time(self, guide: Solution, t_now: float, h_now: float) -> float:
        """Guide time where its altitude is one drop below h_now (capped in duration)."""
        ts = np.linspace(t_now, guide.tf, 400)
        hs = guide.states_at(ts)[:, 2]
        below = np.flatnonzero(hs <= h_now - self.drop)
        t_end = ts[below[0]] if below.size else guide.tf
        return min(t_end, t_now + self.max_s, guide.tf)

    def stream(self, start: State, runway: Runway, V0: float = 60.0, guide: Solution | None = None,
               u0: np.ndarray | None = None) -> Iterator[Segment]:
        """Segments in flight order. The guide has its own clock ``tg``: each segment aims at
        the guide's point one altitude step below the one it last aimed at, so that flying a
        segment faster or slower than the guide never desynchronises the two.

        In flight, the consumer sends the state the aircraft is predicted to have at the switch
        (``gen.send((x, y, h, psi))``, the manoeuvre it flies then as a 5th to 7th entry V, gamma,
        psidot): the next segment starts there instead of at the planned end. ``u0`` is the
        manoeuvre flown at the start (the hold): the first segment begins near it."""
        t_start = time.perf_counter()
        guide = guide or self.guide(start, runway, V0)
        state, t_now, tg, k = start.array(), 0.0, 0.0, 0
        u_last = None if u0 is None else np.asarray(u0, float)   # the next segment starts near it
        replanned = False
        # the guide and the segment NLPs' construction count toward the first segment
        first_plan = time.perf_counter() - t_start + self.build_s
        while True:
            t0 = time.perf_counter()
            tg_end = self._target_time(guide, tg, state[2])
            h_left = guide.states_at([tg_end])[0][2] - guide.X[-1, 2]
            # the approach to the threshold is one segment, on its own mesh: a short last
            # piece would have to dive at the runway from wherever the previous one ended
            final = tg_end >= guide.tf - 1e-6 or h_left < 2 * self.drop or guide.tf - tg_end < self.max_s
            if final:
                tg_end = guide.tf
            dur = max(tg_end - tg, 1.0)
            target = guide.states_at([tg_end])[0]
            params = np.r_[target[:4], 0.0 if final else W_POSITION, 0.0 if final else W_HEADING, t_now]
            sol = None
            chain = self._final(dur) if final else (lambda: self.seg_ocp, lambda: self._fine_ocp,
                                                    lambda: self._finest_ocp)
            for i, make in enumerate(chain):
                ocp, last = make(), i == len(chain) - 1
                tau = (ocp.mesh.tau_states + 1) / 2
                if sol is None or sol.timed_out_failed:
                    Xg, Ug = guide.states_at(tg + tau * dur), guide.controls_at(tg + tau[:-1] * dur)
                    Xg[0] = state
                    tf0 = t_now + dur
                else:            # the coarse segment cut terrain or failed: refine from it
                    Xg, Ug, tf0 = sol.states_at(sol.t0 + tau * (sol.tf - sol.t0)), sol.controls_at(
                        sol.t0 + tau[:-1] * (sol.tf - sol.t0)), sol.tf
                lbx, ubx = ocp.bounds(state, runway if final else None, t0=t_now,
                                      tf_range=(t_now + 0.3 * dur, t_now + 3.0 * dur + 10.0),
                                      final_h=None if final else self._final_h(state[2], target[2]),
                                      final_free=not final, u0=u_last,
                                      u0_dt=0.5 * dur * (ocp.mesh.tau[1] - ocp.mesh.tau[0]) / 2)
                sol = ocp.solve(lbx, ubx, (Xg, Ug, tf0), params=params, t0=t_now,
                                heading=runway.heading if final else None, end_fixed=final)
                if sol.success and (last or self._dense_ok(sol)):
                    break
            if not sol.success and not replanned:
                # recovery: a fresh guide from where the aircraft is now, then carry on
                V_now = u_last[0] if u_last is not None else guide.controls_at([tg])[0, 0]
                guide = self.guide(State(*state), runway, float(np.clip(V_now, *self.problem.envelope.V_bounds)))
                tg, replanned = 0.0, True
                continue
            if not sol.success:
                raise NoSafeTrajectory(f"no safe trajectory: segment {k} failed ({sol.status})")
            replanned = False
            plan_s = time.perf_counter() - t0 + (first_plan if k == 0 else 0.0)
            seg = Segment(k, sol, plan_s, sol.tf - sol.t0, final, running_cost(self.problem, sol))
            flown = yield seg
            if final:
                return
            state, t_now, tg, k = sol.X[-1].copy(), sol.tf, tg_end, k + 1
            u_last = sol.U[-1].copy()
            if flown is not None:              # in flight: start from where the aircraft will be
                flown = np.asarray(flown, float)
                state = flown[:4].copy()
                if len(flown) >= 7:
                    u_last = flown[4:7].copy()

    def plan(self, start: State, runway: Runway, V0: float = 60.0) -> list[Segment]:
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
