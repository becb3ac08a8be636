"""The planner's roles: what each NLP is for, and so how it is built and how long it may take.

Every NLP of the planner is an :class:`planner.ocp.OCP` on one mesh, built for one role:

==================  ==============  ============  =================  =========  =========
role                terminal cost   transitions   clearance buffer   safe tail  budget
==================  ==============  ============  =================  =========  =========
``ONE_PIECE``       no (end fixed)  no            5 m                none       120 s
``FLOWN_ONE_PIECE`` no (end fixed)  limited       tracking           none       120 s
``GUIDE``           no (end fixed)  limited       tracking           none       10 s
``SEGMENT``         yes (free end)  limited       tracking           60 s       3 s
``APPROACH``        yes (weights 0) limited       tracking           none       6 s
==================  ==============  ============  =================  =========  =========

"tracking": the scenario's ``[planner] tracking_buffer_m`` (default :data:`SEGMENT_BUFFER_M`, 30 m).

* ``ONE_PIECE``: the reference optimum of ``python -m planner --mode one-piece``, checked
  densely but not flown as planned. In the reserved envelope IPOPT crawls on its fine meshes with its
  default regularisation decay, so it is solved with the slow decay from the first try
  (``slow_decay``; measured in docs/planner.md).
* ``FLOWN_ONE_PIECE``: the one-piece plan that the main job flies (``--one-piece``).
* ``GUIDE``: the coarse whole-path plan that the segments follow (:mod:`planner.guide`).
* ``SEGMENT``: one real-time piece, its end free and pulled toward the guide by the terminal
  cost (:mod:`planner.segments`). Its *safe tail*: the last manoeuvre, held on from the end for
  60 s (as the aircraft flies it should the next segment be late, or fail), clears the terrain
  (:func:`planner.ocp.helix`). Without it a segment could end cornered on a hill's flank, where
  no next segment and no hold clears the hill (case 17 of the windy campaign).
* ``APPROACH``: the last piece, to the threshold: the segments' NLP with its end fixed at the
  runway and the terminal weights zero.

Plans that are flown as they come (every role but ``ONE_PIECE``) carry the manoeuvre
transition limits (:mod:`planner.transitions`), the larger clearance buffer, and the lateral
buffer: their clearance is kept over the highest terrain within :data:`LATERAL_BUFFER_M` sideways
(:mod:`planner.terrain`); every manoeuvre of a flown segment or approach trims the impaired
aircraft (:mod:`planner.trimmable`).
"""
from __future__ import annotations

from dataclasses import dataclass

SAFE_TAIL_S = 60.0           # a segment's last manoeuvre clears the terrain this long beyond its end: the hold's
                             # horizon (planner.hold), so that every segment ends where a hold exists
CLEARANCE_BUFFER_M = 5.0     # kept above the required clearance at the nodes, for the path between them
SEGMENT_BUFFER_M = 30.0      # the same for the plans that are flown: plus the tracking error of the 6-DoF
                             # aircraft (a few metres to tens); 30 m on the one-piece meshes leads IPOPT
                             # astray at 200+ nodes on the paper's terrain. The GTM's default; a scenario
                             # sets its aircraft's ([planner] tracking_buffer_m: the F-16 at 130 m/s tracks
                             # to 40-60 m, and with 30 m flew scenarios/f16.toml 604 m over a hill)
# The clearance is kept over the highest terrain within this distance sideways of a flown plan, to
# first order its slope times the distance (planner.terrain): the lateral tracking error. Measured on
# the damage case 4 flight (the paper's world): 10 m sideways on a slope of 2.4, where the aircraft,
# 17 m above its plan's required clearance, flew 6 m below it. With 10 m that flight, paper.toml and the
# F-16 are flown safely (632, 641, 633 m); with 20 m the F-16's segments along a ridge came inside
# their buffer after their repairs, were refused, and the aircraft flew on its last plan 61 m under
LATERAL_BUFFER_M = 10.0
# Wall-clock budget of one IPOPT solve, by role [s] (IPOPT's max_wall_time): no planning call
# runs unbounded. Typical solves on the developers' 2-core machine are 0.05-0.3 s for a segment,
# 0.2-1 s for the approach, 0.3-2 s for a guide mesh and 1-5 s for a one-piece mesh; each budget
# is several times that, so that only a lost solve (a hang in the restoration phase) meets it.
# The one table of budgets: a role names its entry (tests lower them here).
WALL_S = {"segment": 3.0, "approach": 6.0, "guide": 10.0, "one-piece": 120.0}
# The same budgets in IPOPT iterations, for reproducible runs (a fixed planning latency,
# planner.ocp.Problem.iteration_budgets). Where a wall-clock deadline stops IPOPT depends on the
# machine's speed and load: with it, the sweep's fixed-latency -10 deg flight landed 40 m past the
# threshold run alone and 218 m past it (unsafe) run beside a second flight. Measured in that flight
# on the developers' 2-core machine: a segment iteration takes 1.5 ms (median; 8.6 ms at most), a
# guide's 3.3 ms (9 ms); successful segments took at most 313 iterations, failed ones up to 784, and
# guides at most 645. The budget in seconds stays, WALL_GUARD times the role's (at most
# WALL_GUARD_MAX_S), against a hang only, in the process's CPU time (IPOPT's max_cpu_time), which
# a second process on the same cores does not spend. Where the plans ride an envelope corner an iteration
# costs 20-60 ms (MUMPS's pivoting: docs/main-job.md, "±15°, diagnosed"; with [planner]
# resolve_diverged_guides a guide whose multipliers diverge is solved again without it,
# planner.ocp.RESOLVE_DIVERGED): the sweep's -12.5 deg
# jam (paper.toml, 3 s latency) met a guard of 4 x 3 s in segments 21-22, and was refused in flight
# once and flown unsafe once, by the load beside it; with 20 it was flown safely (+0 m, 655 m of
# clearance) beside a test suite, its solves ending on their iterations.
ITERATIONS = {"segment": 600, "approach": 1500, "guide": 2500, "one-piece": 3000}
WALL_GUARD = 20.0
WALL_GUARD_MAX_S = 600.0


@dataclass(frozen=True)
class Role:
    """How one NLP of the planner is built (module docstring)."""

    name: str
    terminal_cost: bool      # a terminal cost toward a target (NLP parameters), the last state's clearance
                             # constrained, and a free end unless the solve fixes it
    flown: bool              # flown as it comes: transition limits and the segment clearance buffer
    budget: str              # its entry in WALL_S and ITERATIONS
    slow_decay: bool = False  # solved from the first try with the retry's slow regularisation decay
                              # (planner.ocp.IPOPT_RETRY): the reference one-piece meshes, where IPOPT
                              # otherwise corrects its Hessian's inertia many times per iteration
    safe_tail_s: float = 0.0  # the last manoeuvre, held on from a free end, clears the terrain this long [s]
    stop_diverged: bool = False  # with [planner] resolve_diverged_guides, a solve whose multipliers diverge
                                 # is stopped and solved again, MUMPS pivoting for sparsity, barrier
                                 # monotone (planner.ocp.DivergenceWatch, planner.ocp.RESOLVE_DIVERGED)

    @property
    def max_wall_s(self) -> float:
        return WALL_S[self.budget]

    @property
    def max_iter(self) -> int:
        return ITERATIONS[self.budget]

    def clearance_buffer_m(self, tracking_buffer_m: float = SEGMENT_BUFFER_M) -> float:
        """The clearance kept above the required at the nodes [m]: a flown plan's is the
        scenario's tracking buffer (``[planner] tracking_buffer_m``)."""
        return tracking_buffer_m if self.flown else CLEARANCE_BUFFER_M

    @property
    def lateral_buffer_m(self) -> float:
        """How far sideways a flown plan keeps clear of the terrain [m] (:mod:`planner.terrain`)."""
        return LATERAL_BUFFER_M if self.flown else 0.0


ONE_PIECE = Role("one-piece", terminal_cost=False, flown=False, budget="one-piece", slow_decay=True)
FLOWN_ONE_PIECE = Role("flown one-piece", terminal_cost=False, flown=True, budget="one-piece")
GUIDE = Role("guide", terminal_cost=False, flown=True, budget="guide", stop_diverged=True)
SEGMENT = Role("segment", terminal_cost=True, flown=True, budget="segment", safe_tail_s=SAFE_TAIL_S)
APPROACH = Role("approach", terminal_cost=True, flown=True, budget="approach")
