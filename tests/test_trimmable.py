"""Every flown manoeuvre trims (planner.trimmable): a piece whose manoeuvre the impaired aircraft
cannot trim is repaired before it is flown, or fails; it is never flown blind. The independent
truth is the trim itself, by continuation: the left aileron jammed at +10 deg descends steadily
at 60.5 m/s and 5775 m no steeper than -4.7 deg (SPEC §7 item 3: the installed thrust is floored
at zero, and at -4.8 deg it would have to be negative), yet its planning envelope admits -5 deg
there (measured on scenarios/aileron-left.toml, where such manoeuvres were flown)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from models.units import DEG

H, V, PSIDOT = 5775.0, 60.5, 1.62 * DEG      # a manoeuvre of the aileron-left flight that did not trim


@pytest.fixture(scope="module")
def left(trimmer):
    """The aileron-left scenario's problem, with its trim check, and its trimmer; planned on the table's
    boundary (its conservative margin at 10 deg is 0), without the scenario's flight margin, where the band
    that does not trim lies (with the flight margin the planning envelope leaves it out)."""
    import tomllib
    from pathlib import Path

    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario

    d = tomllib.loads(Path("scenarios/aileron-left.toml").read_text())
    sc = Scenario.from_dict({**d, "planner": {**d["planner"], "flight_margin": 0.0}})
    tr = trimmer(sc.failure(planned=True).label)
    problem = problem_for(sc, load_estimator(sc), trimmer=tr)[0]
    return sc, problem, tr


@pytest.fixture(scope="module")
def guide(left):
    """A guide down the manoeuvre that does not trim: from the aileron-left scenario's start, the
    steady right-turning helix at V, -5 deg and PSIDOT, to 3000 m (its first segments descend
    through H at -5 deg, which the planning envelope admits). The aileron-left flight's own guide
    did so until the tenth stop; its segments now descend no steeper than -3 deg (measured), so
    the false-safe band is reached on purpose here."""
    from planner.collocation import Mesh
    from planner.ocp import Solution, helix

    sc, _, _ = left
    g = -5.0 * DEG
    tf = (sc.start.h - 3000.0) / (V * np.sin(-g))
    mesh = Mesh.uniform(40, 4)
    t = (mesh.tau_states + 1) / 2 * tf
    X = np.column_stack(helix(np.array([sc.start.x, sc.start.y, sc.start.h, sc.start.psi]), (V, g, PSIDOT), t))
    U = np.tile([V, g, PSIDOT], (mesh.n_nodes, 1))
    return Solution(mesh, 0.0, float(tf), X, U, 0.0, True, "hand-made helix", 0, 0.0)


def test_continuation_confirms_the_manoeuvre_does_not_trim(left):
    """The truth the other tests rest on: marching gamma down from a trim at -4 deg, each step
    warm from the last, converges to -4.7 deg and no further; the planning envelope admits -5 deg."""
    from envelope.trim import CONVERGED

    _, problem, tr = left
    guess, last = None, None
    for g in np.arange(-4.0, -5.01, -0.1):
        b = tr.trim_points(H, V, g * DEG, PSIDOT, guess=guess, max_iter=200)
        if b.status[0] == CONVERGED:
            guess, last = b.z[0][:, None], g
    assert last == pytest.approx(-4.7)
    assert problem.envelope.value(H, V, -5 * DEG, PSIDOT)[0] > 0.05          # deep inside the estimate


def _solution(gammas_deg):
    """A hand-made piece at (H, V, PSIDOT), its nodes' flight-path angles given (the re-trim reads
    each node's altitude and manoeuvre only)."""
    from planner.collocation import Mesh
    from planner.ocp import Solution

    mesh = Mesh.uniform(1, len(gammas_deg))
    g = np.asarray(gammas_deg, float) * DEG
    t = (mesh.tau_states + 1) * 10.0
    X = np.column_stack([V * t, np.zeros_like(t), np.full_like(t, H), np.zeros_like(t)])   # the nodes at H
    U = np.column_stack([np.full(len(g), V), g, np.full(len(g), PSIDOT)])
    return Solution(mesh, 0.0, float(t[-1]), X, U, 0.0, True, "hand-made", 0, 0.0)


def test_the_untrimmable_manoeuvre_is_found_and_cut_toward_level_flight(left):
    from envelope.membership import in_mfe

    _, problem, tr = left
    check = problem.trim_check
    bad = check.untrimmed(_solution([-3.0, -3.0, -5.0, -3.0, -3.0]))
    assert [b.node for b in bad] == [2] and bad[0].why == "not converged"
    cut = check.cut(bad[0])
    assert cut.control == 1 and cut.lower and -4.7 * DEG <= cut.value <= -4.0 * DEG, cut.describe()
    b = tr.trim_points(H, V, cut.value, PSIDOT)
    assert in_mfe(b.status, b.stable, b.controllable)[0]                        # the cut manoeuvre trims
    # negative control: the same descent no steeper than -4 deg has nothing to cut
    assert check.untrimmed(_solution([-3.0, -3.0, -4.0, -3.0, -3.0])) == []


def test_a_cut_bounds_its_control_at_its_node_and_only_there(left):
    from planner.collocation import Mesh
    from planner.ocp import OCP, SCALE_U, State
    from planner.roles import SEGMENT
    from planner.trimmable import Cut

    _, problem, _ = left
    ocp = OCP(problem, Mesh.uniform(1, 5), SEGMENT)
    lbx, ubx = ocp.bounds(State(0.0, 0.0, H, 0.0), None, final_free=True)
    lo, hi = ocp.cut(lbx, ubx, [Cut(2, 1, True, -4.5 * DEG), Cut(3, 0, False, 58.0)])
    i, j = 4 * 6 + 3 * 2 + 1, 4 * 6 + 3 * 3 + 0
    assert lo[i] * SCALE_U[1] == pytest.approx(-4.5 * DEG) and hi[j] * SCALE_U[0] == pytest.approx(58.0)
    changed = np.flatnonzero((lo != lbx) | (hi != ubx))
    assert set(changed) == {i, j}
    # a cut past the other bound leaves the variable at that bound, never an empty box
    lo2, hi2 = ocp.cut(lbx, ubx, [Cut(2, 1, True, 1.0)])
    assert lo2[i] == hi2[i] == ubx[i]


def test_a_segment_through_the_false_safe_band_is_repaired_before_it_is_flown(left, guide):
    """The aileron-left scenario's first two segments, planned along the guide down the untrimmable
    manoeuvre with and without the check: without it (the negative control) some segment commands
    manoeuvres that do not trim; with it every segment's manoeuvres trim."""
    from planner.piecewise import Piecewise

    sc, problem, _ = left

    def first_segments(p, n=2):
        gen = Piecewise(p, sc.options).stream(sc.start, sc.runway, sc.V0, guide=guide)
        return [next(gen).solution for _ in range(n)]

    blind = first_segments(replace(problem, trim_check=None))
    assert sum(len(problem.trim_check.untrimmed(s)) for s in blind) > 0
    checked = first_segments(problem)
    assert all(s.success and problem.trim_check.untrimmed(s) == [] for s in checked)


def test_a_manoeuvre_that_no_cut_repairs_fails_the_piece_saying_which(left, guide, monkeypatch):
    """With no repairs allowed, a piece with an untrimmed manoeuvre fails, naming it (the stream then
    tries a fresh guide, and the flight its recovery hold, or the stream refuses): no segment it
    yields has an untrimmed manoeuvre."""
    import planner.segments as segments
    from planner.piecewise import Piecewise
    from planner.refusal import NoSafeTrajectory

    sc, problem, _ = left
    monkeypatch.setattr(segments, "TRIM_REPAIRS", 0)
    failed = []
    original = segments.Piece._trimmed

    def spy(self, *a):
        out = original(self, *a)
        if not out.success:
            failed.append(out.status)
        return out

    monkeypatch.setattr(segments.Piece, "_trimmed", spy)
    gen = Piecewise(problem, sc.options).stream(sc.start, sc.runway, sc.V0, guide=guide)
    flown = []
    try:
        for _ in range(6):
            flown.append(next(gen).solution)
    except NoSafeTrajectory as exc:
        assert "segment" in str(exc)
    assert failed and "do not trim the impaired aircraft after 0 repairs (first: node" in failed[0]
    assert all(problem.trim_check.untrimmed(s) == [] for s in flown)


def test_a_hold_and_a_spiral_are_manoeuvres_the_aircraft_trims(left):
    """The hold and the spiral down are chosen from the estimate in milliseconds; at 6000 m the
    left aileron's estimate puts -5 deg at 55-60 m/s well inside (the negative control: chosen
    without the trimmer, neither trims), so they are chosen among those the aircraft trims."""
    from envelope.membership import in_mfe
    from planner.hold import choose_hold, descent_hold
    from planner.ocp import State
    from planner.plan import envelope_for, load_estimator

    sc, _, tr = left
    env = envelope_for(sc, load_estimator(sc))
    start = State(0.0, 0.0, 6000.0, np.pi / 4)

    def trims(hold, altitudes):
        h = np.asarray(altitudes, float)
        b = tr.trim_points(h, np.full(h.shape, hold.V), np.full(h.shape, hold.gamma), np.full(h.shape, hold.psidot))
        return bool(in_mfe(b.status, b.stable, b.controllable).all())

    blind = choose_hold(env, sc.terrain, sc.clearance, start, 60.0, -5 * DEG, sc.runway, 60.0)
    assert not trims(blind, [6000.0])
    hold = choose_hold(env, sc.terrain, sc.clearance, start, 60.0, -5 * DEG, sc.runway, 60.0, trimmer=tr)
    assert trims(hold, [6000.0, 6000.0 + hold.V * np.sin(hold.gamma) * 60.0])
    spiral_blind = descent_hold(env, sc.terrain, sc.clearance, start, 1000.0, 60.0)
    assert not trims(spiral_blind, [6000.0])
    spiral = descent_hold(env, sc.terrain, sc.clearance, start, 1000.0, 60.0, trimmer=tr)
    assert trims(spiral, np.linspace(6000.0, 5000.0, 5)) and spiral.gamma < 0
