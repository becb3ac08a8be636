"""The planner: LGR collocation against independent values, the brachistochrone, terrain,
and small planning problems end to end (one piece, piecewise, infeasible requests)."""
from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

from planner.collocation import Mesh, differentiation_matrix, lgr_points, lgr_weights
from planner.terrain import Clearance, GaussianTerrain, GridTerrain, Peak

G = 9.80665


def test_lgr_points_and_weights_against_closed_form():
    """N = 3: tau = -1, (1 -+ sqrt 6)/5; w = 2/9, (16 + sqrt 6)/18, (16 - sqrt 6)/18."""
    r6 = math.sqrt(6)
    np.testing.assert_allclose(lgr_points(3), [-1, (1 - r6) / 5, (1 + r6) / 5], atol=1e-15)
    np.testing.assert_allclose(lgr_weights(lgr_points(3)), [2 / 9, (16 + r6) / 18, (16 - r6) / 18], atol=1e-15)
    np.testing.assert_allclose(lgr_points(2), [-1, 1 / 3], atol=1e-15)


@pytest.mark.parametrize("N", [2, 5, 12, 40])
def test_differentiation_and_quadrature_exactness(N):
    rng = np.random.default_rng(N)
    t = lgr_points(N)
    s = np.append(t, 1.0)
    D = differentiation_matrix(t, s)
    p = np.polynomial.Polynomial(rng.uniform(-1, 1, N + 1))             # degree N
    np.testing.assert_allclose(D @ p(s), p.deriv()(t), atol=1e-10 * max(1, N**2))
    w = lgr_weights(t)
    q = np.polynomial.Polynomial(rng.uniform(-1, 1, 2 * N - 1))         # degree 2N - 2
    Q = q.integ()
    assert w @ q(t) == pytest.approx(Q(1) - Q(-1), abs=1e-12)
    P = np.polynomial.legendre.Legendre.basis(2 * N - 1)               # degree 2N - 1: integral 0, not exact
    assert abs(w @ P(t)) > 1e-3


def test_mesh_blocks_and_interpolation():
    m = Mesh.uniform(5, 4)
    assert m.n_nodes == 20 and m.D.shape == (20, 21) and m.weights.sum() == pytest.approx(2.0)
    f = np.sin(2 * m.tau_states)[:, None]
    tau = np.linspace(-1, 1, 101)
    np.testing.assert_allclose(m.interpolate_states(f, tau)[:, 0], np.sin(2 * tau), atol=2e-4)
    np.testing.assert_allclose(m.D @ f[:, 0], 2 * np.cos(2 * m.tau), atol=5e-3)


def brachistochrone(mesh: Mesh) -> float:
    """Minimum time from (0, 10) to (10, 5) under gravity (x' = v sin u, y' = -v cos u, v' = g cos u)."""
    n = mesh.n_nodes
    X, U, T = ca.SX.sym("X", n + 1, 3), ca.SX.sym("U", n), ca.SX.sym("T")
    f = ca.horzcat(X[:n, 2] * ca.sin(U), -X[:n, 2] * ca.cos(U), G * ca.cos(U))
    w = ca.vertcat(ca.vec(X), U, T)
    lb, ub = np.full(w.shape[0], -np.inf), np.full(w.shape[0], np.inf)
    for i, j, v in ((0, 0, 0.0), (0, 1, 10.0), (0, 2, 0.0), (n, 0, 10.0), (n, 1, 5.0)):
        lb[j * (n + 1) + i] = ub[j * (n + 1) + i] = v
    lb[3 * (n + 1):-1], ub[3 * (n + 1):-1] = 0.0, np.pi
    lb[-1], ub[-1] = 0.1, 10.0
    S = ca.nlpsol("b", "ipopt", {"x": w, "f": T, "g": ca.vec(ca.DM(mesh.D) @ X - T / 2 * f)},
                  {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    x0 = np.concatenate([np.linspace(0, 10, n + 1), np.linspace(10, 5, n + 1), np.linspace(0, 10, n + 1),
                         np.ones(n), [2.0]])
    r = S(x0=x0, lbx=lb, ubx=ub, lbg=0, ubg=0)
    assert S.stats()["success"]
    return float(r["x"][-1])


@pytest.mark.parametrize("mesh", [Mesh.global_(30), Mesh.uniform(10, 4)], ids=["global", "multi-interval"])
def test_brachistochrone(mesh):
    assert brachistochrone(mesh) == pytest.approx(1.8016, rel=1e-3)


def test_gaussian_terrain_and_constraints():
    ter = GaussianTerrain((Peak(0, 0, 1000, 500, 800), Peak(2000, 0, 1500, 700, 700)))
    x, y = np.array([0.0, 2000, 1000, 5000]), np.zeros(4)
    np.testing.assert_allclose(ter.elevation(x, y)[:2], [1000, 1500])
    assert ter.elevation(1000.0, 0.0) == pytest.approx(max(1000 * np.exp(-4), 1500 * np.exp(-(1000 / 700) ** 2)))
    cl = Clearance(300.0, (10_000.0, 0.0), 5000.0)
    xs, ys, hs = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    f = ca.Function("c", [xs, ys, hs], [ca.vertcat(*ter.clearance_exprs(xs, ys, hs, cl))])
    for xv in (0.0, 1000.0, 2000.0):
        h = float(ter.elevation(xv, 0.0)) + 300.0
        assert float(ca.mmin(f(xv, 0.0, h))) == pytest.approx(0.0, abs=0.5)      # min over Gaussians
    assert cl.required(10_000.0, 0.0) == 0.0 and cl.required(0.0, 0.0) == 300.0
    assert cl.required(7500.0, 0.0) == pytest.approx(150.0)


@pytest.mark.parametrize("name", ["jacksboro_fault_dem.npz", "topobathy.npz"])
def test_real_dem(name):
    ter = GridTerrain.load(f"sample:{name}")
    ix, iy = len(ter.x) // 3, len(ter.y) // 2
    assert ter.elevation(ter.x[ix], ter.y[iy]) == pytest.approx(ter.z[ix, iy], abs=1e-6)
    xs, ys, hs = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    cl = Clearance(0.0, (0.0, 0.0), 1.0)
    f = ca.Function("c", [xs, ys, hs], [ter.clearance_exprs(xs, ys, hs, cl)[0]])
    pts = np.column_stack([np.linspace(ter.x[5], ter.x[-5], 7), np.linspace(ter.y[5], ter.y[-5], 7)])
    for px, py in pts:       # the CasADi spline and the numpy spline agree between nodes too
        assert -float(f(px, py, 0.0)) == pytest.approx(float(ter.elevation(px, py)), abs=2.0)
    assert ter.z.min() >= 0.0   # water floored at sea level


# ---------------------------------------------------------------------------- planning
MINI = {
    "name": "mini",
    "failure": {"kind": "rudder", "degree_deg": 10.0},
    "start": {"x_m": 0.0, "y_m": 0.0, "h_m": 2500.0, "heading_deg": 0.0, "V_mps": 55.0},
    "runway": {"x_m": 12000.0, "y_m": 6000.0, "h_m": 0.0},
    "terrain": {"kind": "gaussians", "clearance_m": 300.0, "approach_radius_m": 6000.0,
                "peaks": [{"x_m": 6000.0, "y_m": 3000.0, "height_m": 3000.0, "sx_m": 1500.0, "sy_m": 1500.0}]},
    "planner": {"continuation": [20, 60, 120], "degree": 4, "segment_drop_m": 200.0, "segment_nodes": 5},
}


@pytest.fixture(scope="module")
def mini_plans(gtm):
    from envelope.estimator import Estimator
    from envelope.trim import Trimmer
    from planner.plan import run
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    est = Estimator.load()
    tr = Trimmer(gtm, sc.failure_label, jit=False)
    return sc, run(sc, "one-piece", est, tr), run(sc, "piecewise", est, tr)


def test_plans_are_safe_and_flyable(mini_plans):
    sc, one, pw = mini_plans
    for res in (one, pw):
        s = res.summary
        assert s["feasible"], s.get("reason")
        assert s["min_clearance_m"] >= 300.0 and s["clearance_violations"] == 0
        assert s["envelope_violations"] == 0 and s["trim_envelope_violations"] == 0
        assert s["retrim_failures"] == 0
        h = res.histories
        assert h.h[0] == pytest.approx(2500.0) and h.h[-1] == pytest.approx(0.0, abs=1e-6)
        assert np.hypot(h.x[-1] - 12000, h.y[-1] - 6000) < 1e-3
        assert np.all(np.abs(h.phi) <= np.deg2rad(30) + 1e-9) and np.all(h.alpha <= np.deg2rad(10.5) + 1e-9)
        assert np.all(h.rudder == pytest.approx(np.deg2rad(10.0)))
    # on this small case the flown-plan settings of the segments (a 30 m
    # buffer on a 300 m clearance, manoeuvre-transition limits) cost a little more than the plain optimum
    assert pw.summary["cost"] <= 1.15 * one.summary["cost"]
    assert pw.summary["segments"] > 3 and pw.summary["realtime"]


def test_dynamics_hold_between_nodes(mini_plans):
    """The dense states integrate the kinematics: x(t) - x(0) = int V cos(gamma) cos(psi) dt."""
    _, one, _ = mini_plans
    sol = one.solutions[0]
    t = np.linspace(sol.t0, sol.tf, 4001)
    X, U = sol.states_at(t), sol.controls_at(t)
    xdot = U[:, 0] * np.cos(U[:, 1]) * np.cos(X[:, 3])
    hdot = U[:, 0] * np.sin(U[:, 1])
    from scipy.integrate import trapezoid
    assert trapezoid(xdot, t) == pytest.approx(X[-1, 0] - X[0, 0], rel=2e-3, abs=20.0)
    assert trapezoid(hdot, t) == pytest.approx(X[-1, 2] - X[0, 2], rel=2e-3, abs=10.0)


def test_cli_contract(gtm, tmp_path):
    import subprocess
    import sys

    import pandas as pd

    scen = tmp_path / "mini.toml"
    scen.write_text(_toml(MINI))
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "planner", "--scenario", str(scen), "--mode", "piecewise", "--out",
                        str(out), "--no-trim-check"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    for k in ("mode", "feasible", "planning_time_s", "traverse_time_s", "nodes", "segments", "cost",
              "segment_planning_s", "min_clearance_m", "envelope_violations", "retrim_failures",
              "retrim_ms_per_manoeuvre"):
        assert k in s, k
    df = pd.read_csv(out / "trajectory.csv")
    for c in ("t_s", "x_north_m", "y_east_m", "h_m", "heading_deg", "V_mps", "gamma_deg", "psidot_degps", "alpha_deg", "beta_deg",
              "phi_deg", "theta_deg", "throttle", "elevator_deg", "aileron_deg", "rudder_deg"):
        assert c in df.columns, c
    assert (out / "contour_map.png").is_file() and (out / "segment_times.png").is_file()
    # the one writer of both commands (planner.writer): the main job's keys and files, less the flight's
    assert s["verdict_class"] == "plan found" and s["reason"].endswith("(trim check skipped)")
    assert {"scenario", "stage_s", "frame", "envelope_mode"} <= set(s) and "plan" in s["stage_s"]
    assert (out / "trajectory.h5").is_file() and (out / "trajectory.geojson").is_file()
    assert not (out / "report.html").exists() and not (out / "flown_vs_planned.png").exists()


def _toml(d: dict) -> str:
    lines = [f'name = "{d["name"]}"']
    for sec, v in d.items():
        if sec == "name":
            continue
        lines.append(f"[{sec}]")
        for k, x in v.items():
            if isinstance(x, str):
                lines.append(f'{k} = "{x}"')
            elif isinstance(x, list) and x and isinstance(x[0], dict):
                items = ", ".join("{" + ", ".join(f"{a} = {b}" for a, b in e.items()) + "}" for e in x)
                lines.append(f"{k} = [{items}]")
            else:
                lines.append(f"{k} = {json.dumps(x)}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("change,why,cause", [
    ({"start": {**MINI["start"], "x_m": 6000.0, "y_m": 3000.0}}, "inside the terrain", "start"),
    ({"terrain": {**MINI["terrain"], "peaks": [
        {"x_m": 12000.0 + 4500 * math.cos(a), "y_m": 6000.0 + 4500 * math.sin(a), "height_m": 6000.0,
         "sx_m": 1500.0, "sy_m": 1500.0} for a in np.linspace(0, 2 * math.pi, 13)[:-1]]}}, "no corridor", "no-plan"),
])
def test_infeasible_requests_say_why(gtm, change, why, cause):
    from envelope.estimator import Estimator
    from envelope.trim import Trimmer
    from planner.plan import run
    from planner.scenario import Scenario

    sc = Scenario.from_dict({**MINI, **change})
    res = run(sc, "piecewise", Estimator.load(), Trimmer(gtm, sc.failure_label, jit=False))
    assert not res.summary["feasible"] and why in res.summary["reason"]
    assert "no safe trajectory" in res.summary["reason"] and res.summary["refusal_cause"] == cause


def test_bad_scenarios():
    from planner.scenario import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match="inside the terrain"):
        Scenario.from_dict({**MINI, "runway": {"x_m": 6000.0, "y_m": 3000.0, "h_m": 0.0}})
    with pytest.raises(ScenarioError, match="travel"):
        Scenario.from_dict({**MINI, "failure": {"kind": "rudder", "degree_deg": 45.0}})
    with pytest.raises(ScenarioError, match=r"as \[runway\] or as several \[\[runways\]\]"):
        Scenario.from_dict({k: v for k, v in MINI.items() if k != "runway"})
    with pytest.raises(ScenarioError, match="missing section"):
        Scenario.from_dict({k: v for k, v in MINI.items() if k != "terrain"})
    with pytest.raises(ScenarioError, match="must be a number"):
        Scenario.from_dict({**MINI, "start": {**MINI["start"], "h_m": "high"}})
    with pytest.raises(ScenarioError, match="flight_margin"):
        Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "flight_margin": -0.1}})
    with pytest.raises(ScenarioError, match="unknown key"):
        Scenario.from_dict({**MINI, "planner": {**MINI["planner"], "segment_node": 5}})


def test_straight_in_approach_is_flown_straight(monkeypatch):
    """From a 4-deg glide path 6 km before the threshold over flat ground, the approach goes
    straight in: no loop, no dive at the end (the clearance buffer of flown plans tapers to the
    threshold as the required clearance does; a constant one cannot be met near the runway).

    This approach takes IPOPT about 970 iterations, 5.2 s on the developers' machine, against its
    6 s deadline: on a loaded or slower machine the deadline's fallback (the finer approach mesh)
    answers instead, with a turn. The test checks the optimum, so the deadline is lifted here;
    what a deadline does is tests/test_deadlines.py's."""
    from envelope.estimator import Estimator
    from planner import roles
    from planner.piecewise import Piecewise, concatenate
    from planner.plan import problem_for
    from planner.scenario import Scenario

    monkeypatch.setitem(roles.WALL_S, "approach", 120.0)

    # 50 m/s: inside the reserved envelope of the 10 deg jam on a 4 deg descent (40 m/s is its slow edge)
    sc = Scenario.from_dict({**MINI, "start": {"x_m": 0.0, "y_m": 0.0, "h_m": 420.0, "heading_deg": 0.0,
                                               "V_mps": 50.0},
                             "runway": {"x_m": 6000.0, "y_m": 0.0, "h_m": 0.0},
                             "terrain": {"kind": "gaussians", "clearance_m": 300.0, "approach_radius_m": 10000.0,
                                         "peaks": []}})
    problem, _, _ = problem_for(sc, Estimator.load().conservative())
    segs = Piecewise(problem).plan(sc.start, sc.runway, 50.0)
    assert segs[-1].final and all(s.solution.success for s in segs)
    t, X, U = concatenate(segs)
    assert np.abs(np.rad2deg(X[:, 3])).max() < 10.0                      # heading stays on the runway's
    assert np.all(np.diff(X[:, 0]) > 0)                                  # always closer to the threshold
    path = np.hypot(np.diff(X[:, 0]), np.diff(X[:, 1])).sum()
    assert path < 1.02 * 6000.0
    assert np.abs(np.diff(U[-4:, 0])).max() < 2.0                        # no last-second speed change
    assert np.all(np.abs(np.diff(U[:, 0])) <= problem.udot_max[0] * np.diff(t)[:len(U) - 1] + 1e-6)   # nor a fast one


def test_a_landing_heading_opposite_the_guess_is_reached():
    """A Monte Carlo case (still air, 8.4 deg jam; here over flat ground): its first guess
    arrives at the threshold heading about 180 deg off the imposed landing heading. With the
    heading as sin(psi_f - psi_rw) = 0, cos >= 0, IPOPT's restoration stopped at that stationary
    point of the infeasibility and all three guides were refused ("Infeasible_Problem_Detected",
    measured); as a bound on the unwrapped final heading (planner.ocp.final_heading) the guide
    converges and lands on the heading."""
    from envelope.estimator import Estimator
    from planner.piecewise import Piecewise
    from planner.plan import problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict({**MINI, "failure": {"degree_deg": 8.36},
                             "start": {"x_m": 16307.0, "y_m": -6578.0, "h_m": 3316.0, "heading_deg": 235.7,
                                       "V_mps": 54.3},
                             "runway": {"x_m": 0.0, "y_m": 0.0, "h_m": 0.0, "heading_deg": 315.6},
                             "terrain": {"kind": "gaussians", "peaks": []}})
    problem, _, _ = problem_for(sc, Estimator.load().conservative())
    pw = Piecewise(problem)
    _, _, make = pw.guide.guesses(sc.start, sc.runway, sc.V0)[0]
    psi_guess = make()[1][-1, 3]
    assert math.cos(psi_guess - sc.runway.heading) < -0.5          # the guess arrives the opposite way
    guide = pw.guide.solve(sc.start, sc.runway, sc.V0)
    assert guide.success
    err = guide.X[-1, 3] - sc.runway.heading
    assert abs(math.sin(err)) < 1e-6 and math.cos(err) > 0


def test_envelope_constraint_admits_nothing_past_the_networks_boundary(monkeypatch):
    """The NLP's smooth envelope (polar B-splines) lies inside the networks' own boundary, on
    the database's slices and midway between them; without the bulge correction it does not."""
    import planner.envelope_constraint as ecm
    from envelope.estimator import Estimator, shipped_path

    env = Estimator.load(shipped_path(0.0)).conservative().envelope(20.0)   # the plain MFE: a 20 deg jam has one
    H, G = np.meshgrid(np.r_[env.h, 0.5 * (env.h[1:] + env.h[:-1])],
                       np.r_[env.gamma, 0.5 * (env.gamma[1:] + env.gamma[:-1])], indexing="ij")
    bV, bP, ok = env.estimator.boundary(H.ravel(), G.ravel(), np.full(H.size, 20.0), allow_extrapolation=True)
    h, g = np.repeat(H.ravel()[ok], bV.shape[1]), np.repeat(G.ravel()[ok], bV.shape[1])

    def worst(ec):                      # > 0: the NLP admits a point on (or past) the true boundary
        return float(ec.value(h, bV[ok].ravel(), g, bP[ok].ravel()).max())

    assert worst(ecm.EnvelopeConstraint(env)) <= 1e-3
    monkeypatch.setattr(ecm, "CORRECTION_ROUNDS", 0)
    assert worst(ecm.EnvelopeConstraint(env)) > 0.01


@pytest.mark.parametrize("h_now,h_target", [(5000.0, 4800.0), (4700.0, 4800.0), (4500.0, 4800.0), (4800.0, 4810.0)])
def test_segment_end_altitude_window(h_now, h_target):
    """The window a segment must end in: near the guide's step, never above the start, and never
    empty (an aircraft already below the guide's step once gave IPOPT lbx > ubx)."""
    from planner.segments import end_window

    lo, hi = end_window(200.0, h_now, h_target)
    assert lo < hi <= h_now
    assert hi <= h_target + 20.0 and lo <= h_target - 100.0


def test_guess_for_an_aircraft_inside_its_clearance_band():
    """Mid-flight, an aircraft 200 m above a hill with 600 m of clearance required is boxed in by
    its own clearance: the route search refuses it, and the guess routes over the terrain alone
    (the NLP still imposes the clearance)."""
    from planner.guess import NoRoute, initial_guess, route
    from planner.ocp import Runway, State

    ter = GaussianTerrain((Peak(0.0, 0.0, 2000.0, 4000.0, 4000.0),))
    cl = Clearance(600.0, (20000.0, 0.0), 6000.0)
    start, rw = State(0.0, 0.0, 2200.0, 0.0), Runway(20000.0, 0.0, 0.0)
    with pytest.raises(NoRoute):
        route(ter, cl, start, rw, from_start=True)
    t, X, U, tf = initial_guess(ter, cl, start, rw, 50.0)
    assert X[0, :3] == pytest.approx([0.0, 0.0, 2200.0]) and X[-1, :3] == pytest.approx([20000.0, 0.0, 0.0], abs=1.0)
