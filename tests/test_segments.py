"""A real-time piece is flown only where its whole path clears the terrain, between its nodes
too (planner.segments.Piece.plan): the finest mesh's path, which nothing checked before, cut
78 m below the clearance in a Monte Carlo case (case 17 of configs/montecarlo.toml, flown 357 m
above the hills where 610 m were required)."""
from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.test_planner import MINI


def finest(problem, options):
    """The segments' pieces, tried on their finest NLP only (where the chain ends)."""
    from planner.segments import SEGMENT_INTERVALS, Segments

    seg = Segments(problem, options.segment_nodes, options.segment_drop_m)
    seg.intervals = lambda leg: SEGMENT_INTERVALS[-1:]
    return seg


@pytest.fixture(scope="module")
def hidden_peak():
    """The first leg of MINI, its finest segment solved, and the same problem with a narrow peak
    put under the middle of that path's longest node interval, where no node sees it."""
    from envelope.estimator import Estimator
    from planner.dense import clearance_margin
    from planner.piecewise import Piecewise, Progress
    from planner.plan import problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    est = Estimator.load().conservative()
    problem = problem_for(sc, est)[0]
    pw = Piecewise(problem, sc.options)
    guide = pw.guide.solve(sc.start, sc.runway, sc.V0)
    leg = pw.leg(guide, Progress(sc.start.array(), 0.0, 0.0, None), sc.runway)
    assert not leg.final
    sol = finest(problem, sc.options).plan(leg)
    assert sol.success
    t = sol.t
    k = int(np.argmax(np.diff(t)))
    mid = sol.states_at([0.5 * (t[k] + t[k + 1])])[0]
    top = mid[2] - sc.clearance.h_cl + 150.0          # the dense path 150 m below the clearance there
    d = copy.deepcopy(MINI)
    d["terrain"]["peaks"].append({"x_m": float(mid[0]), "y_m": float(mid[1]), "height_m": float(top),
                                  "sx_m": 60.0, "sy_m": 60.0})
    sc2 = Scenario.from_dict(d)
    problem2 = problem_for(sc2, est)[0]
    assert clearance_margin(problem2, sol.X).min() > 0          # no node sees the peak ...
    assert clearance_margin(problem2, sol.dense()[1]).min() < -50  # ... the path between them cuts it
    return problem2, sc2, leg, sol


def test_a_finest_segment_that_cuts_between_its_nodes_is_repaired(hidden_peak):
    from planner.dense import CLEARANCE_TOL_M, clearance_margin
    from planner.segments import SEGMENT_INTERVALS

    problem, sc, leg, cutting = hidden_peak
    seg = finest(problem, sc.options)
    ocp = seg.ocp(SEGMENT_INTERVALS[-1])
    lbx, ubx = seg.bounds(ocp, leg)
    # the negative control: from the cutting path, IPOPT alone calls it a success (no node sees
    # the peak), and it cuts: what was flown before
    raw = seg._solve(ocp, lbx, ubx, leg, cutting)
    assert raw.success and -clearance_margin(problem, raw.dense()[1]).min() > 50.0
    sol = seg._clear(ocp, lbx, ubx, leg, raw)
    assert sol.success, sol.status
    # the clearance and the buffer kept between the nodes too (far from the approach zone: no taper)
    assert clearance_margin(problem, sol.dense()[1]).min() >= seg.role.clearance_buffer_m() - CLEARANCE_TOL_M


def test_a_cut_that_no_repair_removes_is_a_failed_piece(hidden_peak, monkeypatch):
    """With no repairs allowed, the cutting path is returned as failed, saying why (the stream
    then tries a fresh guide and, in flight, a hold): never a success."""
    import planner.segments as segments

    problem, sc, leg, cutting = hidden_peak
    monkeypatch.setattr(segments, "REPAIRS", 0)
    seg = finest(problem, sc.options)
    ocp = seg.ocp(segments.SEGMENT_INTERVALS[-1])
    lbx, ubx = seg.bounds(ocp, leg)
    sol = seg._clear(ocp, lbx, ubx, leg, seg._solve(ocp, lbx, ubx, leg, cutting))
    assert not sol.success
    assert "below the terrain clearance and its buffer between its nodes after 0 repairs" in sol.status


def test_the_finest_mesh_is_always_checked(hidden_peak, monkeypatch):
    """Piece.plan hands the finest NLP's successful solution to the repair (before, it was
    returned unchecked)."""
    import planner.segments as segments

    problem, sc, leg, _ = hidden_peak
    seen = []
    real = segments.Piece._clear
    monkeypatch.setattr(segments.Piece, "_clear", lambda self, *a: seen.append(a[-1]) or real(self, *a))
    monkeypatch.setattr(segments, "bad_intervals", lambda problem, sol: np.array([0]))   # every mesh "fails"
    sol = segments.Segments(problem, sc.options.segment_nodes, sc.options.segment_drop_m).plan(leg)
    assert len(seen) == 1 and len(seen[0].mesh.breaks) - 1 == segments.SEGMENT_INTERVALS[-1]
    assert sol.success


@pytest.mark.parametrize("psidot_degps", [0.0, 3.0, -9.0, 1e-5])
def test_the_helix_is_the_dynamics_integrated(psidot_degps):
    """planner.ocp.helix (the safe tail's and the hold's path) against eqs. 27-30 integrated by
    RK4 in small steps, in a wind; its CasADi form gives the same numbers. Negative control: the
    helix without the wind misses by the wind's drift."""
    import casadi as ca

    from planner.disturbances import Wind
    from planner.ocp import dynamics, helix

    wind = Wind(8.0, 250.0)
    X0, U = np.array([100.0, -200.0, 2000.0, 0.7]), np.array([55.0, np.deg2rad(-3.0), np.deg2rad(psidot_degps)])
    X, dt = X0.copy(), 0.05
    for _ in range(int(60 / dt)):
        k1 = np.array(dynamics(X, U, wind))
        k2 = np.array(dynamics(X + dt / 2 * k1, U, wind))
        k3 = np.array(dynamics(X + dt / 2 * k2, U, wind))
        k4 = np.array(dynamics(X + dt * k3, U, wind))
        X = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    wind_at_start = Wind(8.0, 250.0)           # no shear: the drift at X0's altitude is the drift throughout
    got = np.array(helix(X0, U, 60.0, wind_at_start))
    assert np.allclose(got, X, atol=1e-3)
    assert np.hypot(*(np.array(helix(X0, U, 60.0))[:2] - X[:2])) == pytest.approx(8.0 * 60, rel=1e-6)
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 3)
    f = ca.Function("helix", [xs, us], [ca.vertcat(*helix(ca.vertsplit(xs), ca.vertsplit(us), 60.0, wind))])
    assert np.allclose(np.array(f(X0, U)).ravel(), got, atol=1e-9)


def test_a_piece_need_not_be_above_its_buffer_before_its_first_free_node(hidden_peak):
    """In flight a piece starts where the aircraft is, which may be inside the 30 m buffer: before
    the first free node the path need only be no lower than its start; from it on, the buffer
    holds (far from the runway, over flat ground, 300 m of clearance required). Negative
    controls: lower than the start before the first node, or inside the buffer after it."""
    from planner.segments import Segments

    problem, sc, _, _ = hidden_peak
    seg = Segments(problem, sc.options.segment_nodes, sc.options.segment_drop_m)

    class Path:                        # a solution's node times and dense path, and nothing else
        t = np.array([0.0, 10.0, 20.0])

        def __init__(self, h):
            self.h = np.asarray(h, float)

        def dense(self):
            n = len(self.h)
            return np.linspace(0, 20, n), np.column_stack([np.full(n, -30e3), np.full(n, -30e3), self.h,
                                                           np.zeros(n)]), None

    assert seg._deficit(Path([310, 312, 335, 331, 340]))[0] <= 0.0      # starts 10 m into the buffer
    assert seg._deficit(Path([310, 305, 335, 331, 340]))[0] == pytest.approx(5.0)
    assert seg._deficit(Path([310, 312, 335, 320, 340]))[0] == pytest.approx(10.0)


def test_a_segment_whose_fresh_guide_fails_is_refused_naming_the_segment(monkeypatch):
    """A segment that fails is tried once more along a fresh guide from its start; where that
    guide is refused too, the refusal names the segment and says why both failed (the windy
    campaign's case 21 read "in flight: no descent to the runway ...", no segment named).
    Negative control: the stream's first guide, refused, is refused as the guide's own answer."""
    from dataclasses import replace

    from envelope.estimator import Estimator
    from planner.guide import Guide
    from planner.piecewise import Piecewise
    from planner.plan import problem_for
    from planner.refusal import NoSafeTrajectory
    from planner.scenario import Scenario
    from planner.segments import Segments

    sc = Scenario.from_dict(MINI)
    pw = Piecewise(problem_for(sc, Estimator.load().conservative())[0], sc.options)
    real_guide, real_plan = Guide.solve, Segments.plan
    calls = []

    def guide(self, *a, **k):
        calls.append(1)
        if len(calls) > 1:
            raise NoSafeTrajectory("no safe trajectory: refused by the test")
        return real_guide(self, *a, **k)

    monkeypatch.setattr(Guide, "solve", guide)
    monkeypatch.setattr(Segments, "plan",
                        lambda self, leg: replace(real_plan(self, leg), success=False, status="failed by the test"))
    with pytest.raises(NoSafeTrajectory) as exc:
        next(pw.stream(sc.start, sc.runway, sc.V0, first_index=7))
    assert str(exc.value) == ("no safe trajectory: segment 7 failed (failed by the test), and the fresh guide "
                              "from its start: refused by the test")
    calls[:] = [1]                                       # control: the stream's first guide refused
    with pytest.raises(NoSafeTrajectory) as exc:
        next(pw.stream(sc.start, sc.runway, sc.V0))
    assert str(exc.value) == "no safe trajectory: refused by the test"


def _steady_solution(n_intervals: int, nodes: int, psidot_flown: float, duration: float = 150.0):
    """A solution whose path is the steady right turn of 3 deg/s at 50 m/s, level, and whose
    manoeuvres at the nodes say ``psidot_flown``."""
    from planner.collocation import Mesh
    from planner.ocp import Solution, helix
    from models.units import DEG

    mesh = Mesh.uniform(n_intervals, nodes)
    t = (mesh.tau_states + 1) * duration / 2
    X = np.column_stack(helix(np.zeros(4), (50.0, 0.0, 3.0 * DEG), t))
    U = np.tile([50.0, 0.0, psidot_flown], (mesh.n_nodes, 1))
    return Solution(mesh, 0.0, duration, X, U, 0.0, True, "", 0, 0.0)


def test_the_manoeuvres_fly_the_path_they_were_planned_with():
    """planner.dense.flown_path_mismatch integrates a piece's manoeuvres, blended node to node, and
    compares with its path: a steady turn whose nodes say that turn is flown to 1 m. Negative
    control: nodes that say 2 deg/s fly a path kilometres off the 3 deg/s circle."""
    from planner.dense import flown_path_mismatch
    from models.units import DEG

    assert flown_path_mismatch(_steady_solution(3, 10, 3.0 * DEG)) < 1.0
    assert flown_path_mismatch(_steady_solution(3, 10, 2.0 * DEG)) > 1000.0


def test_a_long_segment_is_planned_on_a_mesh_fine_enough_for_its_turns(monkeypatch):
    """A segment starts on one interval per 50 s of its guide stretch, and a mesh whose manoeuvres
    do not fly its path (PATH_TOL_M) is refined: the finest is taken as it is. Negative control:
    a 150 s turn of 450 deg as one 5-node interval (the former default mesh) is 200 m off what its
    manoeuvres fly; on the mesh it is now given, three intervals of 10 nodes, under a metre."""
    from planner import segments
    from planner.dense import flown_path_mismatch
    from models.units import DEG

    leg = type("L", (), {"duration": 150.0})()
    seg = segments.Segments.__new__(segments.Segments)
    assert seg.intervals(leg) == (3,)
    leg.duration = 40.0
    assert seg.intervals(leg) == (1, 2, 3)
    leg.duration = 60.0
    assert seg.intervals(leg) == (2, 3)
    assert flown_path_mismatch(_steady_solution(3, 10, 3.0 * DEG)) < 0.1 * segments.PATH_TOL_M
    coarse = _steady_solution(1, 5, 3.0 * DEG)          # control: the circle as one quartic
    assert flown_path_mismatch(coarse) > 5 * segments.PATH_TOL_M


def test_again_plans_the_yielded_leg_once_more_from_the_later_state(monkeypatch):
    """planner.piecewise.Again: a segment ready too late to fly is planned again, for the same leg
    and under the same index, from the state sent; the next plain send moves on to the next leg.
    Negative control: a plain send in its place moves on (the index advances)."""
    from types import SimpleNamespace

    import planner.piecewise as pw
    from planner.ocp import State

    legs = []
    sol = SimpleNamespace(X=np.zeros((2, 4)), U=np.zeros((1, 3)), t0=0.0, tf=10.0, success=True)
    stream = pw.Piecewise.__new__(pw.Piecewise)
    stream.problem, stream.build_s = None, 0.0
    stream.leg = lambda guide, at, runway: legs.append(at) or SimpleNamespace(final=False, t_guide_end=at.t_guide + 10)
    stream._solve = lambda leg: sol
    monkeypatch.setattr(pw, "running_cost", lambda problem, s: 0.0)

    def run(second):
        legs.clear()
        gen = stream.stream(State(0.0, 0.0, 1000.0, 0.0), None, 50.0, guide=object())
        first = next(gen)
        nxt = gen.send(np.array([1.0, 2.0, 3.0, 4.0, 50.0, 0.0, 0.0]))
        again = gen.send(second)
        return first, nxt, again

    first, nxt, again = run(pw.Again(np.array([5.0, 6.0, 7.0, 8.0, 51.0, 0.0, 0.0])))
    assert (first.index, nxt.index, again.index) == (0, 1, 1)
    assert np.allclose(legs[-1].state, [5, 6, 7, 8]) and legs[-1].u[0] == 51.0
    assert legs[-1].t_guide == legs[-2].t_guide                      # the same leg of the guide
    _, _, moved = run(np.array([5.0, 6.0, 7.0, 8.0, 51.0, 0.0, 0.0]))      # control: a plain send
    assert moved.index == 2 and legs[-1].t_guide > legs[-2].t_guide


def _guide_leg(offset):
    """A leg along the steady 3 deg/s turn of :func:`_steady_solution` (as its guide), from a state
    ``offset`` (dx, dy, dh, dpsi) off the guide's at the stretch's start, and an object with a mesh."""
    from types import SimpleNamespace

    from planner.collocation import Mesh
    from planner.ocp import Runway
    from planner.segments import Leg

    guide = _steady_solution(3, 10, np.deg2rad(3.0))
    state = guide.states_at([30.0])[0] + np.asarray(offset, float)
    leg = Leg(state, 0.0, None, guide, 30.0, 75.0, Runway(0.0, 0.0, 0.0), False)
    return leg, SimpleNamespace(mesh=Mesh.uniform(1, 10))


def test_a_segments_guess_flies_the_guides_manoeuvres_from_where_the_aircraft_is():
    """A leg that starts off its guide (20 m above, 150 m aside, 10 deg off its heading) is guessed
    as the guide's stretch moved rigidly to its start: the same steady turn, flown from there, to
    the closed-form helix (planner.ocp.helix). Negative control: moving only the guess's first node
    (the guess until the eighteenth stop, which took paper.toml's segment 28 into a 122 s loop for a
    43 s stretch) leaves the next node 150 m off that helix."""
    from planner.ocp import helix

    leg, ocp = _guide_leg((0.0, 150.0, 20.0, np.deg2rad(10.0)))
    X, U, tf = leg.guess_on(ocp, None)
    t = (ocp.mesh.tau_states + 1) / 2 * leg.duration
    truth = np.column_stack(helix(leg.state, (50.0, 0.0, np.deg2rad(3.0)), t))
    assert np.allclose(X, truth, atol=1e-6)
    assert np.allclose(U, [50.0, 0.0, np.deg2rad(3.0)]) and tf == pytest.approx(leg.duration)
    first_only = leg.guide.states_at(leg.t_guide + t)
    first_only[0] = leg.state
    assert np.hypot(*(first_only[1, :2] - truth[1, :2])) > 100.0


@settings(max_examples=60, deadline=None)
@given(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(-500.0, 500.0), st.floats(-np.pi, np.pi),
       st.floats(30.0, 90.0), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1))
def test_a_moved_steady_manoeuvre_is_the_same_manoeuvre_from_the_new_start(dx, dy, dh, dpsi, V, gamma, psidot):
    """planner.guess.moved_to is a symmetry of paper eqs. 27-30 in still air: any steady helix,
    moved to any start, is the helix of the same manoeuvre from that start."""
    from planner.guess import moved_to
    from planner.ocp import helix

    t = np.linspace(0.0, 120.0, 13)
    a = np.array([1000.0, -2000.0, 3000.0, 0.4])
    b = a + np.array([dx, dy, dh, dpsi])
    u = (V, gamma, psidot)
    moved = moved_to(np.column_stack(helix(a, u, t)), b)
    assert np.allclose(moved, np.column_stack(helix(b, u, t)), atol=1e-6)


def test_the_approachs_guess_starts_where_the_aircraft_is_and_ends_at_the_guides_end():
    """The approach's end is fixed at the threshold: its guess (the guide's stretch, offset to the
    leg's start, the offset fading to none at the end) starts at the leg's state and ends where the
    guide does. Negative control: the segments' rigid move, turned by 10 deg about the start, ends
    over 100 m from the guide's end (170 m here)."""
    from dataclasses import replace

    from planner.guess import moved_to

    leg, ocp = _guide_leg((0.0, 150.0, 20.0, np.deg2rad(10.0)))
    leg = replace(leg, final=True)
    X, _, _ = leg.guess_on(ocp, None)
    end = leg.guide.states_at([leg.t_guide_end])[0]
    assert np.allclose(X[0], leg.state) and np.allclose(X[-1], end)
    rigid = moved_to(leg.guide.states_at(leg.t_guide + (ocp.mesh.tau_states + 1) / 2 * leg.duration), leg.state)
    assert np.hypot(*(rigid[-1, :2] - end[:2])) > 100.0


def test_the_approachs_guess_keeps_the_whole_turns_of_the_flown_heading():
    """The flown heading and the guide's count their turns each on their own: a leg that starts a full
    turn (and 10 deg) off its guide's heading is guessed turning as its guide turns, the 10 deg
    fading and the full turn kept to the end. Negative control: the whole offset faded (the guess until
    the twenty-seventh stop) drifts a full turn that no turn rate of the guess flies (paper.toml's
    approach began 3.14 from feasible and took 216 iterations; 92 with the turn kept)."""
    from dataclasses import replace

    leg, ocp = _guide_leg((0.0, 150.0, 20.0, 2 * np.pi + np.deg2rad(10.0)))
    leg = replace(leg, final=True)
    X, _, _ = leg.guess_on(ocp, None)
    tau = (ocp.mesh.tau_states + 1) / 2
    guide = leg.guide.states_at(leg.t_guide + tau * leg.duration)
    assert X[0, 3] == pytest.approx(leg.state[3]) and X[-1, 3] == pytest.approx(guide[-1, 3] + 2 * np.pi)
    assert np.allclose(X[:, :3], guide[:, :3] + (1.0 - tau)[:, None] * (leg.state[:3] - guide[0, :3]))
    assert np.abs(np.diff(X[:, 3] - guide[:, 3])).sum() <= np.deg2rad(10.0) + 1e-9
    faded = guide + (1.0 - tau)[:, None] * (leg.state - guide[0])
    assert np.abs(np.diff(faded[:, 3] - guide[:, 3])).sum() > 6.0
