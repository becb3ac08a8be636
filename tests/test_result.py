"""The one plan result (planner.result): made once, never edited; what a command adds makes a
new result, and a figure is recorded once; summary.json is its serialisation, the same keys
for both commands."""
from __future__ import annotations

import json

import pytest


def _result(**kw):
    from planner.result import PLAN_FOUND, PlanResult

    return PlanResult("s", "piecewise", kw.pop("verdict", PLAN_FOUND), "ok", {"cost": 1.0}, {"plan": 0.5}, **kw)


def test_a_result_is_frozen_and_adding_makes_a_new_one():
    r = _result()
    with pytest.raises(AttributeError):
        r.verdict = "unsafe"
    with pytest.raises(TypeError):
        r.figures["cost"] = 2.0                     # the figures are read-only too
    r2 = r.adding({"envelope_mode": "plain"}, {"write": 0.1})
    assert r2.figures == {"cost": 1.0, "envelope_mode": "plain"} and r.figures == {"cost": 1.0}
    assert list(r2.stages) == ["plan", "write"]


def test_a_figure_is_recorded_once():
    r = _result()
    with pytest.raises(ValueError, match="cost"):
        r.adding({"cost": 2.0})                     # overwriting a measured figure is refused
    with pytest.raises(ValueError, match="plan"):
        r.adding(stages={"plan": 1.0})
    assert r.adding({"other": 2.0}).figures["cost"] == 1.0     # control: a new key is taken


def test_an_unknown_verdict_is_refused():
    with pytest.raises(ValueError, match="verdict"):
        _result(verdict="flyable")


def test_the_summary_serialises_verdict_reason_figures_stages_and_frame():
    from planner.frame import DESCRIPTION
    from planner.result import NO_SAFE_TRAJECTORY

    s = json.loads(json.dumps(_result().summary))
    assert s == {"scenario": "s", "mode": "piecewise", "verdict_class": "plan found", "feasible": True,
                 "reason": "ok", "refusal_cause": None, "cost": 1.0, "stage_s": {"plan": 0.5}, "frame": DESCRIPTION}
    refused = _result(verdict=NO_SAFE_TRAJECTORY, cause="no-plan").summary
    assert refused["feasible"] is False and refused["refusal_cause"] == "no-plan"


@pytest.mark.parametrize("verdict,cause", [("no safe trajectory", None), ("no safe trajectory", "bad luck"),
                                           ("plan found", "no-plan"), ("unsafe", "no-hold")])
def test_a_refusal_and_only_a_refusal_has_a_known_cause(verdict, cause):
    with pytest.raises(ValueError, match="cause"):
        _result(verdict=verdict, cause=cause)


def test_a_stage_is_timed_once():
    from planner.result import Stopwatch

    w = Stopwatch()
    with w.stage("plan"):
        pass
    assert w.get("plan") >= 0.0 and w.get("retrim") != w.get("retrim")      # an untimed stage is NaN
    with pytest.raises(ValueError, match="plan"):
        w.record("plan", 1.0)
