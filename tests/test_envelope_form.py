"""The NLP's envelope constraint takes the form that represents each slice faithfully
(planner.envelope_constraint): polar about the centroid where every slice is star-shaped about it,
bands of speeds over the turn rate where a slice is a curved band (the elevator jam's). Independent
truth: an analytic slice whose membership is known exactly."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import Envelope

V_RANGE, PSIDOT_RANGE = (26.0, 100.0), (-0.28, 0.21)
H = np.array([0.0, 2000.0, 4000.0, 6000.0])
GAMMA = np.deg2rad(np.arange(-5.0, 5.1, 2.5))
P_MAX = 0.15            # [rad/s] the band's turn-rate extent, either way
K = 64


def banana(h, gamma, psidot):
    """(centre speed [m/s], half-width [m/s]) of a thin band curved over the turn rate, like an
    elevator jam's slice: 5 m/s wide at most, its ends 10 m/s faster than its middle, so that its
    centroid lies outside it."""
    x = np.clip(np.asarray(psidot) / P_MAX, -1.0, 1.0)
    return 40.0 + h / 1000.0 + 20.0 * gamma + 10.0 * x ** 2, 2.5 * np.sqrt(1.0 - x ** 2)


def ellipse(h, gamma, psidot):
    """The same, but straight: an ellipse, star-shaped about its centroid."""
    x = np.clip(np.asarray(psidot) / P_MAX, -1.0, 1.0)
    return 50.0 + h / 1000.0 + 20.0 * gamma + 0.0 * x, 12.0 * np.sqrt(1.0 - x ** 2)


class Analytic:
    """A stand-in for :class:`envelope.estimator.Estimator`: the slice ``shape`` at every (h, gamma)."""

    def __init__(self, shape):
        self.shape = shape
        self.meta = {"V_range": list(V_RANGE), "psidot_range": list(PSIDOT_RANGE)}

    def boundary(self, h, gamma, degree, allow_extrapolation=False):
        h, gamma = np.broadcast_arrays(np.atleast_1d(h).astype(float), np.atleast_1d(gamma).astype(float))
        t = np.linspace(0.0, 2 * np.pi, K, endpoint=False)
        P = -P_MAX * np.cos(t)                              # counter-clockwise: up the fast side, down the slow
        side = np.where(t < np.pi, 1.0, -1.0)
        c, w = self.shape(h[:, None], gamma[:, None], P[None, :])
        return c + side * w, np.broadcast_to(P, c.shape).copy(), np.ones(len(h), bool)

    def inside(self, h, V, gamma, psidot):
        c, w = self.shape(h, gamma, psidot)
        return (np.abs(psidot) < P_MAX) & (np.abs(V - c) < w)


def envelope_of(shape) -> tuple[Envelope, Analytic]:
    est = Analytic(shape)
    HH, GG = np.meshgrid(H, GAMMA, indexing="ij")
    V, P, ok = est.boundary(HH.ravel(), GG.ravel(), 0.0)
    n = (len(H), len(GAMMA), K)
    return Envelope(est, 0.0, H, GAMMA, V.reshape(n), P.reshape(n), ok.reshape(n[:2])), est


def admitted(ec, est, n=40000, seed=0):
    """(admitted points outside the slice, of the points outside; admitted inside, of those inside),
    over a box about the slices, at random (h, gamma) between the database's and on them."""
    rng = np.random.default_rng(seed)
    h = rng.choice(np.r_[H, 0.5 * (H[1:] + H[:-1])], n)
    g = rng.choice(np.r_[GAMMA, 0.5 * (GAMMA[1:] + GAMMA[:-1])], n)
    V = rng.uniform(25.0, 80.0, n)
    P = rng.uniform(-0.2, 0.2, n)
    truth = est.inside(h, V, g, P)
    yes = ec.value(h, V, g, P) >= 0.0
    return (yes & ~truth).sum() / (~truth).sum(), (yes & truth).sum() / truth.sum()


def test_a_curved_band_takes_the_band_form_and_admits_nothing_outside_it():
    from planner.envelope_constraint import POLAR_TOLERANCE, EnvelopeConstraint

    env, est = envelope_of(banana)
    ec = EnvelopeConstraint(env)
    assert ec.form == "band" and ec.polar_excess > POLAR_TOLERANCE
    outside, inside = admitted(ec, est)
    assert outside == 0.0
    assert inside > 0.4          # the constraint margin (0.01 of 74 m/s) takes 1.5 m/s of a band 5 m/s wide
    V, P = ec.center(3000.0, 0.01)
    assert est.inside(np.array(3000.0), np.array(V), np.array(0.01), np.array(P))


def test_the_polar_form_of_a_curved_band_admits_manoeuvres_outside_it():
    """The negative control: the polar form, forced, admits points outside the band (its centroid,
    outside the band, is inside its polar curve)."""
    from planner.envelope_constraint import EnvelopeConstraint

    env, est = envelope_of(banana)
    outside, _ = admitted(EnvelopeConstraint(env, form="polar"), est)
    assert outside > 0.01


def test_a_star_shaped_slice_keeps_the_polar_form_exactly():
    from planner.envelope_constraint import EnvelopeConstraint

    env, est = envelope_of(ellipse)
    auto, polar = EnvelopeConstraint(env), EnvelopeConstraint(env, form="polar")
    assert auto.form == "polar" and auto.polar_excess < 0.02
    rng = np.random.default_rng(3)
    pts = (rng.uniform(0, 6000, 500), rng.uniform(30, 80, 500), rng.uniform(-0.08, 0.08, 500), rng.uniform(-0.2, 0.2, 500))
    assert np.array_equal(auto.value(*pts), polar.value(*pts))
    outside, inside = admitted(auto, est)
    assert outside == 0.0 and inside > 0.8
    # the band form represents it too (the form is a choice of representation, not of envelope)
    outside, inside = admitted(EnvelopeConstraint(env, form="band"), est)
    assert outside == 0.0 and inside > 0.8


def test_an_empty_envelope_is_refused_with_a_reason():
    from dataclasses import replace

    from planner.envelope_constraint import EnvelopeConstraint

    env, _ = envelope_of(ellipse)
    with pytest.raises(ValueError, match="no manoeuvre at any altitude"):
        EnvelopeConstraint(replace(env, exists=np.zeros_like(env.exists)))


def test_an_unknown_form_is_refused():
    from planner.envelope_constraint import EnvelopeConstraint

    env, _ = envelope_of(ellipse)
    with pytest.raises(ValueError, match="form"):
        EnvelopeConstraint(env, form="spline")


def test_the_band_forms_nlp_has_four_envelope_rows_a_node_and_its_optimum_lies_in_the_band():
    """An NLP on the band form: the fastest manoeuvre at a turn rate, inside the band at its node."""
    import casadi as ca

    from planner.envelope_constraint import EnvelopeConstraint

    env, est = envelope_of(banana)
    ec = EnvelopeConstraint(env)
    assert ec.rows_per_node == 4
    V, P = ca.SX.sym("V"), ca.SX.sym("P")
    rows = ec.expr(3000.0, V, 0.0, P)
    assert rows.numel() == 4
    nlp = ca.nlpsol("s", "ipopt", {"x": ca.vertcat(V, P), "f": -V + 100 * (P - 0.1) ** 2, "g": rows},
                    {"ipopt.print_level": 0, "print_time": False})
    c0, _ = ec.center(3000.0, 0.0)
    sol = nlp(x0=[c0, 0.0], lbg=0.0, ubg=np.inf)
    Vs, Ps = np.array(sol["x"]).ravel()
    assert nlp.stats()["success"]
    assert est.inside(np.array(3000.0), np.array(Vs), np.array(0.0), np.array(Ps))
    c, w = banana(3000.0, 0.0, Ps)
    assert c < Vs < c + w                            # on the fast side, within the band


def test_the_band_form_admits_nothing_past_the_elevator_estimators_boundary(monkeypatch):
    """On the shipped elevator estimator (-2.5 deg, its conservative envelope, no constraint margin) the
    band form is chosen, and its splines, lowered under their bulges, admit no point of the estimator's
    own boundary on the database's slices and midway between them; without the correction they do."""
    import planner.envelope_constraint as ecm
    from envelope.estimator import Estimator, shipped_path

    d = -2.5
    env = Estimator.load(shipped_path(0.15, "elevator")).conservative().envelope(d)
    Hm, Gm = np.meshgrid(np.r_[env.h, 0.5 * (env.h[1:] + env.h[:-1])],
                         np.r_[env.gamma, 0.5 * (env.gamma[1:] + env.gamma[:-1])], indexing="ij")
    bV, bP, ok = env.estimator.boundary(Hm.ravel(), Gm.ravel(), np.full(Hm.size, d), allow_extrapolation=True)
    h, g = np.repeat(Hm.ravel()[ok], bV.shape[1]), np.repeat(Gm.ravel()[ok], bV.shape[1])

    def worst(ec):                      # > 0: the NLP admits a point on (or past) the boundary
        return float(ec.value(h, bV[ok].ravel(), g, bP[ok].ravel()).max())

    ec = ecm.EnvelopeConstraint(env, margin=0.0)
    assert ec.form == "band" and ec.correction_rounds > 0
    assert worst(ec) <= 1e-3
    monkeypatch.setattr(ecm, "CORRECTION_ROUNDS", 0)
    assert worst(ecm.EnvelopeConstraint(env, margin=0.0)) > 0.01
