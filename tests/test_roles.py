"""The planner's roles build their NLPs as the role table says (planner.roles), and the NLP's
parameters and constraint rows are named, not found by position."""
from __future__ import annotations

import numpy as np
import pytest

from tests.test_planner import MINI


@pytest.fixture(scope="module")
def problem():
    from envelope.estimator import Estimator
    from planner.plan import problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    return sc, problem_for(sc, Estimator.load().conservative())[0]


def test_the_parameters_are_filled_in_the_nlps_order():
    from planner.ocp import PARAMETERS, Target

    p = Target(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).parameters(7.0)
    assert dict(zip(PARAMETERS, p)) == {"target_x": 1.0, "target_y": 2.0, "target_h": 3.0, "target_psi": 4.0,
                                        "w_position": 5.0, "w_heading": 6.0, "t0": 7.0}
    assert not Target().parameters(0.0)[:6].any()             # no target: no terminal cost


def test_each_role_builds_the_rows_its_table_says(problem):
    """Transition rows on the flown roles only, end-clearance rows on the terminal-cost roles
    only, the role's deadline, clearance buffer and regularisation decay (the reference one-piece
    plan's alone is slow); the blocks tile the rows in order."""
    from planner.collocation import Mesh
    from planner.ocp import OCP
    from planner.roles import APPROACH, FLOWN_ONE_PIECE, GUIDE, ONE_PIECE, SEGMENT, WALL_S

    _, prob = problem
    mesh = Mesh.uniform(2, 4)
    n = mesh.n_nodes
    seen = {}
    assert [r.name for r in (ONE_PIECE, FLOWN_ONE_PIECE, GUIDE, SEGMENT, APPROACH) if r.slow_decay] == ["one-piece"]
    for role in (ONE_PIECE, FLOWN_ONE_PIECE, GUIDE, SEGMENT, APPROACH):
        ocp = OCP(prob, mesh, role)
        rows = ocp.rows
        blocks = sorted(rows.values(), key=lambda s: s.start)
        assert blocks[0].start == 0 and blocks[-1].stop == len(ocp.lbg)
        assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))
        assert rows["defects"] == slice(0, 4 * n) and rows["envelope"].stop - rows["envelope"].start == n
        n_trans = rows["transitions"].stop - rows["transitions"].start
        assert n_trans == (2 * 3 * (n - 1) if role.flown else 0)
        assert ("end clearance" in rows) == role.terminal_cost
        assert ("safe tail" in rows) == (role is SEGMENT) == (role.safe_tail_s > 0)
        assert ocp.max_wall_s == WALL_S[role.budget]
        assert ocp.options.get("ipopt.perturb_dec_fact") == (0.9 if role.slow_decay else None)
        seen[role.name] = ocp
    # the buffer: at the same point, a flown role's clearance rows are 25 m (scaled by 1/100) stricter
    from planner.ocp import SCALE_T, SCALE_U, SCALE_X

    X = np.tile([0.0, 0.0, 2500.0, 0.0], (n + 1, 1))     # at the start, far outside the approach zone
    x = np.r_[(X / SCALE_X).ravel(), (np.tile([55.0, -0.05, 0.0], (n, 1)) / SCALE_U).ravel(), 300.0 / SCALE_T]

    def clearance_rows(name):
        o = seen[name]
        g = np.asarray(o.solver.get_function("nlp_g")(x, o.parameter_vector())).ravel()
        return g[o.rows["clearance"]]

    assert np.allclose(clearance_rows("one-piece") - clearance_rows("guide"), 0.25, atol=1e-3)   # taper ~1 here
    assert np.allclose(clearance_rows("guide"), clearance_rows("segment"))


def test_an_approach_drops_its_end_clearance_rows_a_segment_keeps_them(problem):
    """end_fixed relaxes the named block, and only it (negative control: a segment's solve keeps it)."""
    import casadi as ca

    from planner.collocation import Mesh
    from planner.ocp import OCP
    from planner.roles import APPROACH

    sc, prob = problem
    ocp = OCP(prob, Mesh.uniform(1, 5), APPROACH)
    captured = {}

    class Spy:
        def __call__(self, **kw):
            captured.update(kw)
            raise StopIteration

    real, ocp.solver = ocp.solver, Spy()
    lbx, ubx = ocp.bounds(sc.start, sc.runway)
    n = ocp.n
    guess = (np.tile(sc.start.array(), (n + 1, 1)), np.tile([55.0, -0.05, 0.0], (n, 1)), 300.0)
    for end_fixed in (True, False):
        with pytest.raises(StopIteration):
            ocp.solve(lbx, ubx, guess, end_fixed=end_fixed)
        lbg = np.asarray(captured["lbg"])
        end = ocp.rows["end clearance"]
        assert np.all(np.isneginf(lbg[end])) == end_fixed
        rest = np.ones(len(lbg), bool)
        rest[end] = False
        assert np.array_equal(lbg[rest], ocp.lbg[rest])
    assert isinstance(real, ca.Function)


def test_a_segment_may_not_end_heading_into_a_hill_it_cannot_clear(problem):
    """The safe tail's rows (role SEGMENT): the same end state at 1500 m, 3 km short of MINI's
    3000 m peak, heading at it (north) and away from it (south), holding 55 m/s level: the first
    tail runs into the hill within 60 s and violates its rows, the second clears them."""
    from planner.collocation import Mesh
    from planner.ocp import OCP, SCALE_T, SCALE_U, SCALE_X
    from planner.roles import SEGMENT

    _, prob = problem
    ocp = OCP(prob, Mesh.uniform(1, 5), SEGMENT)
    n = ocp.n
    g = ocp.solver.get_function("nlp_g")

    def tail_rows(heading):
        X = np.tile([3000.0, 3000.0, 1500.0, heading], (n + 1, 1))
        x = np.r_[(X / SCALE_X).ravel(), (np.tile([55.0, 0.0, 0.0], (n, 1)) / SCALE_U).ravel(), 300.0 / SCALE_T]
        return np.asarray(g(x, ocp.parameter_vector())).ravel()[ocp.rows["safe tail"]]

    assert tail_rows(0.0).min() < 0          # toward the peak at (6000, 3000)
    assert tail_rows(np.pi).min() > 0        # away from it


def _tail_margin_m(problem, monkeypatch, points: int) -> float:
    """The safe tail's worst row [m] for an end 3000 m level at (4625, 3000) heading north at
    55 m/s: its tail passes over MINI's peak at (6000, 3000) 1375 m on, halfway between two of
    the samples 550 m (10 s) apart."""
    import planner.ocp as po
    from planner.collocation import Mesh
    from planner.roles import SEGMENT

    monkeypatch.setattr(po, "TAIL_POINTS", points)            # compiled in at construction
    ocp = po.OCP(problem[1], Mesh.uniform(1, 5), SEGMENT)
    g = ocp.solver.get_function("nlp_g")
    X = np.tile([4625.0, 3000.0, 3300.0, 0.0], (ocp.n + 1, 1))
    x = np.r_[(X / po.SCALE_X).ravel(), (np.tile([55.0, 0.0, 0.0], (ocp.n, 1)) / po.SCALE_U).ravel(), 300.0 / po.SCALE_T]
    return 100.0 * float(np.asarray(g(x, ocp.parameter_vector())).ravel()[ocp.rows["safe tail"]].min())


def test_the_safe_tail_is_checked_densely_enough_to_see_a_ridge_between_samples(problem, monkeypatch):
    """The tail is sampled every 2 s (TAIL_POINTS): the pass over the peak, 28 m short of the
    clearance and its buffer, violates its rows. Negative control: sampled every 10 s (the former
    6 points) the same tail passes, 62 m clear, because the peak lies between two samples (on
    scenarios/f16.toml, at 130 m/s, a planned tail crossed a ridge with 580 m of its 609.6 m)."""
    assert _tail_margin_m(problem, monkeypatch, 30) < -20.0


def test_negative_control_a_sparse_tail_misses_the_peak(problem, monkeypatch):
    assert _tail_margin_m(problem, monkeypatch, 6) > 50.0


def test_the_tracking_buffer_is_the_scenarios_on_flown_roles_only(problem, monkeypatch):
    """[planner] tracking_buffer_m reaches the flown roles' clearance rows: 60 m instead of the
    default 30 m lowers the same tail's worst row by 30 m (to the smooth taper's 0.05 m); the
    reference one-piece role keeps its 5 m whatever the scenario says. The key is validated."""
    from dataclasses import replace

    from planner.roles import ONE_PIECE, SEGMENT
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    base = _tail_margin_m(problem, monkeypatch, 30)
    wide = (problem[0], replace(problem[1], tracking_buffer_m=60.0))
    assert _tail_margin_m(wide, monkeypatch, 30) == pytest.approx(base - 30.0, abs=0.1)
    assert SEGMENT.clearance_buffer_m(60.0) == 60.0 and ONE_PIECE.clearance_buffer_m(60.0) == 5.0
    sc = Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "tracking_buffer_m": 60.0}})
    assert sc.options.tracking_buffer_m == 60.0
    with pytest.raises(ValueError, match="tracking_buffer_m"):
        Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "tracking_buffer_m": -1.0}})


@pytest.mark.parametrize("terrain", ["gaussians", "dem"])
def test_the_nlps_clearance_rows_are_the_terrains_clearance_node_by_node(problem, terrain):
    """The per-node clearance rows, built once as one Function and mapped over the nodes, are at
    every node the height over the terrain (numpy: planner.dense.clearance_margin, the dense
    check's own function, with its lateral lift) less the required clearance and the role's
    buffer, in the nodes' order: a row mapped to the wrong node, a wrong scale or a lost peak
    shows here. The states are random, over the peak's flanks; a DEM sampled from the same
    Gaussian every 50 m has one row a node. Negative control: the same rows read against the
    nodes reversed are far off."""
    import dataclasses

    import casadi as ca

    from planner.collocation import Mesh
    from planner.dense import clearance_margin
    from planner.ocp import OCP, SCALE_T, SCALE_U, SCALE_X
    from planner.roles import ONE_PIECE, SEGMENT
    from planner.terrain import GridTerrain

    _, prob = problem
    if terrain == "dem":
        xg, yg = np.arange(0.0, 14000.0, 50.0), np.arange(-2000.0, 9000.0, 50.0)
        Xg, Yg = np.meshgrid(xg, yg, indexing="ij")
        prob = dataclasses.replace(prob, terrain=GridTerrain(xg, yg, prob.terrain.elevation(Xg, Yg)))
    cl = prob.clearance
    xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
    required = ca.Function("r", [xs, ys], [cl.required_expr(xs, ys)])     # the NLP's smooth taper, as it is
    mesh = Mesh.uniform(3, 4)
    n = mesh.n_nodes
    rng = np.random.default_rng(7)
    X = np.c_[rng.uniform(3000, 9000, n + 1), rng.uniform(0, 6000, n + 1), rng.uniform(2500, 4000, n + 1),
              rng.uniform(-np.pi, np.pi, n + 1)]
    U = np.tile([55.0, -0.05, 0.0], (n, 1))
    w = np.r_[(X / SCALE_X).ravel(), (U / SCALE_U).ravel(), 300.0 / SCALE_T]
    for role in (SEGMENT, ONE_PIECE):
        ocp = OCP(prob, mesh, role)
        g = np.asarray(ocp.solver.get_function("nlp_g")(w, ocp.parameter_vector())).ravel()[ocp.rows["clearance"]]
        rows = g.reshape(n - 1, -1)                                  # nodes 1 .. n-1, each node's rows
        assert rows.shape[1] == (1 if terrain == "dem" else 1 + len(prob.terrain.peaks))
        nodes = X[1:n]
        taper = np.array([float(required(x, y)) for x, y in nodes[:, :2]]) / cl.h_cl
        smooth = np.array([float(required(x, y)) for x, y in nodes[:, :2]])
        sharp = cl.required(nodes[:, 0], nodes[:, 1])
        want = (clearance_margin(prob, nodes, role.lateral_buffer_m * taper) + sharp - smooth
                - role.clearance_buffer_m(prob.tracking_buffer_m) * taper)
        got = 100.0 * rows.min(axis=1)
        np.testing.assert_allclose(got, want, atol=2.0 if terrain == "dem" else 1e-6)
        assert np.ptp(want) > 500.0                                  # the nodes differ: the order matters
        assert np.max(np.abs(got[::-1] - want)) > 100.0              # control: the rows against the wrong nodes
