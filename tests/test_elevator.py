"""The elevator jam's envelope (issue 13 item 3): how its slice table interpolates between jams."""
from __future__ import annotations

import numpy as np

from envelope.slices import SliceTable


def _table(speeds_at, speed_range):
    """A jam table on normalised axes h, gamma, degree = (-1, 1), every slice the band of
    ``speeds_at(degree)`` (K,) [m/s] and a circle's psidot."""
    K, (lo, hi) = 32, (20.0, 100.0)
    y = np.zeros((2, 2, 2, K + 1, 2))
    for d, deg in enumerate((-1.0, 1.0)):
        y[d, :, :, :-1, 0] = 2 * (speeds_at(deg) - lo) / (hi - lo) - 1
        y[d, :, :, :-1, 1] = np.sin(np.linspace(0, 2 * np.pi, K, endpoint=False))
        y[d, :, :, -1, 0] = 0.0
    axis = np.array([-1.0, 1.0])
    return SliceTable(axis, axis, axis, y, False, speed_range), (lo, hi)


def test_a_speed_scaled_table_moves_a_band_as_the_lift_coefficient_does():
    """With the elevator jammed, the pitching moment's balance sets alpha and so C_L: a slice's band
    of speeds scales as 1/sqrt(C_L) (lift = weight), C_L nearly linear in the jam. Two jams' slices of
    one shape s_k / sqrt(c(d)), c = 1 + 0.25 d: the speed-scaled table gives the jam between them
    exactly, s_k / sqrt(c(0)). The control: interpolated linearly in V (the other kinds' tables), the
    band comes out up to 1.7 m/s too fast (a tenth of its 16 m/s width; the database's bands move
    5-10 m/s a 1.25 deg step)."""
    s = 60.0 + 8.0 * np.cos(np.linspace(0, 2 * np.pi, 32, endpoint=False))

    def band(d):
        return s / np.sqrt(1.0 + 0.25 * d)

    for speed_range, exact in (((20.0, 100.0), True), (None, False)):
        table, (lo, hi) = _table(band, speed_range)
        out = table.forward(np.array([[0.3, -0.2, 0.0]]))
        V = lo + (out[:-1, 0, 0] + 1) / 2 * (hi - lo)
        err = np.abs(V - band(0.0)).max()
        assert (err < 1e-9) if exact else (err > 1.0), err
        np.testing.assert_allclose(out[:-1, 0, 1], np.sin(np.linspace(0, 2 * np.pi, 32, endpoint=False)))


def test_the_shipped_table_is_speed_scaled_and_covers_the_jams_it_was_built_on():
    """The shipped elevator table (``elevator-reserved``) interpolates its speeds scaled, covers the
    jams -5 .. 5 deg either sign, and refuses one beyond them naming the range."""
    import pytest

    from envelope.estimator import Estimator, EstimatorError, shipped_path
    from models.limits import CONTROL_RESERVE

    est = Estimator.load(shipped_path(CONTROL_RESERVE, "elevator"))
    assert est.kind == "elevator" and est.weights.speed_range is not None and not est.mirrors
    assert est.meta["held_out_degrees_deg"] == [-3.125, -0.625, 0.625, 3.125]
    est.check_covers("elevator", -4.0)
    with pytest.raises(EstimatorError, match="5"):
        est.check_covers("elevator", 6.0)


def test_inside_the_estimate_the_aircraft_trims_at_jams_the_table_never_saw(trimmer):
    """At the held-out jams 0.625 and 3.125 deg (not in the table), at 3000 m, gamma -4 and 0 deg, a
    grid over the conservative estimate's slices (8098 points inside) trims the elevator-jammed aircraft
    as MFE members that keep 15 % of every working control's travel, their elevator at the jam, but for
    14 points (0.17 %; 0.58 % of the 3.125 deg, -4 deg slice, at its edge, past the 30 deg bank limit):
    the estimate's conservative false-safe area is 0.51 % on held-out jams, and the planner re-trims
    every manoeuvre it plans (planner.trimmable). The trim has several roots (envelope.trim,
    retry_limits): a manoeuvre is a member when one of them is, so each point is trimmed from the cold
    guess and from it with 0.1 rad of sideslip either way. The controls: from the cold guess alone, 354
    of the 1550 at 0.625 deg, -4 deg land on a root past a limit; a point far outside (fast, in a
    tight left turn) trims from none of the guesses."""
    from envelope.estimator import Estimator, shipped_path
    from envelope.membership import in_mfe
    from envelope.reserve import keeps_reserve
    from models.limits import CONTROL_RESERVE
    from models.units import DEG

    est = Estimator.load(shipped_path(CONTROL_RESERVE, "elevator")).conservative()
    inside, missed = 0, 0
    for jam in (0.625, 3.125):
        env = est.envelope(jam)
        tr = trimmer(f"elevator-jam:{jam:g}")
        ib = tr.structure.unknowns.index("beta")
        ih = int(np.flatnonzero(env.h == 3000.0)[0])
        for gamma_deg in (-4, 0):
            ig = int(np.argmin(np.abs(env.gamma - gamma_deg * DEG)))
            assert env.exists[ih, ig]
            # a band's slice is not convex (its speeds rise in a turn): a grid over its box, the points inside
            bV, bP = env.V[ih, ig], env.psidot[ih, ig]
            gV, gP = (a.ravel() for a in np.meshgrid(np.linspace(bV.min(), bV.max(), 60),
                                                     np.linspace(bP.min(), bP.max(), 60)))
            k = np.flatnonzero(env.contains(3000.0, gV, env.gamma[ig], gP))
            assert k.size > 1000
            V, P = np.r_[gV[k], 95.0], np.r_[gP[k], -10 * DEG]
            h, g = np.full(V.size, 3000.0), np.full(V.size, env.gamma[ig])
            member = []
            for beta in (None, 0.1, -0.1):
                z = tr.cold_guess(h, V, g, P)
                if beta is not None:
                    z[ib] = beta
                b = tr.trim_points(h, V, g, P, guess=z)
                ok = in_mfe(b.status, b.stable, b.controllable) & keeps_reserve(
                    b.g, tr.structure.free_groups, CONTROL_RESERVE, tr.aircraft.flown_travel)
                assert np.allclose(np.rad2deg(b.g[ok, 0]), jam)      # the elevator stays at its jam
                member.append(ok)
            ok = np.any(member, axis=0)
            assert not ok[-1] and (~ok[:-1]).mean() < 0.01, (jam, gamma_deg, int((~ok[:-1]).sum()))
            inside, missed = inside + k.size, missed + int((~ok[:-1]).sum())
            if (jam, gamma_deg) == (0.625, -4):
                assert (~member[0][:-1]).mean() > 0.1       # the control: the cold guess alone misses many
    assert missed <= 0.005 * inside, (missed, inside)
