"""Negative rudder jams by left-right symmetry (issue 11, item 7), checked against real trims
of the negative jam: the GTM is symmetric up to small terms (SPEC §4, §5)."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import Estimator
from envelope.membership import in_mfe

from models.units import DEG


def test_mirrored_trims_match_real_negative_jam_trims(trimmer):
    """trim(-10 deg jam; V, gamma, -psidot) is trim(+10; V, gamma, psidot) with beta, phi, p, r,
    aileron negated and alpha, theta, elevator, throttle unchanged, to the model's small
    asymmetries."""
    plus, minus = trimmer("rudder-jam:10"), trimmer("rudder-jam:-10")
    h = np.array([1000.0, 3000.0, 5000.0, 3000.0])
    V = np.array([50.0, 60.0, 70.0, 45.0])
    g = np.array([0.0, -3.0, -5.0, -2.0]) * DEG
    p = np.array([0.0, 1.0, -2.0, 3.0]) * DEG
    a, b = plus.trim_points(h, V, g, p), minus.trim_points(h, V, g, -p)
    assert np.all(a.status == 0) and np.all(b.status == 0)
    A, Bm = a.x8, b.x8                     # V, alpha, beta, p, q, r, phi, theta
    for j, sign, tol in ((1, 1, 0.1), (2, -1, 0.3), (6, -1, 0.5), (7, 1, 0.1)):
        assert np.max(np.abs(A[:, j] - sign * Bm[:, j])) < tol * DEG, j
    # aileron negated, to 0.6 .. 1.4 deg here: the largest of the asymmetries (SPEC §4 CG offset, §5)
    assert np.max(np.abs(a.g[:, 1] + b.g[:, 1])) < 1.5 * DEG
    assert np.max(np.abs(a.g[:, 0] - b.g[:, 0])) < 0.2 * DEG            # elevator unchanged
    # negative control: without negating psidot the two are far apart
    c = minus.trim_points(h, V, g, p)
    assert np.max(np.abs(A[:, 6] + c.x8[:, 6])) > 2 * DEG


def test_negative_jam_envelope_holds_real_trims(trimmer):
    """Points drawn inside the estimated (mirrored, conservative) -10 deg envelope trim as
    members of the true -10 deg MFE; the same points with psidot negated mostly do not
    (a jammed rudder turns one way better than the other)."""
    est = Estimator.load().conservative()
    env = est.envelope(-10.0)
    ref = est.envelope(10.0)
    assert np.allclose(env.V, ref.V[:, :, ::-1]) and np.allclose(env.psidot, -ref.psidot[:, :, ::-1])
    rng = np.random.default_rng(3)
    h = rng.choice(env.h, 400)
    g = rng.choice(env.gamma, 400)
    V = rng.uniform(30, 90, 400)
    P = rng.uniform(-12, 12, 400) * DEG
    inside = env.contains(h, V, g, P)
    assert inside.sum() > 60
    tr = trimmer("rudder-jam:-10")
    b = tr.trim_points(h[inside], V[inside], g[inside], P[inside])
    member = in_mfe(b.status, b.stable, b.controllable)
    assert member.mean() >= 0.97, member.mean()
    flipped = ~env.contains(h, V, g, -P) & inside
    assert flipped.sum() > 10                                  # control: the envelope is not symmetric in psidot


def test_negative_jams_are_covered():
    est = Estimator.load()
    est.check_covers("rudder", -17.5)
    with pytest.raises(Exception, match=r"-25 \.\. 0 \.\. 25"):
        est.check_covers("rudder", -26.0)


@pytest.mark.slow             # two one-piece plans (23 s); the trims' and the envelope's mirror tests above stay in the default suite
def test_negative_jam_plans_the_mirror_image_on_a_mirrored_world(gtm, monkeypatch):
    """The one-piece plan of a -10 deg jam over the world mirrored about the north axis is the
    mirror image (y and psidot negated) of the +10 deg plan."""
    from envelope.trim import Trimmer
    from planner.plan import run
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    # the peak off the straight line, so that going round it has no left-right tie to break
    base = {**MINI, "terrain": {**MINI["terrain"], "peaks": [{**MINI["terrain"]["peaks"][0], "y_m": 4500.0}]}}
    mirrored = {**base, "failure": {"kind": "rudder", "degree_deg": -10.0},
                "start": {**MINI["start"], "y_m": -MINI["start"]["y_m"], "heading_deg": -MINI["start"]["heading_deg"]},
                "runway": {**MINI["runway"], "y_m": -MINI["runway"]["y_m"]},
                "terrain": {**base["terrain"], "peaks": [{**p, "y_m": -p["y_m"]} for p in base["terrain"]["peaks"]]}}
    from envelope.estimator import shipped_path

    est = Estimator.load()
    # the transition limits come from re-trims of the real model, whose small asymmetries (SPEC
    # §4-§5) make the -10 deg limits differ slightly from the +10 deg ones: both plans get the
    # +10 deg limits here, so that what is compared is the estimator and the planner
    import planner.plan as plan

    real = plan.rate_limits
    fixed = real(Trimmer(gtm, "rudder-jam:10", jit=False), plan.envelope_for(Scenario.from_dict(base), est),
                 MINI["start"]["h_m"], plan.UDOT_MAX)
    monkeypatch.setattr(plan, "rate_limits", lambda *a, **k: fixed)
    def plans(estimator, reserve):
        out = []
        for d in (base, mirrored):
            sc = Scenario.from_dict({**d, "planner": {**d["planner"], "control_reserve": reserve}})
            res = run(sc, "one-piece", estimator, Trimmer(gtm, sc.failure_label, jit=False), trim_check=False)
            assert res.summary["feasible"], res.summary.get("reason")
            out.append(res.solutions[0])
        return out

    # the plain envelope: the mirrored plan to solver precision
    a, b = plans(Estimator.load(shipped_path(0.0)), 0.0)
    assert a.X.shape == b.X.shape and b.tf == pytest.approx(a.tf, rel=1e-3)
    assert np.max(np.abs(b.X[:, 1] + a.X[:, 1])) < 20.0 and np.max(np.abs(b.X[:, 0] - a.X[:, 0])) < 20.0
    assert np.max(np.abs(b.U[:, 2] + a.U[:, 2])) < 0.1 * DEG
    assert np.max(np.abs(a.X[:, 1])) > 500.0                  # control: the plan does leave the axis
    # the reserved envelope: its optimum is flat (paths 175 m apart at costs 4e-5 apart): the same cost
    a, b = plans(est, 0.15)
    assert b.cost == pytest.approx(a.cost, rel=1e-4) and b.tf == pytest.approx(a.tf, rel=1e-3)


def test_mirrored_boundary_at_one_point():
    est = Estimator.load()
    V, P, ok = est.boundary(3000.0, 0.0, -10.0)
    V2, P2, ok2 = est.boundary(3000.0, 0.0, 10.0)
    assert V.shape == V2.shape == (1, est.K) and ok[0] == ok2[0]
    assert np.allclose(V, V2[:, ::-1]) and np.allclose(P, -P2[:, ::-1])
