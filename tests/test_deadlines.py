"""Every solve has a deadline, and a deadline gives an answer (issue 11 item 7; issue 12 item 3):
IPOPT's max_wall_time on every NLP; a solve that meets it keeps its last iterate only if that
is feasible; a guide that fails tries its fallback guesses; a flight whose planning keeps
failing holds a steady manoeuvre and says why, never an exception or a hang."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper(gtm):
    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario

    sc = Scenario.load(ROOT / "scenarios" / "paper.toml")
    problem, _, _ = problem_for(sc, load_estimator(sc).conservative())
    assert problem.iteration_budgets                 # paper.toml fixes its planning latency
    # the wall-clock budgets of a measured-latency run, which these tests lower
    return sc, dataclasses.replace(problem, iteration_budgets=False)


def test_a_solve_past_its_deadline_is_not_a_success(paper):
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, problem = paper
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    late = MeshSolver(problem, GUIDE, 4, max_wall_s=1e-6)
    sol, _ = late.solve_mesh(late.mesh(20), sc.start, sc.runway, guess)
    assert not sol.success and sol.status.startswith("deadline of 1e-06 s: no feasible iterate")
    assert "most in the defects rows" in sol.status            # the guess's kinks: what to act on
    on_time = MeshSolver(problem, GUIDE, 4)                     # control: the role's budget solves it
    sol, _ = on_time.solve_mesh(on_time.mesh(20), sc.start, sc.runway, guess)
    assert sol.success and sol.status == "Solve_Succeeded"


def test_violation_tells_a_feasible_iterate_from_an_infeasible_one():
    from planner.ocp import FEASIBLE_TOL, violation

    lbx, ubx, lbg, ubg = np.zeros(3), np.ones(3), np.array([0.0, -np.inf]), np.array([0.0, 1.0])
    assert violation([0.5, 0.5, 1.0], [1e-6, -5.0], lbx, ubx, lbg, ubg) <= FEASIBLE_TOL
    assert violation([0.5, 0.5, 1.0], [0.01, -5.0], lbx, ubx, lbg, ubg) == pytest.approx(0.01)
    assert violation([0.5, 1.2, 1.0], [0.0, 0.0], lbx, ubx, lbg, ubg) == pytest.approx(0.2)
    assert violation([np.nan, 0.5, 0.5], [0.0, 0.0], lbx, ubx, lbg, ubg) == np.inf


def test_guide_falls_back_to_its_other_guesses_and_names_them(paper, monkeypatch):
    import planner.roles as roles
    from planner.guess import envelope_turn
    from planner.piecewise import Piecewise
    from planner.refusal import NoSafeTrajectory

    sc, problem = paper
    pw = Piecewise(problem)
    names = [n for n, _, _ in pw.guide.guesses(sc.start, sc.runway, sc.V0)]
    assert names == ["one loop turning the envelope's way", "a spiral at the envelope's turn radius",
                     "one loop the other way"]
    t, X, U, tf = pw.guide.guesses(sc.start, sc.runway, sc.V0)[1][2]()
    turned = np.unwrap(X[:, 3])[-1] - X[0, 3]
    sign = envelope_turn(problem, sc.start.h)[0]
    assert sign * turned > 2 * 2 * np.pi                          # the spiral: several loops, the envelope's way
    monkeypatch.setitem(roles.WALL_S, "guide", 1e-6)
    pw = Piecewise(problem)
    with pytest.raises(NoSafeTrajectory) as exc:
        pw.guide.solve(sc.start, sc.runway, sc.V0)
    msg = str(exc.value)
    assert all(n in msg for n in names) and "deadline of 1e-06 s" in msg
    assert "(the estimated envelope at 6000 m holds flight-path angles -5 to +" in msg     # what it had


@pytest.mark.parametrize("latency_s", [pytest.param(None, marks=pytest.mark.slow), 3.0])   # the same flight twice
def test_a_flight_whose_every_solve_times_out_holds_and_says_why(gtm, paper, monkeypatch, latency_s):
    """All budgets spent at once (a microsecond of wall clock for a measured planning latency;
    one iteration for a fixed latency, whose budgets are iterations): the co-simulation answers
    'no safe trajectory' with the budgets as its reason, and the aircraft has flown its hold
    meanwhile (no exception)."""
    import planner.roles as roles
    from planner.inflight import fly_from_failure
    from planner.plan import load_estimator

    import planner.inflight as inflight

    sc, _ = paper
    sc = dataclasses.replace(sc, flight=dataclasses.replace(sc.flight, planning_latency_s=latency_s))
    monkeypatch.setattr(inflight, "MAX_SPIRALS", 1)        # one spiral down shows it (five: 43 s of the suite)
    for role in roles.WALL_S:
        if latency_s is None:
            monkeypatch.setitem(roles.WALL_S, role, 1e-6)
        else:
            monkeypatch.setitem(roles.ITERATIONS, role, 1)
    res = fly_from_failure(sc, load_estimator(sc).conservative(), gtm)
    assert res.verdict == "no safe trajectory" and res.cause == "no-plan"
    spent = "deadline of 1e-06 s" if latency_s is None else "iteration budget of 1:"
    assert spent in res.reason and "spiral" in res.reason
    assert res.flight is not None and res.flight.t[-1] > 30.0     # it held a manoeuvre meanwhile
    assert np.ptp(res.flight.phi) < np.deg2rad(40)                # under control
    # refused where its last spiral begins, which is checked terrain-clear all the way down: the minute
    # flown on is the spiral's, not the terrain escape
    assert res.summary["escapes"] == []


def test_a_failed_solve_stopped_by_its_deadline_never_seeds_the_next(paper, monkeypatch):
    """Where a wall-clock deadline stops IPOPT depends on the machine's load; a failed iterate
    taken from there as the next solve's guess made paper.toml's plan differ from run to run
    with the same fixed latency (touchdown -151, -143 and +11 m along the runway). The
    continuation starts again from its own guess instead; a failure that IPOPT ended on its own
    (reproducible) still seeds the next mesh."""
    import contextlib
    import dataclasses

    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.onepiece import OnePiece
    from planner.options import PlannerOptions
    from planner.refusal import NoSafeTrajectory
    from planner.roles import FLOWN_ONE_PIECE

    sc, problem = paper
    op = OnePiece(problem, PlannerOptions(continuation=(20, 20)), FLOWN_ONE_PIECE)
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    seeds = []
    real = MeshSolver.solve_mesh

    def solve_mesh(self, mesh, start, runway, src):
        seeds.append(src)
        sol, step = real(self, mesh, start, runway, src)
        if len(seeds) == 1:        # the first mesh: as if its deadline had stopped it, infeasible
            sol = dataclasses.replace(sol, success=False, status="deadline of 3 s: no feasible iterate")
        return sol, step

    monkeypatch.setattr(MeshSolver, "solve_mesh", solve_mesh)
    with contextlib.suppress(NoSafeTrajectory):      # unrefined, it may cut a hill: only the seeds matter
        op.solve(sc.start, sc.runway, sc.V0, refine_rounds=0, guess=guess)
    assert seeds[1] is guess                          # started again from the guess, not the stopped iterate
    seeds.clear()

    def ended_by_ipopt(self, mesh, start, runway, src):   # control: IPOPT's own failure seeds the next
        seeds.append(src)
        sol, step = real(self, mesh, start, runway, src)
        if len(seeds) == 1:
            sol = dataclasses.replace(sol, success=False, status="Infeasible_Problem_Detected")
        return sol, step

    monkeypatch.setattr(MeshSolver, "solve_mesh", ended_by_ipopt)
    with contextlib.suppress(NoSafeTrajectory):      # unrefined, it may cut a hill: only the seeds matter
        op.solve(sc.start, sc.runway, sc.V0, refine_rounds=0, guess=guess)
    assert seeds[1] is not guess and not seeds[1].success


def test_a_failed_mesh_solve_is_retried_from_the_same_guess_with_the_retry_options(paper, monkeypatch):
    """MeshSolver retries a failed solve once, on the same mesh, from the same guess, with IPOPT's
    retry options (planner.ocp.IPOPT_RETRY); a solve that succeeds is not retried (control)."""
    import dataclasses

    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.ocp import OCP
    from planner.roles import GUIDE

    sc, problem = paper
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    calls = []
    real = OCP.solve

    def solve(self, lbx, ubx, g, **kw):
        calls.append((self.retry, g))
        sol = real(self, lbx, ubx, g, **kw)
        return sol if self.retry else dataclasses.replace(sol, success=False, status="Infeasible_Problem_Detected")

    ms = MeshSolver(problem, GUIDE, 4)
    monkeypatch.setattr(OCP, "solve", solve)
    sol, step = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess)
    assert [r for r, _ in calls] == [False, True] and all(np.array_equal(a, b) for a, b in zip(calls[0][1], calls[1][1]))
    assert sol.success and "retried after 'Infeasible_Problem_Detected'" in sol.status
    monkeypatch.setattr(OCP, "solve", real)
    calls.clear()
    ok, _ = MeshSolver(problem, GUIDE, 4).solve_mesh(ms.mesh(20), sc.start, sc.runway, guess)
    assert ok.success and "retried" not in ok.status                  # control: no retry of a success


def _case_19_problem(gtm):
    from envelope.trim import Trimmer
    from pipelines import montecarlo as mc
    from planner.plan import load_estimator, problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(mc.Campaign.load(ROOT / "configs" / "montecarlo-still.toml").scenario(19))
    trimmer = Trimmer(gtm, sc.failure_label, jit=False)
    return sc, problem_for(sc, load_estimator(sc).conservative(), trimmer=trimmer)[0]


def test_case_19_finds_its_guide_on_the_first_solve(gtm):
    """Monte Carlo case 19 of configs/montecarlo-still.toml (a -13.9 deg jam). With the estimator's
    margin applied by shifting each boundary point along its normal, its slices folded back on
    themselves, the NLP's envelope zig-zagged, and every guide guess met its 10 s deadline, the IPOPT
    log full of Hessian regularisation; once only the retry found the guide, and on later
    dependency versions nothing did (docs/montecarlo.md). With the slices eroded
    (envelope.estimator.erode) the first guess converges on its first solve (2 s measured), within
    its iteration budget, so that the test does not depend on the machine's speed. Negative control:
    the slow test below."""
    from planner.piecewise import Piecewise

    sc, problem = _case_19_problem(gtm)
    problem = dataclasses.replace(problem, iteration_budgets=True)
    guide = Piecewise(problem, sc.options).guide.solve(sc.start, sc.runway, sc.V0)
    assert guide.success and "retried" not in guide.status


@pytest.mark.slow
def test_with_the_normal_shift_case_19_has_no_guide_on_its_first_solve(gtm, monkeypatch):
    """Negative control of the test above (216 s measured): with the former normal shift as the
    estimator's conservative boundary, the guide is refused, or found only by a retry."""
    import envelope.estimator as estimator
    from planner.piecewise import Piecewise
    from planner.refusal import NoSafeTrajectory
    from tests.test_estimator import _normal_shift

    def shifted(u, w, margin):
        u2, w2 = _normal_shift(u, w, margin)
        a0 = 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum(1)
        a1 = 0.5 * (u2 * np.roll(w2, -1, 1) - np.roll(u2, -1, 1) * w2).sum(1)
        return u2, w2, (a1 > 0) & (a1 < a0)

    monkeypatch.setattr(estimator, "erode", shifted)
    sc, problem = _case_19_problem(gtm)
    problem = dataclasses.replace(problem, iteration_budgets=True)
    try:
        guide = Piecewise(problem, sc.options).guide.solve(sc.start, sc.runway, sc.V0)
        assert "retried" in guide.status
    except NoSafeTrajectory:
        pass


def test_a_failed_solve_names_the_constraints_it_violates_most():
    """A failed solve says which block of rows its last iterate violates most, and by how much
    (scaled), beyond the total: an engineer can tell a guess that IPOPT could not make consistent
    (defects) from terrain it could not clear (clearance) or an envelope it could not reach.
    Negative control: a feasible iterate names no violated block."""
    from planner.ocp import worst_rows

    blocks = {"defects": slice(0, 2), "clearance": slice(2, 4)}
    lbg, ubg = np.array([0.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, np.inf, np.inf])
    assert worst_rows(blocks, [1e-3, -0.2, 0.5, -3.0], lbg, ubg) == ("clearance", 3.0)
    assert worst_rows(blocks, [0.4, 0.0, 0.5, 2.0], lbg, ubg) == ("defects", 0.4)
    w, lbx, ubx = np.array([2.0]), np.array([0.0]), np.array([1.0])
    assert worst_rows(blocks, [0.4, 0.0, 0.5, 2.0], lbg, ubg, w, lbx, ubx) == ("variable bounds", 1.0)
    name, most = worst_rows(blocks, [0.0, 0.0, 0.5, 2.0], lbg, ubg)     # control: feasible
    assert most == 0.0


def test_a_fixed_latency_run_budgets_its_solves_in_iterations(paper, monkeypatch):
    """With a fixed planning latency (a reproducible run) each solve's budget is its role's IPOPT
    iterations (planner.roles.ITERATIONS), and the wall clock only guards a hang at WALL_GUARD times
    the role's seconds: where a wall-clock deadline stops IPOPT depends on the machine's load (the
    sweep's -10 deg jam: +40 m alone, +218 m beside another flight). A solve that spends its
    iterations keeps its last iterate only if feasible, as at a deadline. Negative control: the
    same budget does not bind a measured-latency run, whose budget is the wall clock."""
    import planner.roles as roles
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, measured = paper
    fixed = dataclasses.replace(measured, iteration_budgets=True)
    guess = first_guess(fixed, sc.start, sc.runway, sc.V0)
    ms = MeshSolver(measured, GUIDE, 4)                         # control: the wall clock's budget
    full, _ = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess, retry=False)
    assert full.success and full.iterations > 5
    # infeasible after one iteration; one iteration short of convergence, feasible to 1e-2 (the
    # violation there is rounding-sensitive: 95 iterations and feasible to 1e-4 on one machine, 78
    # and 1.1e-4 on another; the iterates between are far from feasible)
    import planner.ocp as ocp

    for cap, kept in ((1, False), (full.iterations - 1, True)):
        monkeypatch.setattr(ocp, "FEASIBLE_TOL", 1e-2 if kept else 1e-4)
        monkeypatch.setitem(roles.ITERATIONS, "guide", cap)
        ms = MeshSolver(fixed, GUIDE, 4)
        sol, _ = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess, retry=False)
        assert sol.iterations == cap and sol.success == kept
        assert sol.status.startswith(f"iteration budget of {cap}: "
                                     + ("feasible iterate kept" if kept else "no feasible iterate"))
    guarded = ms.ocp(ms.mesh(20))[0]
    assert guarded.max_wall_s == min(roles.WALL_GUARD * roles.WALL_S["guide"], roles.WALL_GUARD_MAX_S)
    assert guarded.cpu_guard and guarded.options["ipopt.max_cpu_time"] == guarded.max_wall_s
    assert "ipopt.max_wall_time" not in guarded.options          # the load's clock plays no part
    ms = MeshSolver(measured, GUIDE, 4)          # control: the same cap does not bind a measured-latency run
    again, _ = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess, retry=False)
    assert again.success and again.iterations == full.iterations


def test_a_refusal_says_what_the_envelope_holds_where_it_was_refused():
    """A guide's refusal names what the estimated envelope holds at the altitude it planned
    from (planner.refusal.envelope_at): the physical part of the answer. A 15-deg jam at 6000 m
    holds only descents (of 1-5 deg; 3-5 in the planning envelope, with its margins), a -15 deg jam the same
    turning the other way (the mirror image); lower down both hold climbs too. Negative control:
    a 25-deg jam, which keeps no manoeuvre with the reserve, says so."""
    from envelope.estimator import Estimator
    from planner.refusal import envelope_at

    est = Estimator.load()
    high = envelope_at(est.envelope(15.0), 6000.0)
    assert "at 6000 m holds flight-path angles -5 to -1 deg" in high and "never straight" not in high
    lo, hi = (float(s) for s in high.split("turning ")[1].split(" deg/s")[0].split(" to "))
    assert hi - lo > 5.0 and lo < 0 < hi
    mirror = envelope_at(est.envelope(-15.0), 6000.0)
    assert f"turning {-hi:+.1f} to {-lo:+.1f} deg/s" in mirror
    assert "flight-path angles -5 to +5 deg" in envelope_at(est.envelope(15.0), 1000.0)
    assert envelope_at(est.envelope(25.0), 6000.0) == "the estimated envelope has no manoeuvre at 6000 m"


def test_a_signal_inside_a_solve_unwinds_the_program(paper):
    """Ctrl-C or SIGTERM landing inside IPOPT is swallowed by CasADi, which returns
    NonIpopt_Exception_Thrown as if the solve had failed: a planner that went on would fly and
    exit 0 (a fresh-clone CI run did). Inside ``sigterm_as_interrupt`` the solve raises it again."""
    import os
    import signal
    import threading

    from models.outputs import sigterm_as_interrupt
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, problem = paper
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    solver = MeshSolver(problem, GUIDE, 4)
    mesh = solver.mesh(20)
    solver.solve_mesh(mesh, sc.start, sc.runway, guess)           # built and warm: the next solve is IPOPT only

    def solve_with_signal_after(delay_s):
        kill = threading.Timer(delay_s, os.kill, (os.getpid(), signal.SIGTERM))
        kill.start()
        try:
            return solver.solve_mesh(mesh, sc.start, sc.runway, guess)
        finally:
            kill.join()

    with sigterm_as_interrupt(), pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        solve_with_signal_after(0.05)
    # control: CasADi alone swallows the signal (handler raising, no record kept)
    old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        sol, _ = solve_with_signal_after(0.05)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert "NonIpopt_Exception_Thrown" in sol.status             # swallowed; the planner retried and went on


def test_a_flight_whose_planning_outlasts_its_allowance_is_refused_and_says_so(gtm, monkeypatch):
    """A flight's planning has a wall-time allowance ([flight] max_planning_wall_s): a fixed
    latency's budgets are IPOPT iterations, and where an iteration costs 0.7-1 s (the still-air
    campaign's -15.6 deg jam) the solves alone outlasted the campaign's 900 s. Past it the
    planner stops, and the flight is refused with the allowance as its reason while the hold is
    flown. Negative control: with the default allowance the same flight plans its first segment."""
    from envelope.estimator import Estimator
    from planner.inflight import fly_from_failure
    from planner.scenario import Scenario
    from tests.test_inflight import _first_segment_only
    from tests.test_planner import MINI

    _first_segment_only(monkeypatch)

    def fly(allowance_s):
        d = {**MINI, "flight": {"planning_latency_s": 3.0, "max_planning_wall_s": allowance_s}}
        return fly_from_failure(Scenario.from_dict(d), Estimator.load().conservative(), gtm)

    res = fly(1e-3)
    assert res.verdict == "no safe trajectory" and res.summary["refusal_cause"] == "allowance"
    assert "max_planning_wall_s" in res.reason and "s of CPU time" in res.reason and "allowance of 0.001 s" in res.reason
    assert res.summary["planning_allowance_clock"] == "CPU" and res.summary["planning_cpu_s"] > 1e-3
    assert "no segment flown, 0 spiral(s) down" in res.reason                 # where the planning had come to
    assert res.summary["planning_wall_s"] > 1e-3
    assert res.flight is not None and res.flight.t[-1] > 30.0 and np.ptp(res.flight.phi) < np.deg2rad(40)
    from planner.ocp import solves_so_far

    before = solves_so_far()
    ok = fly(480.0)
    assert "max_planning_wall_s" not in (ok.reason or "") and ok.summary["segments"] >= 1
    # the flight's ledger (planner.solve_log) counts what the process's own counter counted
    ledger = ok.summary["solves"]
    assert sum(r["solves"] for r in ledger["by_role"].values()) == solves_so_far() - before
    assert {"guide", "segment"} <= set(ledger["by_role"]) and ledger["slowest"]["cpu_s"] > 0


def test_the_allowance_stops_a_planning_call_between_its_solves(paper):
    """The allowance is checked before every NLP solve (planner.ocp.before_every_solve), the open
    step's time included: a planning call of many solves (one took the -15 deg jam's flight
    from under 480 s to 626 s) stops at its next solve, not at its end, with
    the open step in the record; the check raises once, and nothing is checked outside a planning
    step. Control: within the allowance the same solve goes ahead."""
    from planner.allowance import AllowanceSpent, PlanningClock
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.ocp import _this_thread, before_every_solve, solves_so_far
    from planner.roles import GUIDE

    sc, problem = paper
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    ms = MeshSolver(problem, GUIDE, 4)
    mesh = ms.mesh(20)
    clock = PlanningClock(latency_s=3.0, allowance_s=60.0)
    with before_every_solve(clock.check):
        clock.mark()
        sol, _ = ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)     # control: goes ahead
        assert sol.success
        clock.charge(clock.mark())
        clock.cpu_s = 59.9                         # the flight's planning so far: 0.1 s short of it
        clock.mark()
        t = time.process_time()
        while time.process_time() - t < 0.3:
            pass
        n = solves_so_far()
        with pytest.raises(AllowanceSpent, match="spent 60 s of CPU time on this flight, past its allowance of 60 s"):
            ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)
        assert solves_so_far() == n and clock.cpu_s >= 60.2          # stopped before it, and recorded
        sol, _ = ms.solve_mesh(mesh, sc.start, sc.runway, guess, retry=False)     # once only
        assert sol.success
    assert clock.check not in _this_thread().checks                   # the context removed its check


def test_a_fixed_latency_guards_its_solves_in_cpu_time_and_a_measured_one_on_the_wall_clock(paper, monkeypatch):
    """A fixed latency's hang guard is IPOPT's max_cpu_time, the process's CPU time, which a
    second process on the same cores does not spend; a measured latency's deadline is the wall
    clock. Both stop a solve with an answer, never an exception, and say which clock stopped it."""
    import planner.roles as roles
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, measured = paper
    monkeypatch.setitem(roles.WALL_S, "guide", 1e-9)
    fixed = dataclasses.replace(measured, iteration_budgets=True)
    guess = first_guess(fixed, sc.start, sc.runway, sc.V0)
    for problem, stopped in ((fixed, "CPU-time guard of 2e-08 s"), (measured, "deadline of 1e-09 s")):
        ms = MeshSolver(problem, GUIDE, 4)
        sol, _ = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess, retry=False)
        assert not sol.success and sol.status.startswith(f"{stopped}: no feasible iterate"), sol.status


def test_a_guide_solve_stopped_by_its_hang_guard_is_not_tried_again_on_its_guess(paper, monkeypatch):
    """A guide solve that meets its CPU-time guard ran away (the default campaign's cases 40 and 85:
    iterations of 0.3-4.5 s, against milliseconds, MUMPS factorising a regularised KKT matrix nearly
    dense), and its retry with the slow decay met the guard again (case 85: 283 + 290 s), as would a
    mesh twice as fine: the guide goes on to its next guess at once. Every guess guard-stopped, the
    guide is refused after one solve a guess, naming the guard. Negative control: a first guess that
    fails otherwise (its iteration budget) is retried, then solved on twice the nodes."""
    import planner.roles as roles
    from planner.guide import Guide
    from planner.ocp import solves_so_far
    from planner.refusal import NoSafeTrajectory

    sc, measured = paper
    fixed = dataclasses.replace(measured, iteration_budgets=True)

    def solves_to_refusal():
        guide = Guide(fixed, 4)
        before = solves_so_far()
        with pytest.raises(NoSafeTrajectory) as refused:
            guide.solve(sc.start, sc.runway, sc.V0)
        return solves_so_far() - before, len(guide.guesses(sc.start, sc.runway, sc.V0)), str(refused.value)

    with monkeypatch.context() as m:
        m.setitem(roles.WALL_S, "guide", 1e-9)
        n, guesses, reason = solves_to_refusal()
    assert n == guesses and reason.count("CPU-time guard of 2e-08 s") == guesses
    with monkeypatch.context() as m:
        m.setitem(roles.ITERATIONS, "guide", 1)
        n, guesses, reason = solves_to_refusal()
    assert n == guesses + 2 and "iteration budget of 1" in reason and "CPU-time guard" not in reason


def test_a_fixed_latency_allowance_counts_cpu_time_and_a_measured_one_wall_time():
    """The allowance of a reproducible run (a fixed latency) counts the process's CPU time, so
    that time the process waits for a core (here: asleep) does not bring its refusal nearer;
    a measured latency counts the wall clock, which it also flies. Negative control: the same
    0.3 s asleep spends the measured run's 0.2 s allowance."""
    import time

    from planner.allowance import AllowanceSpent, PlanningClock

    fixed = PlanningClock(latency_s=3.0, allowance_s=0.2)
    mark = fixed.mark()
    time.sleep(0.3)
    assert fixed.charge(mark) == 3.0                         # one solve's fixed charge (at least one)
    assert fixed.wall_s >= 0.3 and fixed.cpu_s < 0.1 and fixed.as_dict()["planning_allowance_clock"] == "CPU"
    measured = PlanningClock(latency_s=None, allowance_s=0.2)
    mark = measured.mark()
    time.sleep(0.3)
    with pytest.raises(AllowanceSpent, match="of wall time on this flight, past its allowance of 0.2 s"):
        measured.charge(mark)
    busy = PlanningClock(latency_s=3.0, allowance_s=0.2)      # CPU time spent does count
    mark = busy.mark()
    t = time.process_time()
    while time.process_time() - t < 0.3:
        pass
    with pytest.raises(AllowanceSpent, match="of CPU time"):
        busy.charge(mark)


def test_the_divergence_watch_stops_a_solve_after_its_multipliers_stay_past_the_bound():
    """planner.ocp.DivergenceWatch stops a solve (returns 1) at the DIVERGED_ITERATIONS-th iteration
    in a row whose largest constraint multiplier is past DIVERGED_LAMBDA, a NaN counting as past,
    and says at which. Negative controls: one iteration under the bound in the run starts it again;
    a reset forgets it."""
    from planner.ocp import DIVERGED_ITERATIONS, DIVERGED_LAMBDA, DivergenceWatch

    watch = DivergenceWatch(2, 3, 0)

    def iterate(lam_max: float) -> int:
        return int(watch(np.zeros(2), 0.0, np.zeros(3), np.zeros(2), np.array([0.0, lam_max, 1.0]), np.zeros(0)))

    big = 2 * DIVERGED_LAMBDA
    assert [iterate(big) for _ in range(DIVERGED_ITERATIONS - 1)] == [0] * (DIVERGED_ITERATIONS - 1)
    assert iterate(DIVERGED_LAMBDA) == 0 and watch.tripped_at is None     # at the bound is not past: the run ends
    assert [iterate(big) for _ in range(DIVERGED_ITERATIONS - 1)] == [0] * (DIVERGED_ITERATIONS - 1)
    assert iterate(np.nan) == 1 and watch.tripped_at == 2 * DIVERGED_ITERATIONS - 1
    watch.reset()
    assert watch.tripped_at is None and iterate(big) == 0


def test_a_guide_solve_whose_multipliers_diverge_is_solved_again_pivoting_for_sparsity(paper, monkeypatch):
    """With ``[planner] resolve_diverged_guides`` (Problem.resolve_diverged), a guide solve the
    divergence watch stops is solved once more from the same guess, MUMPS pivoting for sparsity,
    the barrier monotone (planner.ocp.RESOLVE_DIVERGED), and not retried with the slow decay after
    it. Here the watch's bound is lowered to 0, so that it stops the first solve. A solve it does
    not stop is the same to the bit as one without the watch (control: paper.toml's 20-node guide,
    whose multipliers stay far under the bound); without the option (the default) nothing is
    watched, so even the lowered bound stops nothing (control)."""
    import planner.ocp as ocp
    from planner.continuation import MeshSolver
    from planner.guess import first_guess
    from planner.roles import GUIDE

    sc, default = paper
    problem = dataclasses.replace(default, resolve_diverged=True)
    guess = first_guess(problem, sc.start, sc.runway, sc.V0)
    seen = []
    real = ocp.OCP.solve

    def solve(self, *a, **k):
        sol = real(self, *a, **k)
        seen.append((self.resolve_diverged, self.retry, sol.status))
        return sol

    monkeypatch.setattr(ocp.OCP, "solve", solve)
    plain, _ = MeshSolver(problem, dataclasses.replace(GUIDE, stop_diverged=False), 4).solve_mesh(
        MeshSolver(problem, GUIDE, 4).mesh(20), sc.start, sc.runway, guess)
    watched, _ = MeshSolver(problem, GUIDE, 4).solve_mesh(MeshSolver(problem, GUIDE, 4).mesh(20), sc.start,
                                                          sc.runway, guess)
    assert plain.success and watched.status == plain.status and watched.iterations == plain.iterations
    assert np.array_equal(watched.X, plain.X) and np.array_equal(watched.U, plain.U) and watched.tf == plain.tf
    seen.clear()
    monkeypatch.setattr(ocp, "DIVERGED_LAMBDA", 0.0)
    ms = MeshSolver(problem, GUIDE, 4)
    sol, step = ms.solve_mesh(ms.mesh(20), sc.start, sc.runway, guess)
    assert [(sp, r) for sp, r, _ in seen] == [(False, False), (True, False)]
    assert seen[0][2].startswith(ocp.DIVERGED_STATUS) and f"for {ocp.DIVERGED_ITERATIONS} iterations" in seen[0][2]
    again = f"solved again pivoting for sparsity, barrier monotone, after '{ocp.DIVERGED_STATUS}"
    assert sol.success and again in sol.status
    assert step.iterations > sol.iterations                     # the stopped solve's iterations are counted too
    seen.clear()
    off, _ = MeshSolver(default, GUIDE, 4).solve_mesh(ms.mesh(20), sc.start, sc.runway, guess)
    assert [(sp, r) for sp, r, _ in seen] == [(False, False)] and off.success and ocp.DIVERGED_STATUS not in off.status
    assert np.array_equal(off.X, plain.X)


def test_deferred_planning_time_adds_up(monkeypatch):
    """The envelope and problem set-up and the gust check are two deferred steps before the first
    plan (planner.inflight): both are charged with it. (Before, the second deferral replaced the
    first, and the set-up's time went uncharged.) Time is the clock's own, advanced by hand."""
    import planner.allowance as al

    now = {"t": 0.0}
    monkeypatch.setattr(al.time, "perf_counter", lambda: now["t"])
    monkeypatch.setattr(al.time, "thread_time", lambda: now["t"])
    clock = al.PlanningClock(latency_s=None, allowance_s=100.0)
    for step_s in (2.0, 0.5):                      # the set-up, then the check
        m = clock.mark()
        now["t"] += step_s
        clock.defer(m)
    m = clock.mark()
    now["t"] += 1.0                                # the first plan's own time
    assert clock.charge(m) == pytest.approx(3.5)
    assert clock.wall_s == pytest.approx(3.5) and clock.cpu_s == pytest.approx(3.5)
