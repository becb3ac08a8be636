"""The planning envelope of an uncertain failure estimate (``[planner] estimate_uncertainty_deg``):
the estimate's slices intersected with the estimate's at the bounds of its uncertainty
(envelope.estimator.intersect, Estimator.envelope). Checked against each degree's own estimate."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import Estimator, _inside, intersect


@pytest.fixture(scope="module")
def reserved():
    """The shipped reserved rudder estimator, made conservative as the planner makes it."""
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    return load_estimator(Scenario.load("scenarios/paper.toml")).conservative()


def _samples(env, rng, n=40):
    """n random manoeuvres in each existing slice's box: (h, V, gamma, psidot) and each one's slice."""
    ih, ig = np.nonzero(env.exists)
    k = np.repeat(np.arange(len(ih)), n)
    V = rng.uniform(env.V[ih, ig].min(1)[k] - 1.0, env.V[ih, ig].max(1)[k] + 1.0)
    P = rng.uniform(env.psidot[ih, ig].min(1)[k] - 0.005, env.psidot[ih, ig].max(1)[k] + 0.005)
    return env.h[ih][k], V, env.gamma[ig][k], P, (ih[k], ig[k])


def test_the_uncertain_envelope_is_inside_the_estimate_at_every_degree(reserved):
    """At a 16 deg jam estimated to +-1 deg (where the reserved envelope closes fast): a manoeuvre
    is a member exactly where it is inside the estimate at 15, 16 and 17 deg; the intersected
    polygons the NLP is built from agree with that membership at 99 % of random manoeuvres (they are
    its chords); a slice empty at any of the degrees is empty. Negative control: the 16 deg estimate
    alone holds many manoeuvres outside the 17 deg estimate."""
    env = reserved.envelope(16.0, uncertainty_deg=1.0)
    assert env.degrees == (16.0, 15.0, 17.0)
    each = [reserved.envelope(d) for d in env.degrees]
    assert np.array_equal(env.exists, np.logical_and.reduce([e.exists for e in each]) & env.exists)
    assert env.exists.sum() < each[0].exists.sum()
    rng = np.random.default_rng(3)
    h, V, g, P, (ih, ig) = _samples(env, rng)
    member = env.contains(h, V, g, P)
    assert np.array_equal(member, np.logical_and.reduce([e.contains(h, V, g, P) for e in each]))
    on_polygons = _inside(V, P, env.V[ih, ig], env.psidot[ih, ig])
    assert 0.1 < member.mean() < 0.9 and (on_polygons == member).mean() > 0.99
    # the control: the estimate alone, sampled the same way over its own slices
    alone = each[0]
    h, V, g, P, _ = _samples(alone, rng)
    inside = alone.contains(h, V, g, P)
    outside_17 = inside & ~each[2].contains(h, V, g, P)
    assert outside_17.sum() > 0.05 * inside.sum()


def test_no_uncertainty_is_the_estimate_itself(reserved):
    """uncertainty_deg = 0 is the estimate alone, to the bit; an uncertainty past the trained range is
    kept within it (a mirrored estimator's: -25 .. 25 deg)."""
    plain = reserved.envelope(10.0)
    zero = reserved.envelope(10.0, uncertainty_deg=0.0)
    assert zero.also_at == () and all(np.array_equal(getattr(plain, k), getattr(zero, k))
                                      for k in ("V", "psidot", "exists"))
    assert reserved.envelope(24.5, uncertainty_deg=1.0).degrees == (24.5, 23.5, 25.0)
    assert reserved.envelope(-24.5, uncertainty_deg=1.0).degrees == (-24.5, -25.0, -23.5)


def test_intersection_against_closed_forms():
    """Two squares overlapping by half: their intersection is the closed-form rectangle, its K points
    on it (its area half a square's, less what the chords cut off its corners, 1/K^2 a corner at
    most); a square and a disjoint one: empty; a slice missing at one degree: empty."""
    K = 64
    t = np.arange(K) / K
    # a unit square's boundary, counter-clockwise, K points evenly spaced in arc length
    side = np.floor(4 * t).astype(int)
    f = 4 * t - side
    x = np.choose(side, [f, np.ones(K), 1 - f, np.zeros(K)])
    y = np.choose(side, [np.zeros(K), f, np.ones(K), 1 - f])
    sq = (x[None], y[None], np.array([True]))
    right = (x[None] + 0.5, y[None], np.array([True]))
    far = (x[None] + 3.0, y[None], np.array([True]))
    u, w, ok = intersect([sq, right])
    assert ok[0] and u.min() == pytest.approx(0.5) and u.max() == pytest.approx(1.0)
    assert w.min() == pytest.approx(0.0) and w.max() == pytest.approx(1.0)
    area = 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum()
    assert 0.5 - 4.0 / K**2 < area <= 0.5 + 1e-12
    on_edge = np.minimum.reduce([np.abs(u - 0.5), np.abs(u - 1.0), np.abs(w), np.abs(w - 1.0)])
    assert on_edge.max() < 1e-12
    assert not intersect([sq, far])[2][0]
    assert not intersect([sq, (right[0], right[1], np.array([False]))])[2][0]


def test_the_scenario_takes_the_uncertainty_and_the_planner_plans_in_it(reserved):
    """[planner] estimate_uncertainty_deg reaches the planning envelope (planner.plan.envelope_for);
    a negative one is refused with the key's name."""
    from planner.plan import envelope_for
    from planner.scenario import Scenario, ScenarioError
    from tests.test_planner import MINI

    sc = Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "estimate_uncertainty_deg": 1.0}})
    est = Estimator.load()
    env = envelope_for(sc, est)
    assert env.degrees == (10.0, 9.0, 11.0)
    assert envelope_for(Scenario.from_dict(MINI), est).degrees == (10.0,)
    with pytest.raises(ScenarioError, match="estimate_uncertainty_deg"):
        Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "estimate_uncertainty_deg": -1.0}})


def test_a_refusal_names_the_uncertainty_it_planned_for(reserved):
    """Where the bounds of the estimate's uncertainty hold no manoeuvre (a 19 deg jam estimated to
    +-1 deg: the conservative reserved envelope is empty from 19.5 deg), the hold's refusal says which
    degrees the envelope was to hold at; the estimate alone still holds manoeuvres (the control)."""
    from planner.hold import NoHold, _grid

    env = reserved.envelope(19.0, uncertainty_deg=1.0)
    assert not env.exists.any() and reserved.envelope(19.0).exists.any()
    with pytest.raises(NoHold, match=r"every degree from 18 to 20 deg .*estimate_uncertainty_deg"):
        _grid(env, 5000.0, env.gamma)
