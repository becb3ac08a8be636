"""Solvers built before the failure (issue 12): the envelope constraint's splines rebuilt with their
data apart (planner.smooth_spline, planner.parametric_envelope), NLPs whose failure is a parameter
(planner.ocp), shared by structure. Independent truth: CasADi's own spline and its own derivatives
of the baked NLP (two methods), and a solver built for the failure against one built for another."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from tests.test_envelope_form import ellipse, envelope_of
from tests.test_planner import MINI


def _casadi_spline(axes, data, frac=None):
    opts = {"algorithm": "smooth_linear", **({} if frac is None else {"smooth_linear_frac": frac})}
    return ca.interpolant("f", "bspline", list(axes), data.ravel(order="F"), opts)


@pytest.mark.parametrize("dims", [(7,), (6, 5), (9, 5, 4)])
def test_the_spline_is_casadis_smooth_linear_spline(dims):
    """On random uneven grids and data, at random points and at the grid's corners, to rounding."""
    from planner.smooth_spline import SmoothSpline

    rng = np.random.default_rng(len(dims))
    axes = [np.cumsum(rng.uniform(0.2, 2.0, n)) - 3.0 for n in dims]
    data = rng.normal(size=dims)
    pts = np.array([rng.uniform(a[0], a[-1], 500) for a in axes])
    pts[:, :2] = np.array([[a[0], a[-1]] for a in axes])
    mine = SmoothSpline(tuple(axes)).value(pts, data)
    assert np.abs(mine - np.array(_casadi_spline(axes, data)(pts)).ravel()).max() < 1e-12
    # negative control: CasADi's spline rounded over twice the width is another spline
    assert np.abs(mine - np.array(_casadi_spline(axes, data, 0.2)(pts)).ravel()).max() > 1e-3


def test_a_spline_axis_refuses_a_grid_it_cannot_represent():
    """Nodes not increasing, or fewer than the WINDOW that weigh on a span (an envelope on such a
    grid keeps its data baked in: planner.parametric_envelope.supports)."""
    from planner.smooth_spline import SplineAxis

    for bad in ([0.0, 1.0, 1.0, 2.0], [0.0, 1.0]):
        with pytest.raises(ValueError, match="at least 3 strictly increasing"):
            SplineAxis(np.array(bad))
    # three nodes weigh on every knot span, on uneven grids too (spacings 0.01 to 3 here)
    rng = np.random.default_rng(8)
    for _ in range(20):
        assert SplineAxis(np.cumsum(rng.uniform(0.01, 3.0, rng.integers(3, 40)))).representable
    assert SplineAxis(np.array([0.0, 1000, 2000, 3000, 3048, 4000, 5000, 6000])).representable


def test_a_grid_the_window_cannot_represent_keeps_its_data_baked_in(monkeypatch):
    """Negative control of the window: with two nodes a span (too few), the grid is not
    represented, and an envelope on it is not parametric (its NLPs bake it in)."""
    import planner.parametric_envelope as pe
    import planner.smooth_spline as ss
    from planner.envelope_constraint import EnvelopeConstraint

    monkeypatch.setattr(ss, "WINDOW", 2)
    monkeypatch.setattr(ss, "ROW", 3 + 4 * 2)
    pe._axis.cache_clear()
    assert not ss.SplineAxis(np.linspace(0.0, 6000.0, 7)).representable
    assert not pe.supports(EnvelopeConstraint(envelope_of(ellipse)[0], form="polar"))
    pe._axis.cache_clear()


def _node_derivatives(ec, Z):
    """The envelope row's value, gradient and Hessian at the nodes Z (4, n), by CasADi's own AD of
    the baked constraint."""
    z = ca.SX.sym("z", 4)
    e = ec.expr(z[0], z[1], z[2], z[3])
    v, g, H = ca.Function("d", [z], [e, ca.gradient(e, z), ca.hessian(e, z)[0]]).map(Z.shape[1])(Z)
    return np.array(v).ravel(), np.array(g), np.array(H).reshape(4, Z.shape[1], 4).transpose(1, 0, 2)


def test_the_parametric_rows_and_their_derivatives_are_the_baked_constraints():
    """On an analytic envelope: the row, its gradient and its Hessian in (h, V, gamma, psidot),
    against CasADi's derivatives of the constraint with its data baked in. Negative control: the
    data of another envelope give other rows."""
    from planner.envelope_constraint import EnvelopeConstraint
    from planner.parametric_envelope import HESS_PAIRS, parametric_rows

    ec = EnvelopeConstraint(envelope_of(ellipse)[0], form="polar")
    rows = parametric_rows(ec)
    rng = np.random.default_rng(3)
    n = 400
    Z = np.array([rng.uniform(-500, 6500, n), rng.uniform(30, 80, n), rng.uniform(-0.1, 0.1, n),
                  rng.uniform(-0.17, 0.17, n)])
    v0, g0, H0 = _node_derivatives(ec, Z)
    zm, cm = ca.MX.sym("Z", 4, n), ca.MX.sym("C", rows.size)
    v1, g1, t1 = (np.array(a) for a in ca.Function("r", [zm, cm], rows.rows(zm, cm))(Z, rows.data(ec)))
    assert np.abs(v1.ravel() - v0).max() < 1e-12
    assert np.abs(g1 - g0).max() < 1e-9 * max(1.0, np.abs(g0).max())
    H1 = np.array([[t1[i, k] for i in range(len(HESS_PAIRS))] for k in range(n)])
    H0u = np.array([[H0[k, a, b] for a, b in HESS_PAIRS] for k in range(n)])
    assert np.abs(H1 - H0u).max() < 1e-9 * np.abs(H0u).max()
    assert 0.1 < (v0 >= 0).mean() < 0.9                          # the points lie on both sides

    def wider(h, gamma, psidot):
        c, w = ellipse(h, gamma, psidot)
        return c, 1.3 * w

    frozen = EnvelopeConstraint(envelope_of(ellipse)[0], form="polar", frozen_h=3000.0)   # the paper's option
    fr = parametric_rows(frozen)
    assert np.abs(fr.value(Z, fr.data(frozen)) - frozen.value(*Z)).max() < 1e-12
    other = EnvelopeConstraint(envelope_of(wider)[0], form="polar")
    assert parametric_rows(other) is rows                         # the same structure, other data
    assert np.abs(rows.value(Z, rows.data(other)) - v0).max() > 0.03     # 3.6 m/s of 74 m/s at most


def test_the_band_forms_parametric_rows_and_their_derivatives_are_the_baked_constraints():
    """The band form's four rows (a curved band, as an elevator jam's slice), their gradients and
    Hessians, against CasADi's derivatives of the baked constraint. Negative control: the data of a
    band 10 m/s faster give other rows."""
    from planner.envelope_constraint import EnvelopeConstraint
    from planner.parametric_envelope import HESS_PAIRS, parametric_rows
    from tests.test_envelope_form import banana

    ec = EnvelopeConstraint(envelope_of(banana)[0])
    assert ec.form == "band"
    rows = parametric_rows(ec)
    assert rows.rows_per_node == 4
    rng = np.random.default_rng(4)
    n = 300
    Z = np.array([rng.uniform(-500, 6500, n), rng.uniform(30, 70, n), rng.uniform(-0.1, 0.1, n),
                  rng.uniform(-0.2, 0.2, n)])
    z = ca.SX.sym("z", 4)
    e = ec.expr(z[0], z[1], z[2], z[3])
    base = ca.Function("d", [z], [e, ca.jacobian(e, z)] + [ca.hessian(e[i], z)[0] for i in range(4)])
    zm, cm = ca.MX.sym("Z", 4, n), ca.MX.sym("C", rows.size)
    v1, g1, t1 = (np.array(a) for a in ca.Function("r", [zm, cm], rows.rows(zm, cm))(Z, rows.data(ec)))
    for k in range(0, n, 7):
        v0, J0, *H0 = (np.array(a) for a in base(Z[:, k]))
        assert np.abs(v1[:, k] - v0.ravel()).max() < 1e-12
        assert np.abs(g1[:, k] - J0.ravel()).max() < 1e-9 * max(1.0, np.abs(J0).max())
        tri0 = np.array([H[a, b] for H in H0 for a, b in HESS_PAIRS])
        assert np.abs(t1[:, k] - tri0).max() < 1e-9 * max(1.0, np.abs(tri0).max())

    def faster(h, gamma, psidot):
        c, w = banana(h, gamma, psidot)
        return c + 10.0, w

    other = EnvelopeConstraint(envelope_of(faster)[0])
    assert parametric_rows(other) is rows
    assert np.abs(rows.value(Z, rows.data(other)) - rows.value(Z, rows.data(ec))).max() > 0.05


@pytest.fixture(scope="module")
def mini():
    from envelope.estimator import Estimator
    from planner.plan import envelope_for, problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    est = Estimator.load().conservative()

    def problem(degree):
        return problem_for(sc, est, envelope_for(sc, est, degree_deg=degree))[0]

    return sc, problem


def _point(ocp, rng):
    from planner.ocp import SCALE_T, SCALE_U, SCALE_X

    n = ocp.n
    X = np.c_[rng.uniform(0, 12000, n + 1), rng.uniform(0, 6000, n + 1), rng.uniform(500, 2500, n + 1),
              rng.uniform(-np.pi, np.pi, n + 1)]
    U = np.c_[rng.uniform(45, 70, n), rng.uniform(-0.08, 0.02, n), rng.uniform(-0.05, 0.05, n)]
    return np.r_[(X / SCALE_X).ravel(), (U / SCALE_U).ravel(), 300.0 / SCALE_T]


def test_the_parametric_nlp_is_the_baked_nlp(mini):
    """The NLP IPOPT sees, its constraints, their Jacobian and the Hessian of the Lagrangian, with
    the derivatives assembled from the body's and the rows' (parametric) and with CasADi's own of
    the whole NLP (baked): equal, with equal sparsity, on a segment and a guide mesh, and on a
    segment in the band form. Negative control: the same NLP filled with another failure's envelope
    gives other constraints."""
    from planner.collocation import Mesh
    from planner.ocp import OCP
    from planner.roles import GUIDE, SEGMENT

    _, problem = mini
    prob, other = problem(10.0), problem(2.0)
    rng = np.random.default_rng(5)
    from planner.envelope_constraint import EnvelopeConstraint

    env = prob.envelope
    band = dataclasses.replace(prob, envelope=EnvelopeConstraint(env.envelope, margin=env.margin, form="band"))
    cases = ((prob, SEGMENT, Mesh.uniform(2, 5)), (prob, GUIDE, Mesh.uniform(5, 4)),
             (band, SEGMENT, Mesh.uniform(2, 5)))
    for p, role, mesh in cases:
        par, baked = OCP(p, mesh, role, parametric=True), OCP(p, mesh, role, parametric=False)
        assert par.parametric is not None and baked.parametric is None
        x = _point(par, rng)
        lam = rng.normal(size=len(par.lbg))
        fp = [par.solver.get_function(k) for k in ("nlp_g", "nlp_jac_g", "nlp_hess_l")]
        fb = [baked.solver.get_function(k) for k in ("nlp_g", "nlp_jac_g", "nlp_hess_l")]
        pp, pb = par.parameter_vector(), baked.parameter_vector()
        gp, gb = np.array(fp[0](x, pp)).ravel(), np.array(fb[0](x, pb)).ravel()
        assert np.abs(gp - gb).max() < 1e-12
        Jp, Jb = fp[1](x, pp)[1], fb[1](x, pb)[1]
        assert Jp.sparsity() == Jb.sparsity()
        assert np.abs(np.array(Jp.nonzeros()) - np.array(Jb.nonzeros())).max() < 1e-9
        Hp, Hb = fp[2](x, pp, 1.0, lam), fb[2](x, pb, 1.0, lam)
        assert Hp.sparsity() == Hb.sparsity()
        scale = np.abs(np.array(Hb.nonzeros())).max()
        assert np.abs(np.array(Hp.nonzeros()) - np.array(Hb.nonzeros())).max() < 1e-11 * scale
        # the control: another failure's data in the same NLP
        o = other if p is prob else dataclasses.replace(
            other, envelope=EnvelopeConstraint(other.envelope.envelope, margin=env.margin, form="band"))
        g_other = np.array(fp[0](x, OCP(o, mesh, role, parametric=True).parameter_vector())).ravel()
        block = par.rows["envelope"]
        assert np.abs(g_other[block] - gp[block]).max() > 1e-3


def guides_on_shared_and_own_nlps(sc, first, second):
    """``second``'s guide planned on the NLPs that ``first``'s guide built (its first meshes at least)
    and on NLPs built for ``second`` itself: both found, the same to the last digit; returns the own."""
    from planner.guide import Guide
    from planner.ocp import builds_so_far, clear_built

    def guide(p):
        return Guide(p, sc.options.degree).solve(sc.start, sc.runway, sc.V0)

    clear_built()
    guide(first)
    before = builds_so_far()
    shared = guide(second)
    built_for_it = builds_so_far() - before
    clear_built()
    before = builds_so_far()
    own = guide(second)
    assert builds_so_far() - before > built_for_it      # the first meshes were first's
    assert shared.success and own.success
    assert np.array_equal(shared.X, own.X) and np.array_equal(shared.U, own.U) and shared.tf == own.tf
    return own


def test_a_solver_built_for_another_failure_plans_the_failure_as_one_built_for_it(mini):
    """The guide of a 10 deg jam planned on the NLPs built for a 2 deg jam (none built for the 10
    deg jam) is the one planned on NLPs built for the 10 deg jam itself, to the last digit; and the
    NLP with its envelope baked in finds the same plan to the solver's tolerance."""
    from planner.ocp import OCP, clear_built
    from planner.roles import GUIDE

    sc, problem = mini
    prob = problem(10.0)
    own = guides_on_shared_and_own_nlps(sc, problem(2.0), prob)
    plain = OCP(prob, own.mesh, GUIDE, parametric=False)
    lbx, ubx = plain.bounds(sc.start, sc.runway)
    ref = plain.solve(lbx, ubx, (own.X, own.U, own.tf))
    assert ref.success and ref.cost == pytest.approx(own.cost, rel=1e-5)
    clear_built()


def test_a_changed_formulation_builds_its_own_nlp(mini):
    """An NLP is shared only by problems it serves: the same structure (another failure) shares
    it, and so does another peak height (planner.world); another margin, another mesh or the other
    form build their own, and so does every envelope an NLP bakes in."""
    from planner.collocation import Mesh
    from planner.envelope_constraint import EnvelopeConstraint
    from planner.ocp import OCP, builds_so_far, clear_built
    from planner.roles import SEGMENT
    from planner.terrain import GaussianTerrain

    _, problem = mini
    prob, other = problem(10.0), problem(4.0)
    mesh = Mesh.uniform(1, 5)
    clear_built()

    def builds(p, m=mesh):
        n = builds_so_far()
        OCP(p, m, SEGMENT)
        return builds_so_far() - n

    assert builds(prob) == 1 and builds(prob) == 0 and builds(other) == 0
    env = prob.envelope
    wider = dataclasses.replace(prob, envelope=EnvelopeConstraint(env.envelope, margin=env.margin + 0.01))
    assert builds(wider) == 1
    t = prob.terrain
    assert isinstance(t, GaussianTerrain)
    higher = dataclasses.replace(t.peaks[0], height=t.peaks[0].height + 100.0)
    hill = dataclasses.replace(prob, terrain=dataclasses.replace(t, peaks=(higher, *t.peaks[1:])))
    assert builds(hill) == 0                                  # a world's numbers are parameters (tests/test_world.py)
    assert builds(prob, Mesh.uniform(2, 5)) == 1
    band = dataclasses.replace(prob, envelope=EnvelopeConstraint(env.envelope, form="band"))
    assert builds(band) == 1 and builds(band) == 0
    band2 = dataclasses.replace(prob, envelope=EnvelopeConstraint(other.envelope.envelope, form="band"))
    assert builds(band2) == 0                                 # the band form's data are parameters too
    assert builds(dataclasses.replace(prob, envelope=band.envelope), Mesh.uniform(3, 5)) == 1
    baked = OCP(band2, mesh, SEGMENT, parametric=False)       # an NLP that bakes its envelope in
    n = builds_so_far()
    assert OCP(band2, mesh, SEGMENT, parametric=False).parametric is None and builds_so_far() == n
    assert baked.parametric is None
    OCP(band, mesh, SEGMENT, parametric=False)
    assert builds_so_far() == n + 1                           # another envelope, baked: its own
    clear_built()


def test_the_prebuild_switch_is_validated():
    """``[flight] prebuild`` is a boolean: true by default, a number or a word refused naming the key."""
    from planner.scenario import Scenario, ScenarioError

    assert Scenario.from_dict(MINI).flight.prebuild is True
    assert Scenario.from_dict({**MINI, "flight": {"prebuild": False}}).flight.prebuild is False
    for bad in (1, "yes"):
        with pytest.raises(ScenarioError, match=r"\[flight\] prebuild"):
            Scenario.from_dict({**MINI, "flight": {"prebuild": bad}})


def test_the_main_job_plans_on_nlps_built_before_the_failure(paper_job):
    """``make plan`` (scenarios/paper.toml): its summary says what was built before the failure, in
    both forms, and that the plans built (almost) nothing after it. The counter it reports,
    ``planner.ocp.builds_so_far``, is seen counting a build and not a shared NLP in
    test_a_changed_formulation_builds_its_own_nlp (its control)."""
    import json

    p, out = paper_job
    assert p.returncode in (0, 3), p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["prebuilt"]["nlps"] >= 2 * 19 and s["prebuilt"]["envelope_forms"] == ["polar", "band"]
    assert s["nlps_built_after_failure"] <= 2          # a refinement's mesh at most


def test_the_prebuild_skips_a_template_degree_with_no_manoeuvre(monkeypatch):
    """The template is the estimator's middle trained degree, or the nearest one out with a
    manoeuvre; where none has one, nothing is built (the failure's NLPs are then built after it).
    Control: the middle degree itself where it has manoeuvres."""
    import planner.plan as plan
    from envelope.estimator import Estimator
    from planner.envelope_constraint import EmptyEnvelope
    from planner.scenario import Scenario

    sc, est = Scenario.from_dict(MINI), Estimator.load().conservative()
    degrees = list(est.meta["train_degrees_deg"])
    middle = degrees[len(degrees) // 2]
    class NoBuild:                                                        # the template's choice only
        def __init__(self, *args):
            pass

        def prebuild(self):
            pass

    monkeypatch.setattr(plan, "Piecewise", NoBuild)
    real = plan.problem_for
    assert plan.prebuild(sc, est, None).degree_deg == middle
    empty = {middle}

    real_envelope = plan.envelope_for

    def envelope_for(sc_, est_, degree_deg=None):        # an empty degree's envelope is never computed
        return SimpleNamespace(degree=degree_deg) if degree_deg in empty else real_envelope(sc_, est_, degree_deg=degree_deg)

    def problem_for(sc_, est_, env, trimmer=None, form=None):
        if env.degree in empty:
            raise EmptyEnvelope("no manoeuvre")
        return real(sc_, est_, env, trimmer, form)

    monkeypatch.setattr(plan, "envelope_for", envelope_for)
    monkeypatch.setattr(plan, "problem_for", problem_for)
    chosen = plan.prebuild(sc, est, None).degree_deg
    assert chosen != middle and abs(degrees.index(chosen) - degrees.index(middle)) == 1
    empty.update(degrees)
    none = plan.prebuild(sc, est, None)
    assert none.nlps == 0 and none.forms == () and np.isnan(none.degree_deg)
