"""The best of several runways (planner.sites): the ranking rule, and candidates planned from
the same state on the paper's terrain."""
from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from planner.ocp import Runway
from planner.sites import Ranked, Ranking


def _row(name, found=True, cost=1.0, clear=100.0, env=0.01):
    nan = math.nan
    return Ranked(name, Runway(0.0, 0.0, 0.0), 10.0, found, "" if found else "no route", cost if found else nan,
                  100.0 if found else nan, clear if found else nan, env if found else nan, 0.1)


def test_ranking_rule_verdict_then_margins_then_cost():
    rows = [_row("refused", found=False), _row("cheap but cuts the clearance", cost=0.5, clear=-20.0),
            _row("dear", cost=2.0), _row("cheap", cost=1.0), _row("outside the envelope", cost=0.1, env=-0.05)]
    ranked = sorted(rows, key=lambda r: r.key)
    assert [r.name for r in ranked] == ["cheap", "dear", "outside the envelope", "cheap but cuts the clearance",
                                        "refused"]
    assert Ranking(tuple(ranked), {}).best.name == "cheap"
    assert Ranking((_row("x", found=False),), {}).best is None
    # negative control: by cost alone the clearance-cutting plan would have won
    assert min(rows, key=lambda r: r.cost if r.found else math.inf).name == "outside the envelope"


def test_candidates_are_planned_from_one_state_and_ranked(gtm, tmp_path):
    """paper.toml with two candidates: the paper's runway and one north of the range (19 km
    north, 9 km east). Both are planned from the start; the ranking follows the rule; the best's
    plan ends on its threshold; the loser's row records its own cost and margins."""
    from envelope.trim import Trimmer
    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario
    from planner.ocp import running_cost
    from planner.sites import margins, rank_runways, table_text

    text = open("scenarios/paper.toml").read()
    i = text.index("[runway]")
    j = text.index("[terrain]")
    text = text[:i] + textwrap.dedent("""
        [[runways]]
        name = "paper"
        x_m = 16000.0
        y_m = 19000.0
        h_m = 0.0

        [[runways]]
        name = "short"
        x_m = 19000.0
        y_m = 9000.0
        h_m = 0.0

        """) + text[j:]
    p = tmp_path / "two.toml"
    p.write_text(text)
    sc = Scenario.load(p)
    est = load_estimator(sc).conservative()
    problem, _, _ = problem_for(sc, est, trimmer=Trimmer(gtm, "rudder-jam:10", jit=False))
    ranking = rank_runways(sc, problem, sc.start, sc.V0, "piecewise")
    assert [r.rank for r in ranking.table] == [1, 2]
    assert sorted(r.name for r in ranking.table) == ["paper", "short"]
    assert all(r.found for r in ranking.table), table_text(ranking)
    assert list(ranking.table) == sorted(ranking.table, key=lambda r: r.key)
    best = ranking.best
    planner, guide = ranking.plans[best.name]
    assert planner.problem.clearance.runway_xy == (best.runway.x, best.runway.y)
    assert np.hypot(guide.X[-1, 0] - best.runway.x, guide.X[-1, 1] - best.runway.y) < 1.0
    for r in ranking.table:                 # each row is its own plan's: cost and margins
        planner_r, sol_r = ranking.plans[r.name]
        assert r.cost == pytest.approx(running_cost(planner_r.problem, sol_r), rel=1e-9)
        assert (r.min_clearance_margin_m, r.min_envelope_margin) == pytest.approx(margins(planner_r.problem, sol_r),
                                                                                 rel=1e-9)
    ends = [ranking.plans[n][1].X[-1, :2] for n in ("paper", "short")]
    assert np.hypot(*(ends[0] - ends[1])) > 5e3         # two plans, not one copied (the runways are 10.4 km apart)
    assert "paper" in table_text(ranking) and "short" in table_text(ranking)


def test_the_outputs_show_the_runway_flown():
    """The main job draws, cuts and reports at the runway it flew, not the scenario's first
    candidate (negative control: the first candidate's threshold is elsewhere)."""
    import numpy as np

    from planner.writer import to_threshold
    from planner.retrim import Histories
    from planner.scenario import Scenario

    sc = Scenario.from_dict(_two_runway_dict())
    flown = sc.for_runway("B")
    assert flown.runway.h == 300.0 and sc.runway.h == 0.0
    h = np.array([900.0, 600.0, 300.0, 100.0, -50.0])
    n = len(h)
    hist = Histories(**{f: np.zeros(n) for f in Histories.__dataclass_fields__ if f not in ("h", "retrim_s")},
                     h=h, retrim_s=0.0)
    assert len(to_threshold(hist, flown.runway)) == 3           # cut at B's threshold (300 m)
    assert len(to_threshold(hist, sc.runway)) == 5              # the first candidate's (0 m) would run on


def _two_runway_dict():
    from tests.test_planner import MINI

    d = {k: v for k, v in MINI.items() if k != "runway"}
    r = MINI["runway"]
    d["runways"] = [{**r, "name": "A"}, {**r, "name": "B", "x_m": r["x_m"] + 500.0, "h_m": 300.0}]
    return d
