"""The one result of planning a scenario, for both commands (``python -m planner`` plans it;
``python -m pipelines.emergency`` flies it from the failure), and its serialisation,
``summary.json`` (:meth:`PlanResult.summary`), written by one writer (:mod:`planner.writer`).

A result is made once, where the planning or the flight ends, and not edited afterwards:
what a command adds (its own stage timings, the envelope it planned in, the dense check of
what was commanded) makes a new result (:meth:`PlanResult.adding`).
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping

from planner.frame import DESCRIPTION as FRAME

# what a result says: a plan found (python -m planner), or the flight's verdict (the main job)
PLAN_FOUND, FLOWN_SAFELY, NO_SAFE_TRAJECTORY, UNSAFE = "plan found", "flown safely", "no safe trajectory", "unsafe"
VERDICTS = (PLAN_FOUND, FLOWN_SAFELY, NO_SAFE_TRAJECTORY, UNSAFE)
# Why a scenario was refused ("no safe trajectory"), in one word each, for counting (a campaign's
# summary, its rows); the reason says it in full. The first three come before any planning: the
# failure, the start or the envelope left nothing to plan from (:data:`BEFORE_PLANNING`).
REFUSAL_CAUSES = {
    "coverage": "the failure, the aircraft or the start is outside what the shipped estimators cover",
    "start": "the start is not flyable: the unimpaired aircraft cannot trim it, or it is inside the terrain",
    "no-hold": "no steady manoeuvre of the planning envelope is safe to hold at the failure: none at that "
               "altitude, none well inside the envelope, or none clear of the terrain ahead (planner.hold)",
    "turbulence": "the tracking loop could not hold the first steady manoeuvre in the design turbulence "
                  "([planner] design_turbulence; planner.gust_response): the failure leaves an aircraft that "
                  "holds its manoeuvres in still air only",
    "no-plan": "no plan to the runway was found within the envelope and the terrain clearance, from the first "
               "plan's altitudes (spiralling down in between)",
    "late": "the first plan was never ready before the aircraft reached its start, or its hold could not be "
            "chosen again from where the aircraft was",
    "in-flight": "a segment and its recoveries failed in flight, after the first plan",
    "allowance": "the flight's planning allowance ([flight] max_planning_wall_s: wall time, or CPU time at a fixed latency) was spent",
    "check": "the plan failed its dense check or left the terrain data (python -m planner)",
}
BEFORE_PLANNING = ("coverage", "start", "no-hold", "turbulence")


class Stopwatch:
    """Named stage timings [s], each measured once, in the order measured."""

    def __init__(self):
        self._s: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.record(name, time.perf_counter() - t)

    def record(self, name: str, seconds: float) -> None:
        if name in self._s:
            raise ValueError(f"stage {name!r} was timed already")
        self._s[name] = float(seconds)

    def get(self, name: str, default: float = float("nan")) -> float:
        return self._s.get(name, default)

    def as_dict(self) -> dict[str, float]:
        return dict(self._s)


def _frozen(d: Mapping | None) -> Mapping:
    return MappingProxyType(dict(d or {}))


@dataclass(frozen=True, eq=False)
class PlanResult:
    """What planning (and, for the main job, flying) one scenario gave.

    ``verdict`` is one of :data:`VERDICTS`; ``reason`` says why (it begins "no safe trajectory:"
    for a refusal, and names the failed criterion of an unsafe flight); a refusal, and only a
    refusal, has a ``cause``, one of :data:`REFUSAL_CAUSES`. ``figures`` are the
    measured figures, JSON-ready, each recorded where it was measured; ``stages`` the wall time
    of each stage [s]. ``histories`` are the commanded manoeuvres re-trimmed for the impaired
    aircraft (on the flight's clock for the main job), ``flight`` the 6-DoF flight (main job)."""

    scenario: str
    mode: str
    verdict: str
    reason: str
    figures: Mapping = field(default_factory=dict)
    stages: Mapping = field(default_factory=dict)
    histories: object = None            # planner.retrim.Histories
    flight: object = None               # planner.simulate.Flight
    solutions: tuple = ()
    segments: tuple = ()                # planner.piecewise.Segment (python -m planner) or inflight.FlownSegment
    check: object = None                # planner.verify.DenseCheck of the plan (python -m planner)
    envelope: object = None             # the planning envelope (the estimate for the planned degree)
    problem: object = None              # the planner's Problem (terrain, clearance, envelope, wind)
    cause: str | None = None            # a refusal's, one of REFUSAL_CAUSES

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict {self.verdict!r} is none of {VERDICTS}")
        if (self.verdict == NO_SAFE_TRAJECTORY) != (self.cause is not None) or (
                self.cause is not None and self.cause not in REFUSAL_CAUSES):
            raise ValueError(f"a {self.verdict!r} result has cause {self.cause!r}: a refusal has one of "
                             f"{tuple(REFUSAL_CAUSES)}, any other verdict none")
        object.__setattr__(self, "figures", _frozen(self.figures))
        object.__setattr__(self, "stages", _frozen(self.stages))
        object.__setattr__(self, "solutions", tuple(self.solutions))
        object.__setattr__(self, "segments", tuple(self.segments))

    @property
    def feasible(self) -> bool:
        """A plan was found (and, for the main job, flown safely)."""
        return self.verdict in (PLAN_FOUND, FLOWN_SAFELY)

    def adding(self, figures: Mapping | None = None, stages: Mapping | None = None, **fields) -> "PlanResult":
        """A new result with these figures and stage timings added (an existing key is refused:
        each figure is recorded once), and these fields replaced."""
        for name, old, new in (("figure", self.figures, figures or {}), ("stage", self.stages, stages or {})):
            again = sorted(set(old) & set(new))
            if again:
                raise ValueError(f"{name}(s) {again} recorded already")
        return replace(self, figures={**self.figures, **(figures or {})}, stages={**self.stages, **(stages or {})},
                       **fields)

    @property
    def summary(self) -> dict:
        """``summary.json``: the verdict, its reason, every figure, the stage timings, the frame."""
        return {"scenario": self.scenario, "mode": self.mode, "verdict_class": self.verdict,
                "feasible": self.feasible, "reason": self.reason, "refusal_cause": self.cause, **self.figures,
                "stage_s": dict(self.stages), "frame": FRAME}
