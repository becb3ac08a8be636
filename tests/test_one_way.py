"""A one-way-turning aircraft's guide (issue 11 item 7): a rudder jam of 15 deg leaves the GTM
turning one way only (at most 0.4 deg/s the other way, at every altitude), and a guess that turns
both ways (a route's corners) is a topology IPOPT keeps and cannot fly: its guide failed from
every state but one along the first hold. The one-way guess flies the route's corners the long
way round (:func:`planner.guess.one_way_path`), and an aircraft that cannot fly straight either
(a 16-deg jam turns at 1.25 deg/s at least) flies a trochoid."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.guess import one_way_path

ROOT = Path(__file__).resolve().parents[1]
R = 1000.0


def _turning(P):
    """The heading of a polyline's steps (unwrapped) [rad]."""
    d = np.diff(P, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_corner_the_other_way_is_the_long_turn_round(sign):
    """North 10 km, then a corner toward the aircraft's forbidden side: a 90 deg turn that way is
    the long turn its own way, about 270 deg. Analytic: the corner is left one turn radius before
    it, on a circle centred R abeam, and the path leaves the circle on its tangent to the next
    point, so it turns 360 deg - (|bearing from the centre| - asin(R / distance from the centre))
    = 280.4 deg. Every step turns its way or not at all, no tighter than the radius, and the path
    ends on the last point. Control: the polyline itself turns 90 deg the forbidden way."""
    pts = np.array([[0.0, 0.0], [10_000.0, 0.0], [10_000.0, -sign * 10_000.0]])
    P = one_way_path(pts, 0.0, sign, R)
    psi = _turning(P[:-1])
    dpsi = np.diff(psi)
    assert np.all(sign * dpsi >= -1e-9)                              # never the other way
    assert np.all(np.abs(dpsi) <= 25.0 / R + 1e-9)                   # never tighter than the radius
    rel = pts[2] - np.array([9_000.0, sign * R])                     # the next point from the turn's centre
    turned = 2 * np.pi - (abs(np.arctan2(rel[1], rel[0])) - np.arcsin(R / np.hypot(*rel)))
    assert sign * (psi[-1] - psi[0]) == pytest.approx(turned, abs=np.deg2rad(1.5))
    assert np.rad2deg(turned) == pytest.approx(280.4, abs=0.1)
    assert P[-1] == pytest.approx(pts[-1])
    assert np.hypot(*(P[-2] - pts[-1])) <= 25.0 + 1e-9               # arrives there, not jumps there
    control = _turning(pts)
    assert sign * (control[-1] - control[0]) == pytest.approx(-0.5 * np.pi)


def test_a_corner_its_own_way_is_the_short_turn():
    """The same corner for an aircraft that turns that way: about 90 deg, as the polyline."""
    pts = np.array([[0.0, 0.0], [10_000.0, 0.0], [10_000.0, 10_000.0]])
    psi = _turning(one_way_path(pts, 0.0, 1.0, R)[:-1])
    assert psi[-1] - psi[0] == pytest.approx(0.5 * np.pi, abs=np.deg2rad(2.0))


def test_a_last_point_inside_the_turning_circle_is_still_reached():
    """The runway 300 m abeam the start, inside the 1 km turning circle: circling never points at
    it; the path flies on straight and comes round to it (a one-way vehicle's escape from its own
    circle), without a step the other way."""
    pts = np.array([[0.0, 0.0], [0.0, -300.0]])                      # abeam, on the left; right turns only
    P = one_way_path(pts, 0.0, 1.0, R)
    assert np.hypot(*(P[-2] - pts[-1])) <= 25.0 + 1e-9
    assert np.all(np.diff(_turning(P[:-1])) >= -1e-9)
    assert len(P) < 4 * 2 * np.pi * R / 25.0                        # not circling for ever


def test_an_aircraft_that_cannot_fly_straight_flies_a_trochoid():
    """Turning left only, between 1 km and 3 km of radius (never straight: a 16-deg jam turns at
    1.25 deg/s at least), 30 km to go: every step turns left, no looser than 3 km and no tighter
    than 1 km; the path reaches the point, and is as long as the trochoid's analytic drift says
    (2 (R_l - R) of way in each pi (R_l + R) of path) to 10 %. Control: free to fly straight, it is
    hardly longer than the way."""
    D, Rl = 30_000.0, 3_000.0
    pts = np.array([[0.0, 0.0], [D, 0.0]])
    P = one_way_path(pts, 0.0, -1.0, R, loose_radius=Rl)
    dpsi = np.diff(_turning(P[:-1]))
    assert np.all(dpsi <= -25.0 / Rl + 1e-9) and np.all(dpsi >= -25.0 / R - 1e-9)
    assert np.hypot(*(P[-2] - pts[-1])) <= 25.0 + 1e-9
    length = np.hypot(*np.diff(P, axis=0).T).sum()
    assert length == pytest.approx(D * np.pi * (Rl + R) / (2 * (Rl - R)), rel=0.1)
    straight = one_way_path(pts, 0.0, -1.0, R)
    assert np.hypot(*np.diff(straight, axis=0).T).sum() < 1.01 * D


def _random_points(n: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(0.0, 5_000.0, n), rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def test_a_point_inside_the_tightest_turn_is_opened_up_and_reached():
    """A vehicle that turns right only and cannot fly straight (radii 1 km and 3 km) circles for
    ever a point that lies inside its tightest turn, loose while the point is ahead and tight once it
    is behind: 28 of 300 random points within 5 km (the default campaign's case 85, a 15-deg jam,
    circled the runway 2 km round for 716 km, a guess of 74 loops that no guide solved). Flown again,
    a point behind is first opened on the loosest turn: every one of the 300 is reached, each step
    turning right between the two radii, within 35 times the way to it. Control: the first pass
    alone runs those 28 to its step budget without reaching them."""
    import planner.guess as guess

    Rl = 3_000.0
    never = 0
    for w in _random_points():
        pts = np.array([[0.0, 0.0], w])
        P = one_way_path(pts, 0.0, 1.0, R, loose_radius=Rl)
        assert np.hypot(*(P[-2] - w)) <= 25.0 + 1e-9, w                     # arrives there, not jumps there
        dpsi = np.diff(_turning(P[:-1]))
        assert np.all(dpsi >= 25.0 / Rl - 1e-9) and np.all(dpsi <= 25.0 / R + 1e-9)
        assert len(P) <= 35 * (np.hypot(*w) + 2 * np.pi * R) / 25.0
        first, reached = guess._one_way_steered(pts, 0.0, 1.0, R, 25.0, Rl)
        never += not reached
        if reached:                                                      # a path that reached is kept as it was
            assert np.array_equal(first, P)
    assert never == 28


def test_a_one_way_path_always_ends(monkeypatch):
    """However its steering goes, a path is cut at ONE_WAY_MAX_FACTOR times the way and a turn and
    ends on its last point: a guess, never a hang in the planner. With the factor lowered to 1 a
    point 30 km away is cut at that bound and joined; control: at the default it is reached."""
    import planner.guess as guess

    pts = np.array([[0.0, 0.0], [30_000.0, 0.0]])
    bound = (30_000.0 + 2 * np.pi * R) / 25.0
    full = one_way_path(pts, 0.0, 1.0, R, loose_radius=3_000.0)
    assert np.hypot(*(full[-2] - pts[-1])) <= 25.0 + 1e-9
    monkeypatch.setattr(guess, "ONE_WAY_MAX_FACTOR", 1.0)
    P = one_way_path(pts, 0.0, 1.0, R, loose_radius=3_000.0)
    assert P[-1] == pytest.approx(pts[-1]) and len(P) <= bound + 2
    assert np.hypot(*(P[-2] - pts[-1])) > 1_000.0                          # cut, not reached


@pytest.fixture(scope="module")
def jams(gtm):
    """The paper's world with its jam at 15 deg and at 10 deg: (scenario, problem) each."""
    import tomllib

    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario

    out = {}
    for deg in (15.0, 10.0):
        d = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
        d = {**d, "failure": {**d["failure"], "degree_deg": deg}}
        sc = Scenario.from_dict(d)
        out[deg] = (sc, problem_for(sc, load_estimator(sc).conservative())[0])
    return out


def test_the_guide_tries_the_one_way_guess_first_where_the_envelope_turns_one_way(jams):
    """15 deg: the NLP's envelope turns left only (straight at best, to 0.25 deg/s), and the guide's
    first guess is the one-way spiral and route, which never turns right by more than rounding and
    never in a corner's kink (a polyline's corner is a turn rate of tens of deg/s). Control: the
    10 deg jam turns right at 2.7 deg/s at 6000 m and keeps the three guesses it had."""
    from planner.guess import MIN_TURN_RATE, other_way_rate
    from planner.piecewise import Piecewise

    sc, problem = jams[15.0]
    assert abs(other_way_rate(problem, sc.start.h)) <= np.deg2rad(0.3)       # the scan resolves 0.25 deg/s
    guesses = Piecewise(problem).guide.guesses(sc.start, sc.runway, sc.V0)
    assert guesses[0][0] == "a spiral and a route turning the envelope's way only" and len(guesses) == 4
    t, X, U, tf = guesses[0][2]()
    assert np.rad2deg(U[:, 2]).max() < 0.05 and np.rad2deg(U[:, 2]).min() > -3.0
    env = problem.envelope.envelope
    inside = env.contains(X[:, 2], U[:, 0], U[:, 1], U[:, 2])
    assert inside.mean() > 0.85                     # flown at the speeds deepest inside (at V0: 0.68)
    at_v0 = env.contains(X[:, 2], np.full(len(X), sc.V0), U[:, 1], U[:, 2])
    assert at_v0.mean() < 0.8                                          # control
    _, _, plain, _ = guesses[2][2]()                                   # the two-way spiral: kinks
    assert np.rad2deg(np.abs(plain[:, 2])).max() > 10.0

    sc10, problem10 = jams[10.0]
    assert other_way_rate(problem10, sc10.start.h) > 2 * MIN_TURN_RATE
    names = [n for n, _, _ in Piecewise(problem10).guide.guesses(sc10.start, sc10.runway, sc10.V0)]
    assert names == ["one loop turning the envelope's way", "a spiral at the envelope's turn radius",
                     "one loop the other way"]


@pytest.mark.slow
def test_the_one_way_guide_solves_where_the_two_way_guesses_did_not(jams):
    """From 33 s along the 15 deg jam's first hold (5846 m), the two-way guesses all failed (2500
    iterations each, infeasible in the defects; 500 s of CPU time): the one-way guess solves."""
    from planner.ocp import State
    from planner.piecewise import Piecewise

    sc, problem = jams[15.0]
    start = State(1864.8, 1138.8, 5845.8, 0.30)
    guide = Piecewise(problem).guide
    sol = guide.solve(start, sc.runway, 67.0)
    assert sol.success
    assert np.rad2deg(sol.U[:, 2]).max() < 0.5                          # it turns left only


def test_a_one_way_guess_descends_steeply_high_up_where_its_envelope_holds_only_steep_descents(monkeypatch):
    """A 16.3-deg jam (never straight) from 3800 m in the paper's world: high up its planning
    envelope holds only steep descents (at 3500 m none shallower than 2 deg), and its one-way route
    is long. Flown steeply while high and shallowly low down (planner.guess.one_way_descent), the
    first guess's flight-path angle is one the NLP's envelope holds (some airspeed and turn rate
    inside it) at every altitude along it. Control: the same guess descending evenly (its mean
    descent, about 1.4 deg, as before the eighteenth stop): a quarter of it flies a path angle that
    no manoeuvre of the envelope has at its altitude (in the default campaign such a guide failed:
    case 9)."""
    import tomllib

    import planner.guess as guess
    from planner.piecewise import Piecewise
    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario

    d = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
    d = {**d, "failure": {**d["failure"], "degree_deg": 16.3}, "start": {**d["start"], "h_m": 3800.0}}
    sc = Scenario.from_dict(d)
    problem = problem_for(sc, load_estimator(sc).conservative())[0]
    env, est = problem.envelope, problem.envelope.envelope
    VV, PP = (a.ravel() for a in np.meshgrid(np.linspace(np.nanmin(est.V), np.nanmax(est.V), 21),
                                             np.linspace(np.nanmin(est.psidot), np.nanmax(est.psidot), 41),
                                             indexing="ij"))

    def held() -> float:
        """The share of the guess's points (200 of them) whose altitude and path angle the NLP's
        envelope holds at some airspeed and turn rate."""
        name, _, make = Piecewise(problem).guide.guesses(sc.start, sc.runway, sc.V0)[0]
        assert name == "a spiral and a route turning the envelope's way only"
        t, X, U, tf = make()
        k = np.linspace(0, len(t) - 1, 200).astype(int)
        val = env.value(np.repeat(X[k, 2], VV.size), np.tile(VV, len(k)), np.repeat(U[k, 1], VV.size),
                        np.tile(PP, len(k))).reshape(len(k), -1)
        return float((val.max(axis=1) >= 0).mean())

    steep = held()
    monkeypatch.setattr(guess, "one_way_descent", lambda s, h0, h_rw: h0 - s * (h0 - h_rw) / s[-1])
    even = held()
    assert steep >= 0.98 and even <= 0.85, (steep, even)
