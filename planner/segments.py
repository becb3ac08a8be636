"""The real-time pieces of a piecewise plan: segments (role ``SEGMENT``) and the approach
(role ``APPROACH``), each planned along a stretch of the guide (:mod:`planner.guide`).

A *leg* (:class:`Leg`) is what one piece is asked: from where the aircraft will be (its state,
the plan clock, the manoeuvre it flies then) along the guide's stretch ``t_guide`` ..
``t_guide_end``. A segment ends within a window about the guide's altitude one step lower
(:func:`end_window`), its end free and pulled toward the guide's point there by the terminal
cost; the approach ends exactly at the runway threshold (on the landing heading, if the runway
has one). Each piece tries its NLPs coarse to fine (:meth:`Piece.plan`): the first from the
guide's stretch, each later one from the previous solution, until one solves and passes the
dense check between its nodes: the terrain with the role's clearance buffer, and (but for the
finest) the estimated envelope. The finest NLP's path is repaired where it comes below the buffer,
and fails if it stays there (:meth:`Piece._clear`). Last, every manoeuvre of the piece is re-trimmed,
and a piece with one that does not trim is repaired, or fails (:meth:`Piece._trimmed`,
:mod:`planner.trimmable`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.collocation import Mesh
from planner.dense import CLEARANCE_TOL_M, bad_intervals, clearance_margin, flown_path_mismatch
from planner.guess import moved_to
from planner.ocp import OCP, Problem, Runway, Solution, Target
from planner.roles import APPROACH, SEGMENT, Role
from planner.trimmable import TRIM_REPAIRS

W_POSITION = 50.0      # terminal weight on squared distance to the guide [1/km^2] (altitude counted 10x)
W_HEADING = 20.0       # terminal weight on 1 - cos(heading error)
# A piece may take from 0.3 to 3 times its guide stretch's time, plus 10 s: an aircraft flown
# slower (or faster) than the guide, or a short stretch, must still find its end.
DURATION_RANGE = (0.3, 3.0)
DURATION_PAD_S = 10.0
# The first manoeuvre of a piece is within udot_max times half its first node interval (at the
# guide's pace) of the manoeuvre flown at its start: continuity across the switch.
FIRST_CONTROL_SPAN = 0.5
SEGMENT_INTERVALS = (1, 2, 3)   # a segment's meshes, coarse to fine: 1, 2, 3 intervals of segment_nodes ...
SEGMENT_INTERVAL_S = 50.0       # ... from one interval per 50 s of its guide stretch (as the approach's)
# A mesh whose manoeuvres, blended node to node as the controller flies them, fly further than this
# from its polynomial path (planner.dense.flown_path_mismatch) is refined; the finest is taken as it is
PATH_TOL_M = 30.0
END_BELOW, END_ABOVE = 0.5, 0.1  # a segment ends from END_BELOW drops below the guide's step to END_ABOVE above
APPROACH_INTERVAL_S = 50.0       # approach mesh: one interval per 50 s of the approach (manoeuvres ~10 s apart) ...
APPROACH_INTERVALS = (2, 12)     # ... at least 2 (a turn and a levelling), at most 12 (a solve within its deadline)
APPROACH_REFINE = 1.5            # the approach's fallback mesh: 1.5 times as many intervals
# A piece's path must keep the clearance and its role's buffer between its nodes too, as at them.
# Where the finest mesh's does not, the leg is solved again, warm, on that mesh's repair NLP (built
# when first needed), with the worst point of each such interval constrained as a node is; up to
# REPAIRS times, with REPAIR_POINTS points in all. A path still below is a failed piece, never a flown one.
REPAIRS = 3
REPAIR_POINTS = 4


@dataclass(frozen=True, eq=False)
class Leg:
    """What one piece is asked: start ``state`` (x, y, h, psi), plan clock ``t0`` [s] there, the
    manoeuvre ``u0`` (V, gamma, psidot) flown there (None: free), and the guide's stretch."""

    state: np.ndarray
    t0: float
    u0: np.ndarray | None
    guide: Solution
    t_guide: float
    t_guide_end: float
    runway: Runway
    final: bool

    @property
    def duration(self) -> float:
        """The guide's time for the stretch [s] (at least 1 s)."""
        return max(self.t_guide_end - self.t_guide, 1.0)

    @property
    def aim(self) -> np.ndarray:
        """The guide's state at the stretch's end."""
        return self.guide.states_at([self.t_guide_end])[0]

    def guess_on(self, ocp: OCP, previous: Solution | None):
        """The guess on ``ocp``'s mesh: the guide's stretch moved to start at the leg's state (or
        ``previous``, a coarser solution of the same leg)."""
        tau = (ocp.mesh.tau_states + 1) / 2
        if previous is None:
            d = self.duration
            Xg, Ug = self.guide.states_at(self.t_guide + tau * d), self.guide.controls_at(self.t_guide + tau[:-1] * d)
            # a segment's (free end): moved to start where the aircraft is (planner.guess.moved_to: the
            # same manoeuvres, flown from there). With only its first node moved, a start 20 m above
            # the guide was a defect of 0.5 (scaled) in the first interval, and IPOPT's first steps
            # took paper.toml's segment 28 into a loop: 329 iterations and 122 s for a 43 s stretch.
            # The approach's end is fixed at the threshold, and a rigid move would take it away (1 deg
            # of heading is 120 m at 7 km): its offset fades from the start to none at the end. The
            # heading's whole turns do not fade: the flown heading and the guide's can be a turn apart
            # (each counts its own), and a faded 2 pi was a heading drift that no turn rate of the guess
            # flies (paper.toml's approach began 3.14 from feasible and took 216 iterations)
            if self.final:
                Xg[:, 3] += 2 * np.pi * np.round((self.state[3] - Xg[0, 3]) / (2 * np.pi))
                Xg += (1.0 - tau)[:, None] * (self.state - Xg[0])
            else:
                Xg = moved_to(Xg, self.state)
            return Xg, Ug, self.t0 + d
        span = previous.tf - previous.t0
        return (previous.states_at(previous.t0 + tau * span), previous.controls_at(previous.t0 + tau[:-1] * span),
                previous.tf)


def end_window(drop: float, h_now: float, h_target: float) -> tuple[float, float]:
    """A segment ends within -drop/2 .. +drop/10 of the guide's altitude step, never above
    where it starts (and at most drop/2 below that, should it already be under the step)."""
    hi = min(h_now, h_target + END_ABOVE * drop)
    return min(h_target, hi) - END_BELOW * drop, hi


class Piece:
    """A real-time piece's NLPs (``nodes`` LGR nodes per interval, kept per number of intervals),
    coarse to fine, and how a leg is solved on them."""

    role: Role

    def __init__(self, problem: Problem, nodes: int):
        self.problem, self.nodes = problem, nodes
        self._ocps: dict[int, OCP] = {}
        self._repairs: dict[Mesh, OCP] = {}

    def ocp(self, intervals: int) -> OCP:
        """The NLP on ``intervals`` intervals, built when first asked for."""
        if intervals not in self._ocps:
            self._ocps[intervals] = OCP(self.problem, Mesh.uniform(intervals, self.nodes), self.role)
        return self._ocps[intervals]

    def intervals(self, leg: Leg) -> tuple[int, ...]:
        """The meshes to try for ``leg``, coarse to fine, as numbers of intervals."""
        raise NotImplementedError

    def bounds(self, ocp: OCP, leg: Leg):
        raise NotImplementedError

    def target(self, leg: Leg) -> Target:
        raise NotImplementedError

    def _bounds(self, ocp: OCP, leg: Leg, **end):
        d = leg.duration
        return ocp.bounds(leg.state, leg.runway if leg.final else None, t0=leg.t0,
                          tf_range=(leg.t0 + DURATION_RANGE[0] * d, leg.t0 + DURATION_RANGE[1] * d + DURATION_PAD_S),
                          u0=leg.u0, u0_dt=FIRST_CONTROL_SPAN * d * (ocp.mesh.tau[1] - ocp.mesh.tau[0]) / 2, **end)

    def plan(self, leg: Leg) -> Solution:
        """The leg on each NLP in turn until one solves, its dense path keeps the clearance
        and the role's buffer (:meth:`_deficit`) and stays in the estimated envelope, and its
        manoeuvres fly its path (to :data:`PATH_TOL_M`; the finest NLP's as they are). The last
        NLP's path is repaired where it comes below the buffer (:meth:`_clear`); its envelope is
        left to the plan's verification. The last solution is returned, successful or not. A solve
        stopped by its deadline without a usable iterate
        never seeds the next (:attr:`planner.ocp.Solution.timed_out_failed`)."""
        chain = self.intervals(leg)
        sol = None
        for i, k in enumerate(chain):
            ocp = self.ocp(k)
            lbx, ubx = self.bounds(ocp, leg)
            sol = self._solve(ocp, lbx, ubx, leg, None if sol is None or sol.timed_out_failed else sol)
            if sol.success and not bad_intervals(self.problem, sol).size and self._deficit(sol)[0] <= CLEARANCE_TOL_M \
                    and (i == len(chain) - 1 or flown_path_mismatch(sol, self.problem.wind) <= PATH_TOL_M):
                return self._trimmed(ocp, lbx, ubx, leg, sol)
            if sol.success and i == len(chain) - 1:
                sol = self._clear(ocp, lbx, ubx, leg, sol)
                return self._trimmed(ocp, lbx, ubx, leg, sol) if sol.success else sol
        return sol

    def _trimmed(self, ocp: OCP, lbx, ubx, leg: Leg, sol: Solution) -> Solution:
        """``sol`` if every manoeuvre trims the impaired aircraft (the problem's
        :class:`planner.trimmable.TrimCheck`); otherwise solved again, warm, with the cuts that
        make them trim, and cleared of the terrain again (:meth:`_clear`), up to
        :data:`planner.trimmable.TRIM_REPAIRS` times; still untrimmed, or without a cut: failed."""
        check = self.problem.trim_check
        if check is None:
            return sol
        cuts: list = []
        for attempt in range(TRIM_REPAIRS + 1):
            bad = check.untrimmed(sol)
            if not bad:
                return sol
            first = bad[0].describe()
            if attempt == TRIM_REPAIRS:
                break
            new = [check.cut(b) for b in bad]
            if any(c is None for c in new):
                none = next(b for b, c in zip(bad, new) if c is None)
                return replace(sol, success=False, status=f"{len(bad)} manoeuvre(s) do not trim the impaired "
                                                          f"aircraft, and no nearby one does for {none.describe()}")
            cuts += new
            lbx, ubx = ocp.cut(lbx, ubx, cuts)
            nxt = self._solve(ocp, lbx, ubx, leg, sol)
            if nxt.success:
                nxt = self._clear(ocp, lbx, ubx, leg, nxt)
            if not nxt.success:
                return replace(nxt, status=f"{nxt.status} (repairing {len(bad)} manoeuvre(s) that do not trim "
                                           f"the impaired aircraft; first: {first})")
            sol = replace(nxt, trim_cuts=tuple(cuts))
        return replace(sol, success=False, status=f"{len(bad)} manoeuvre(s) do not trim the impaired aircraft after "
                                                  f"{TRIM_REPAIRS} repairs (first: {first})")

    def _solve(self, ocp: OCP, lbx, ubx, leg: Leg, previous: Solution | None, repair=None) -> Solution:
        return ocp.solve(lbx, ubx, leg.guess_on(ocp, previous), target=self.target(leg), t0=leg.t0,
                         heading=leg.runway.heading if leg.final else None, end_fixed=leg.final, repair=repair)

    def repair_ocp(self, ocp: OCP) -> OCP:
        """``ocp``'s twin with :data:`REPAIR_POINTS` repair points (:class:`planner.ocp.OCP`), built
        when first asked for (mid-flight: its build counts in the piece's planning time)."""
        if ocp.mesh not in self._repairs:
            self._repairs[ocp.mesh] = OCP(self.problem, ocp.mesh, self.role, repair_points=REPAIR_POINTS)
        return self._repairs[ocp.mesh]

    def _deficit(self, sol: Solution) -> tuple[float, np.ndarray, np.ndarray]:
        """How far [m] ``sol``'s dense path comes below the required clearance plus the role's
        buffer, over the highest terrain within its lateral buffer (both tapered as the NLP's,
        :class:`planner.ocp.OCP`), and the dense times and margins.
        The buffer is for the tracking error, which does not care whether a node is near. Before
        its first free node a piece need only be no lower than its fixed start (in flight, where
        the aircraft is: it may be inside the buffer, and no plan can move it)."""
        t, X, _ = sol.dense()
        cl = self.problem.clearance
        taper = cl.required(X[:, 0], X[:, 1]) / cl.h_cl if cl.h_cl > 0 else 1.0
        above = clearance_margin(self.problem, X, self.role.lateral_buffer_m * taper)
        need = self.role.clearance_buffer_m(self.problem.tracking_buffer_m) * taper * np.ones_like(above)
        first = t < sol.t[1]
        need[first] = np.minimum(need[first], above[0])
        margin = above - need
        return -float(margin.min()), t, margin

    def _clear(self, ocp: OCP, lbx, ubx, leg: Leg, sol: Solution) -> Solution:
        """``sol`` (the finest NLP's) if its dense path keeps the clearance and its buffer;
        otherwise solved again with the worst points constrained (:data:`REPAIRS`); still below: failed."""
        taus: list[float] = []
        for attempt in range(REPAIRS + 1):
            deficit, t, margin = self._deficit(sol)
            if deficit <= CLEARANCE_TOL_M:
                return sol
            if attempt == REPAIRS or len(taus) >= REPAIR_POINTS:
                break
            tau = sol.tau_of(t)
            interval = sol.mesh.interval_of(tau)
            worst = []                        # the deepest point of each cutting interval, deepest first
            for i in np.unique(interval[margin < -CLEARANCE_TOL_M]):
                j = np.flatnonzero(interval == i)
                k = j[np.argmin(margin[j])]
                worst.append((margin[k], tau[k]))
            taus += [w for _, w in sorted(worst)][: REPAIR_POINTS - len(taus)]
            weights = ocp.mesh.interpolate_states(np.eye(ocp.n + 1), np.array(taus))
            nxt = self._solve(self.repair_ocp(ocp), lbx, ubx, leg, sol, weights)
            if not nxt.success:
                return replace(nxt, status=f"{nxt.status} (repairing a path that came {deficit:.0f} m below the "
                                           "terrain clearance and its buffer between its nodes)")
            sol = nxt
        return replace(sol, success=False, status=f"the path comes {deficit:.0f} m below the terrain clearance and "
                                                  f"its buffer between its nodes after {attempt} repairs")


class Segments(Piece):
    """The segments' NLPs (role ``SEGMENT``): :data:`SEGMENT_INTERVALS` intervals of ``nodes``
    nodes, all built now (built mid-flight, the finer ones would cost a segment 0.1 s)."""

    role = SEGMENT

    def __init__(self, problem: Problem, nodes: int, drop_m: float):
        super().__init__(problem, nodes)
        self.drop = drop_m
        for k in SEGMENT_INTERVALS:
            self.ocp(k)

    def intervals(self, leg: Leg) -> tuple[int, ...]:
        first = int(np.clip(np.ceil(leg.duration / SEGMENT_INTERVAL_S), 1, len(SEGMENT_INTERVALS)))
        return SEGMENT_INTERVALS[first - 1:]

    def bounds(self, ocp: OCP, leg: Leg):
        return self._bounds(ocp, leg, final_h=end_window(self.drop, leg.state[2], leg.aim[2]), final_free=True)

    def target(self, leg: Leg) -> Target:
        a = leg.aim
        return Target(a[0], a[1], a[2], a[3], W_POSITION, W_HEADING)


class Approach(Piece):
    """The approach's NLPs (role ``APPROACH``): one interval per :data:`APPROACH_INTERVAL_S` of the
    approach, then :data:`APPROACH_REFINE` times as many, of ``nodes`` nodes; each built when first
    needed (the build counts in the approach's time) and kept."""

    role = APPROACH

    def intervals(self, leg: Leg) -> tuple[int, ...]:
        m = int(np.clip(np.ceil(leg.duration / APPROACH_INTERVAL_S), *APPROACH_INTERVALS))
        return m, int(np.ceil(APPROACH_REFINE * m))

    def bounds(self, ocp: OCP, leg: Leg):
        return self._bounds(ocp, leg)

    def target(self, leg: Leg) -> Target:
        a = leg.aim             # weights zero: the end is fixed at the threshold; psi, the landing heading
        return Target(a[0], a[1], a[2], a[3])
