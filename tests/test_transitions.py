"""The transition check (issue 11, item 4): a bank swap between neighbouring manoeuvres is
caught; a gentle sequence passes; the roll authority comes from the linearisation."""
from __future__ import annotations

import numpy as np

from planner.retrim import retrim
from planner.transitions import check_transitions, roll_authority

from models.units import DEG


def _hist(trimmer, t, psidot_degps, V=60.0, h=3000.0):
    n = len(t)
    X = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, h), np.zeros(n)])
    U = np.column_stack([np.full(n, V), np.full(n, -2 * DEG), np.asarray(psidot_degps) * DEG])
    return retrim(trimmer, np.asarray(t, float), X, U)


def test_bank_swap_is_caught(trimmer):
    tr = trimmer("rudder-jam:10")
    swap = _hist(tr, [0, 20, 25, 45], [3.0, 3.0, -3.0, -3.0])          # +phi to -phi in 5 s
    assert abs(swap.phi[1] - swap.phi[2]) > 20 * DEG
    c = check_transitions(tr, swap)
    assert c.swaps == 1 and c.violations >= 1 and c.first_violation_s == 20.0
    gentle = _hist(tr, [0, 30, 60, 90, 120], [3.0, 1.5, 0.0, -1.5, -3.0])   # control: the same reversal over 2 min
    g = check_transitions(tr, gentle)
    assert g.swaps == 0 and g.violations == 0 and g.worst_ratio < 1.0


def test_roll_authority_shrinks_with_the_aileron_left(trimmer):
    """The jammed rudder is held by aileron: the roll rate left toward the side the aileron is
    already deflected to is smaller, and a trim with almost no travel left has almost none."""
    tr = trimmer("rudder-jam:10")
    h = _hist(tr, [0, 10, 20], [0.0, 0.0, 0.0])
    right, left = roll_authority(tr, h)
    assert np.all(right > 0) and np.all(left > 0) and not np.allclose(right, left)
    saturated = _hist(tr, [0, 10], [0.0, 0.0])
    from dataclasses import replace

    sat = replace(saturated, aileron=np.full(2, -20 * DEG))
    r2, l2 = roll_authority(tr, sat)
    assert min(r2.min(), l2.min()) < 1e-9                           # at the stop on one side: none left


def test_rate_limits_come_from_the_authority_left(trimmer):
    """The turn-rate acceleration the roll authority allows falls as the jam grows (more
    aileron spent holding it); the OCP gets the smaller of it and the planner's ceiling. The
    speed rate is the thrust's: half the acceleration the throttle left to its nearer stop gives
    (0.1-1 m/s^2). The plain envelope has trims near a throttle stop, with little left; the
    reserved one keeps 15 % of the travel on every trim, and so allows a faster change."""
    from envelope.estimator import Estimator, shipped_path
    from planner.ocp import UDOT_MAX
    from planner.transitions import rate_limits

    plain = Estimator.load(shipped_path(0.0))
    r10 = rate_limits(trimmer("rudder-jam:10"), plain.envelope(10.0), 3000.0, UDOT_MAX)
    r20 = rate_limits(trimmer("rudder-jam:20"), plain.envelope(20.0), 3000.0, UDOT_MAX)
    assert r10.manoeuvres > 10 and r20.manoeuvres > 10
    assert 0 < r20.psidot_rate < 0.5 * r10.psidot_rate
    assert r10.used[1] == UDOT_MAX[1] and r10.gamma_rate > UDOT_MAX[1]       # pitch authority to spare
    assert 0.1 < r10.speed_rate < 1.0 and r10.used[0] == min(UDOT_MAX[0], r10.speed_rate)
    reserved = rate_limits(trimmer("rudder-jam:10"), Estimator.load().envelope(10.0), 3000.0, UDOT_MAX)
    assert reserved.speed_rate > 1.5 * r10.speed_rate
    assert r10.used[2] == min(UDOT_MAX[2], r10.psidot_rate)
    assert 0 < r10.swap_rate < r10.psidot_rate                   # reported: the rate that surely makes no swap
    loose = rate_limits(trimmer("rudder-jam:20"), plain.envelope(20.0), 3000.0, (1.0, 10.0, 10.0))
    assert loose.used[0] == r20.speed_rate                                    # control: a loose ceiling
    assert loose.used[1] == r20.gamma_rate
    assert loose.used[2] == r20.psidot_rate


def test_a_transition_into_an_untrimmed_manoeuvre_is_a_violation_not_a_nan(trimmer):
    """A manoeuvre that does not trim (the left-aileron jam's -5 deg descent at 60.5 m/s, 5775 m:
    tests/test_trimmable.py) has no bank; the transitions to and from it are violations at the
    cap, and the others are still measured (a NaN once made the worst ratio NaN)."""
    from planner.transitions import RATIO_CAP

    tr = trimmer("aileron-left-jam:10")
    n = 4
    X = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, 5775.0), np.zeros(n)])
    U = np.column_stack([np.full(n, 60.5), np.array([-3.0, -3.0, -5.0, -3.0]) * DEG, np.full(n, 1.62 * DEG)])
    hist = retrim(tr, np.array([0.0, 20.0, 40.0, 60.0]), X, U)
    assert not np.isfinite(hist.phi[2]) and np.isfinite(hist.phi[:2]).all()
    c = check_transitions(tr, hist)
    assert c.worst_ratio == RATIO_CAP and c.violations == 2 and c.first_violation_s == 20.0
    # control: without the untrimmed manoeuvre nothing is violated
    U[2, 1] = -3.0 * DEG
    ok = check_transitions(tr, retrim(tr, np.array([0.0, 20.0, 40.0, 60.0]), X, U))
    assert ok.violations == 0 and np.isfinite(ok.worst_ratio) and ok.worst_ratio < 1.0


def test_a_step_at_a_switch_is_judged_as_a_roll_in_step_s(trimmer):
    """Two nodes at one time (a switch, planner.inflight._join): a step of the turn rate from 0 to
    3 deg/s there is a roll of the whole bank change in STEP_S, far past the authority; the same
    manoeuvre on both sides (0.1 deg of trim difference at most) passes. (The former check
    skipped pairs less than 1 us apart: such a step passed unseen.)"""
    tr = trimmer("rudder-jam:10")
    step = _hist(tr, [0, 20, 20, 40], [0.0, 0.0, 3.0, 3.0])
    c = check_transitions(tr, step)
    assert c.violations >= 1 and c.first_violation_s == 20.0 and c.worst_ratio > 1.0
    same = _hist(tr, [0, 20, 20, 40], [3.0, 3.0, 3.0, 3.0])
    assert abs(same.phi[2] - same.phi[1]) < 0.1 * DEG and check_transitions(tr, same).violations == 0
