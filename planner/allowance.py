"""The time a flight's planning takes (:mod:`planner.inflight`): what each planning step is
charged on the flight's clock, and the allowance all of a flight's planning may take.

- **Measured latency** (``[flight] planning_latency_s`` not given): a step is charged its wall
  time, and the allowance (``[flight] max_planning_wall_s``) counts wall time: a slow or loaded
  computer flies as one.
- **Fixed latency** (a reproducible run): a step is charged the fixed latency for each NLP it
  solved (at least one), and the allowance counts the planning thread's CPU time
  (:func:`time.thread_time`). A second process on the same cores stretches the wall clock, not
  this thread's CPU time: the default campaign's 14.2 deg case 25 was refused by a wall-time
  allowance after 485 s with a second campaign beside it, and its verdict must not depend on
  what else the machine runs. Not the process's (each solve's hang guard, IPOPT's
  ``max_cpu_time``, counts that): CasADi's OpenBLAS starts a thread per core, and on these NLPs'
  small fronts the second one mostly spins. Measured on the 2-core developers' machine, a 16-deg
  jam's 76-node guide ran 60 iterations in 22.3 s of wall time and 43.9 s of process CPU time with
  two BLAS threads, and 22.5 s and 22.5 s with one. One thread is not imposed: it changes the
  iterates (MUMPS's sums in another order), and a segment's clearance repair in
  ``tests/test_segments.py`` that converges in 42 iterations with two threads did not in 3000
  with one.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from planner.ocp import solves_so_far


class AllowanceSpent(Exception):
    """The flight's planning has taken its allowance (``[flight] max_planning_wall_s``)."""


@dataclass(frozen=True)
class Mark:
    """The clocks when a planning step began."""

    wall_s: float
    cpu_s: float
    solves: int


@dataclass
class PlanningClock:
    """All of one flight's planning time: ``latency_s`` the fixed charge of a solve (None: the
    measured wall time), ``allowance_s`` what all of it may take (CPU time where the latency is
    fixed, wall time where it is measured)."""

    latency_s: float | None
    allowance_s: float
    wall_s: float = 0.0              # all planning so far, wall time [s]
    cpu_s: float = 0.0               # the same in the planning thread's CPU time [s]
    _deferred: tuple[float, float] = (0.0, 0.0)
    _open: Mark | None = None        # the planning step begun last and not yet charged
    _raised: bool = False            # the allowance has been reported spent (once)

    @property
    def fixed(self) -> bool:
        return self.latency_s is not None

    @property
    def clock(self) -> str:
        """The clock the allowance counts."""
        return "CPU" if self.fixed else "wall"

    def mark(self) -> Mark:
        """The clocks now: a planning step begins (charged by :meth:`charge`)."""
        self._open = Mark(time.perf_counter(), time.thread_time(), solves_so_far())
        return self._open

    def check(self) -> None:
        """Before each NLP solve (:func:`planner.ocp.before_every_solve`): past the allowance, the
        open step's time included, raise :class:`AllowanceSpent` (once), so that a planning call of
        many solves (one took the -15 deg jam's flight from under 480 s to 626 s, re-guides at the
        envelope's corner) stops between them rather than at its end."""
        if self._open is None or self._raised:
            return
        wall = self.wall_s + time.perf_counter() - self._open.wall_s + self._deferred[0]
        cpu = self.cpu_s + time.thread_time() - self._open.cpu_s + self._deferred[1]
        spent = cpu if self.fixed else wall
        if spent > self.allowance_s:          # the open step is charged to the record as it stands
            self.wall_s, self.cpu_s, self._deferred, self._open, self._raised = wall, cpu, (0.0, 0.0), None, True
            raise self._spent(spent)

    def _spent(self, spent: float) -> AllowanceSpent:
        return AllowanceSpent(f"no safe trajectory: the planner spent {spent:.0f} s of {self.clock} time on "
                              f"this flight, past its allowance of {self.allowance_s:g} s ([flight] "
                              "max_planning_wall_s), without a flyable plan to the runway")

    def defer(self, since: Mark) -> None:
        """Charge the time since ``since`` (no solve: the envelope and the problem, the gust check) with the
        next step, on top of what was deferred before it."""
        self._deferred = (self._deferred[0] + time.perf_counter() - since.wall_s,
                          self._deferred[1] + time.thread_time() - since.cpu_s)
        self._open = None

    def charge(self, since: Mark) -> float:
        """The flight time the planning step begun at ``since`` costs: its wall time, or the fixed
        latency for each NLP it solved (:func:`planner.ocp.solves_so_far`: a guide's continuation
        meshes, every retry and trim repair; at least one). Past the allowance it raises
        :class:`AllowanceSpent`."""
        wall = time.perf_counter() - since.wall_s + self._deferred[0]
        self.wall_s += wall
        self.cpu_s += time.thread_time() - since.cpu_s + self._deferred[1]
        self._deferred, self._open = (0.0, 0.0), None
        spent = self.cpu_s if self.fixed else self.wall_s
        if spent > self.allowance_s:
            raise self._spent(spent)
        if not self.fixed:
            return wall
        return max(1, solves_so_far() - since.solves) * self.latency_s

    def as_dict(self) -> dict:
        """The summary's record: both clocks, and which one the allowance counted."""
        return {"planning_wall_s": self.wall_s, "planning_cpu_s": self.cpu_s, "planning_allowance_clock": self.clock}
