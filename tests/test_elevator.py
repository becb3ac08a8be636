"""The elevator jam's envelope (issue 13 item 3): how its slice table interpolates between jams."""
from __future__ import annotations

import numpy as np

from envelope.lift_coordinates import bands, from_lift, to_lift
from envelope.slices import SliceTable

HELD_JAMS = (0.78125, 3.28125)      # held out of the shipped table (configs/database-elevator-quarters.toml)

V_RANGE, P_RANGE = (20.0, 100.0), (-0.3, 0.3)


def _rectangle(c_lo, c_hi, phi=(-0.4, 0.5), n=100):
    """A slice that is a rectangle in lift coordinates (c between c_lo and c_hi [s^2/m^2] at every bank
    in ``phi`` [rad]), its boundary n points a side, counter-clockwise in (V, psidot)."""
    t = np.linspace(0, 1, n, endpoint=False)
    f = np.r_[phi[0] + t * (phi[1] - phi[0]), np.full(n, phi[1]), phi[1] - t * (phi[1] - phi[0]), np.full(n, phi[0])]
    c = np.r_[np.full(n, c_lo), c_lo + t * (c_hi - c_lo), np.full(n, c_hi), c_hi - t * (c_hi - c_lo)]
    return from_lift(f, c)


def _signed_area(V, P):
    return 0.5 * np.sum(V * np.roll(P, -1) - np.roll(V, -1) * P)


def _table(slices_at, lift):
    """A jam table on normalised axes h, gamma, degree = (-1, 1), every slice ``slices_at(degree)``
    (V, psidot) of K points."""
    (v0, v1), (p0, p1) = V_RANGE, P_RANGE
    K = slices_at(-1.0)[0].size
    y = np.zeros((2, 2, 2, K + 1, 2))
    for d, deg in enumerate((-1.0, 1.0)):
        V, P = slices_at(deg)
        y[d, :, :, :-1, 0], y[d, :, :, :-1, 1] = 2 * (V - v0) / (v1 - v0) - 1, 2 * (P - p0) / (p1 - p0) - 1
        y[d, :, :, -1, 0] = 0.0
    axis = np.array([-1.0, 1.0])
    return SliceTable(axis, axis, axis, y, False, (*V_RANGE, *P_RANGE) if lift else None)


def _answer(table):
    out = table.forward(np.array([[0.3, -0.2, 0.0]]))
    (v0, v1), (p0, p1) = V_RANGE, P_RANGE
    return v0 + (out[:-1, 0, 0] + 1) / 2 * (v1 - v0), p0 + (out[:-1, 0, 1] + 1) / 2 * (p1 - p0)


def test_lift_coordinates_invert_and_bands_keep_a_slice_inside_itself():
    """``to_lift`` and ``from_lift`` are each other's inverse, and c is the lift coefficient's proxy:
    a level turn's lift is the weight / cos(phi) (Stevens & Lewis §3.6), so at one speed c grows as
    1 / cos(phi), and at zero bank it is 1 / V^2. The bands of a slice are counter-clockwise and hold
    its area to 0.1 % (their chords on its curved edges; a tip drawn as one chord would stand 1 % out).
    A slotted slice (stations that cross it four times) keeps the widest
    interval: its bands add no area outside it. The control: the bands of the slice without its slot
    lie outside the slotted one, so the check sees a slot filled in."""
    from matplotlib.path import Path as MPath

    V, P = np.array([40.0, 60.0, 80.0]), np.array([-0.1, 0.0, 0.15])
    phi, c = to_lift(V, P)
    np.testing.assert_allclose(from_lift(phi, c), (V, P), rtol=1e-12)
    np.testing.assert_allclose(c[1], 1 / 60.0**2)
    np.testing.assert_allclose(c * V**2, 1 / np.cos(np.arctan(V * P / 9.80665)))

    Vs, Ps = _rectangle(1 / 70.0**2, 1 / 55.0**2)
    Vb, Pb = bands(Vs[::5], Ps[::5])
    assert Vb.size == Vs[::5].size and _signed_area(Vb, Pb) > 0
    assert 0.99 < _signed_area(Vb, Pb) / _signed_area(Vs[::5], Ps[::5]) < 1.001     # chords on the curved edges
    # a slot cut from the right turns' tip down to phi = 0.1, between two prongs 0.3 and 0.5 of the band
    # wide: the stations through it cross the boundary four times
    lo, d = 1 / 70.0**2, 1 / 55.0**2 - 1 / 70.0**2
    corners = np.array([(-0.4, lo), (0.5, lo), (0.5, lo + 0.3 * d), (0.1, lo + 0.3 * d), (0.1, lo + 0.5 * d),
                        (0.5, lo + 0.5 * d), (0.5, lo + d), (-0.4, lo + d)])
    t = np.linspace(0, 1, 40, endpoint=False)[:, None]
    ring = np.concatenate([a + t * (b - a) for a, b in zip(corners, np.roll(corners, -1, axis=0))])
    Vn, Pn = from_lift(ring[:, 0], ring[:, 1])
    grid = np.column_stack([a.ravel() for a in np.meshgrid(np.linspace(Vn.min(), Vn.max(), 300),
                                                           np.linspace(Pn.min(), Pn.max(), 300))])
    slotted = MPath(np.column_stack([Vn, Pn])).contains_points(grid)

    def outside(V, P):
        inside = MPath(np.column_stack([V, P])).contains_points(grid)
        return (inside & ~slotted).sum() / inside.sum()

    assert outside(*bands(Vn, Pn)) < 0.005                      # the chords across the slot's foot
    assert outside(*bands(Vs, Ps)) > 0.05                       # the control: the slot filled in


def test_a_lift_coordinate_table_moves_a_band_as_the_lift_coefficient_does():
    """With the elevator jammed, the pitching moment's balance sets alpha and so C_L: a slice is a band
    of lift coefficient across the banks, C_L nearly linear in the jam. Two jams' slices that are such a
    band, c between (1 + 0.25 d) / 75^2 and (1 + 0.25 d) / 60^2: the table in lift coordinates gives the
    jam between them exactly, band by band. The control: interpolated linearly in (V, psidot) (the
    other kinds' tables), the band comes out off by more than 0.5 m/s (a jam's bands in the database
    move 3-10 m/s a 1.25 deg step)."""
    def slice_at(d):
        return bands(*_rectangle((1 + 0.25 * d) / 75.0**2, (1 + 0.25 * d) / 60.0**2))

    truth = slice_at(0.0)
    for lift, exact in ((True, True), (False, False)):
        V, P = _answer(_table(slice_at, lift))
        err = max(np.abs(V - truth[0]).max(), 60.0 * np.abs(P - truth[1]).max())
        assert (err < 1e-6) if exact else (err > 0.5), (lift, err)


def test_the_shipped_table_is_in_lift_coordinates_and_was_measured_at_jams_between_its_own():
    """The shipped elevator table (``elevator-reserved``) holds every jam of the elevator database and
    of the database of the jams halfway between them (33 jams, 0.3125 deg apart), interpolates in lift
    coordinates, had its margin calibrated on every other one of the 16 jams of
    ``configs/database-elevator-quarters.toml`` (each halfway between two of the table's) and was
    measured on the other 8, covers -5 .. 5 deg either sign, and refuses a jam beyond them naming the
    range."""
    import pytest

    from envelope.estimator import Estimator, EstimatorError, shipped_path
    from models.limits import CONTROL_RESERVE

    est = Estimator.load(shipped_path(CONTROL_RESERVE, "elevator"))
    assert est.kind == "elevator" and est.weights.lift is not None and not est.mirrors
    train, held = np.array(est.meta["train_degrees_deg"]), np.array(est.meta["held_out_degrees_deg"])
    np.testing.assert_allclose(train, np.arange(-5.0, 5.01, 0.3125))
    calibration = np.array(est.meta["calibration_degrees_deg"])
    between = (train[1:] + train[:-1]) / 2
    np.testing.assert_allclose(np.sort(np.r_[calibration, held]), between[::2])
    np.testing.assert_allclose(held, between[2::4])
    assert est.meta["held_out_db_sha256"] and est.meta["held_out_metrics"]["false_safe_area"] <= 0.02
    est.check_covers("elevator", -4.0)
    with pytest.raises(EstimatorError, match="5"):
        est.check_covers("elevator", 6.0)


def test_inside_the_estimate_the_aircraft_trims_at_jams_the_table_never_saw(trimmer):
    """At the held-out jams 0.78125 and 3.28125 deg (HELD_JAMS: halfway between two of the table's), at
    3000 m, gamma -4 and 0 deg, a grid over the conservative estimate's slices (7926 points inside) trims
    the elevator-jammed aircraft as MFE members that keep 15 % of every working control's travel, their
    elevator at the jam, but for 11 points (0.14 %, all in the 3.28125 deg, -4 deg slice): the estimate's
    conservative false-safe area is 0.00 % on held-out jams, and the planner re-trims every manoeuvre it
    plans (planner.trimmable). The trim has several roots (envelope.trim, retry_limits): a manoeuvre is a
    member when one of them is, so each point is trimmed from the cold guess and from it with 0.1 and
    0.2 rad of sideslip either way (with 0.1 rad alone, 50 points of the 3.28125 deg, 0 deg slice, inside
    the database's slice there, found no member root; -0.2 rad trims them all). The controls: from the
    cold guess alone, 331 of the 1487 at 0.78125 deg, -4 deg land on a root past a limit; a point far
    outside (fast, in a tight left turn) trims from none of the guesses."""
    from envelope.estimator import Estimator, shipped_path
    from envelope.membership import in_mfe
    from envelope.reserve import keeps_reserve
    from models.limits import CONTROL_RESERVE
    from models.units import DEG

    est = Estimator.load(shipped_path(CONTROL_RESERVE, "elevator")).conservative()
    counts = []                 # (jam, gamma, points inside, missed, missed from the cold guess alone)
    for jam in HELD_JAMS:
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
            for beta in (None, 0.1, -0.1, 0.2, -0.2):
                z = tr.cold_guess(h, V, g, P)
                if beta is not None:
                    z[ib] = beta
                b = tr.trim_points(h, V, g, P, guess=z)
                ok = in_mfe(b.status, b.stable, b.controllable) & keeps_reserve(
                    b.g, tr.structure.free_groups, CONTROL_RESERVE, tr.aircraft.flown_travel)
                assert np.allclose(np.rad2deg(b.g[ok, 0]), jam)      # the elevator stays at its jam
                member.append(ok)
            ok = np.any(member, axis=0)
            assert not ok[-1]                                # the control: a point far outside never trims
            counts.append((jam, gamma_deg, k.size, int((~ok[:-1]).sum()), int((~member[0][:-1]).sum())))
    assert all(miss < 0.01 * n for _, _, n, miss, _ in counts), counts
    assert sum(c[3] for c in counts) <= 0.005 * sum(c[2] for c in counts), counts
    assert counts[0][4] > 0.1 * counts[0][2], counts      # the control: the cold guess alone misses many


def test_a_table_saved_with_speeds_scaled_is_refused_with_what_to_do(tmp_path):
    """A slice table written before the lift coordinates (its speeds scaled about each slice's mean, a
    ``speed_range`` in slices.npz) is not read as something else: loading it names the interpolation
    and says to rebuild. The control: the same table without that key loads."""
    import pytest

    from envelope.estimator import EstimatorError
    from envelope.slices import FILE, load

    table = _table(lambda d: _rectangle(1 / 75.0**2, 1 / 60.0**2, n=8), lift=False)
    arrays = dict(h=table.h, gamma=table.gamma, degree=table.degree, y=table.y, discrete=table.discrete)
    np.savez(tmp_path / FILE, **arrays)
    assert load(tmp_path).lift is None                         # the control
    np.savez(tmp_path / FILE, **arrays, speed_range=np.array([20.0, 100.0]))
    with pytest.raises(EstimatorError, match="scaled about each slice's mean.*rebuild it"):
        load(tmp_path)
