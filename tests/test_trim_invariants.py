"""Trim invariants: physics that must hold whatever the numbers (SPEC §9, §10)."""
from __future__ import annotations

import numpy as np
import pytest

from envelope import trim as T
from envelope.linear import _pbh_rank
from models.eom import body_velocity
from models.gtm.model import GTM
from models.units import DEG


def xdot_at(tables, failure, r) -> np.ndarray:
    """The plain 12-state x_dot of SPEC §9 at a returned trim, with every control as trimmed."""
    from models.failures import Failure
    import casadi as ca

    f = Failure.parse(failure)
    model = GTM(tables, f.damage_case)
    s = T.Structure.of(f, model.layout)
    g = ca.DM([r.elevator, r.aileron, r.rudder, r.throttle])
    u = ca.evalf(model.layout.vector(ca.SX(g), ca.DM([v for _, v in f.jams]) if f.jams else ca.DM(), f.jams))
    vb = np.array(body_velocity(r.V, r.alpha, r.beta)).ravel()
    x = np.r_[vb, r.p, r.q, r.r, 0.0, 0.0, r.h, r.phi, r.theta, 0.3]
    assert s.free_groups
    return np.array(model.xdot(x, u).full()).ravel()


CASES = [("none", 0, 60, 0, 0), ("none", 3048, 55, -3, 4), ("rudder-jam:10", 3048, 50, -5, -3),
         ("rudder-jam:10", 6000, 60, 2, 2), ("rudder-jam:0", 0, 45, 0, 1), ("aileron-jam:3", 1000, 55, -1, 2),
         ("elevator-left-jam:-1", 1000, 55, 0, 0), ("rudder-upper-jam:15", 2000, 55, -2, -2),
         ("damage:1", 1000, 55, 0, 2), ("damage:2", 1000, 55, -2, 0), ("damage:3", 1000, 55, 0, 0),
         ("damage:4", 1000, 55, 0, -2), ("damage:5", 1000, 55, 1, 0), ("damage:6", 1000, 55, 0, 1)]


@pytest.mark.parametrize("failure,h,V,gamma_deg,psidot_degps", CASES)
def test_state_derivatives_vanish_at_trim(tables, trimmer, failure, h, V, gamma_deg, psidot_degps):
    """u_dot..r_dot recomputed by the plain 6-DoF Function are < 1e-8; phi_dot = theta_dot = 0
    and psi_dot is the commanded turn rate; the climb rate is V sin(gamma)."""
    r = trimmer(failure).trim(h, V, gamma_deg * DEG, psidot_degps * DEG)
    assert r.status != T.NOT_CONVERGED, r
    xd = xdot_at(tables, failure, r)
    assert np.abs(xd[0:6]).max() < 1e-8
    assert abs(xd[9]) < 1e-12 and abs(xd[10]) < 1e-12
    assert xd[11] == pytest.approx(psidot_degps * DEG, abs=1e-12)
    assert xd[8] == pytest.approx(V * np.sin(gamma_deg * DEG), abs=1e-9)


def test_rudder_jam_positive_needs_positive_sideslip(trimmer):
    """A rudder jammed at +10 deg (TE left) yaws the nose left; level straight flight is held
    with beta > 0 (SPEC §2 signs) and aileron against the rolling moment."""
    r = trimmer("rudder-jam:10").trim(3048, 55, 0.0, 0.0)
    assert r.status != T.NOT_CONVERGED and r.rudder == pytest.approx(10 * DEG)
    assert r.beta > 1 * DEG
    m = trimmer("rudder-jam:-10").trim(3048, 55, 0.0, 0.0)
    assert m.beta < -1 * DEG


@pytest.mark.parametrize("gamma_deg,psidot_degps", [(0, 0), (-3, 5), (2, -4)])
def test_rudder_free_trims_have_zero_sideslip(trimmer, gamma_deg, psidot_degps):
    r = trimmer("none").trim(1000, 55, gamma_deg * DEG, psidot_degps * DEG)
    assert r.status != T.NOT_CONVERGED and abs(r.beta) <= 1e-9


def test_rudder_jammed_at_zero_is_not_unimpaired(trimmer):
    """``rudder-jam:0`` keeps the rudder at 0 and frees beta; ``none`` keeps beta = 0."""
    a = trimmer("none").trim(1000, 55, 0.0, 5 * DEG)
    b = trimmer("rudder-jam:0").trim(1000, 55, 0.0, 5 * DEG)
    assert abs(a.rudder) > 1e-4 and a.beta == 0.0
    assert b.rudder == 0.0 and abs(b.beta) > 1e-4


def test_left_and_right_turns_mirror(trimmer):
    """Unimpaired: a right turn and the mirrored left turn agree, up to the small asymmetries
    SPEC §5 and §7 name (tables not exactly symmetric, engine toe and tilt, CG offset)."""
    tr = trimmer("none")
    r = tr.trim(1000, 55, -2 * DEG, 6 * DEG)
    l = tr.trim(1000, 55, -2 * DEG, -6 * DEG)
    assert r.alpha == pytest.approx(l.alpha, abs=0.05 * DEG)
    assert r.theta == pytest.approx(l.theta, abs=0.05 * DEG)
    assert r.throttle == pytest.approx(l.throttle, abs=0.005)
    assert r.elevator == pytest.approx(l.elevator, abs=0.1 * DEG)
    assert r.phi == pytest.approx(-l.phi, abs=0.1 * DEG)
    assert r.r == pytest.approx(-l.r, rel=1e-3)
    assert r.aileron == pytest.approx(-l.aileron, abs=1.5 * DEG)
    assert r.rudder == pytest.approx(-l.rudder, abs=1.5 * DEG)
    assert r.phi > 10 * DEG  # a right turn banks right


def test_batched_trim_equals_single_trims(trimmer):
    tr = trimmer("rudder-jam:10")
    h, V, g, p = np.array([0, 3048, 6000.]), np.array([45, 55, 65.]), np.array([-4, 0, 3.]) * DEG, np.array([-5, 0, 5.]) * DEG
    b = tr.trim_points(h, V, g, p)
    for i in range(3):
        s = tr.trim(h[i], V[i], g[i], p[i])
        np.testing.assert_allclose(b.x8[i], [s.V, s.alpha, s.beta, s.p, s.q, s.r, s.phi, s.theta], atol=1e-9)
        assert b.status[i] == s.status and b.stable[i] == s.stable and b.controllable[i] == s.controllable


def test_grid_continuation_agrees_with_pointwise_trims(trimmer):
    """trim_grid (continuation) returns the same trims as cold single-point solves."""
    tr = trimmer("rudder-jam:10")
    hs, gs, ps, vs = np.array([3048.]), np.array([-5, 0]) * DEG, np.array([-4, 0, 4]) * DEG, np.arange(40, 71, 5.0)
    grid = tr.trim_grid(hs, vs, gs, ps)
    assert len(grid) == 1 * 2 * 3 * 7
    conv = grid.status != T.NOT_CONVERGED
    assert conv.mean() > 0.9
    pts = tr.trim_points(grid.h[conv], grid.V[conv], grid.gamma[conv], grid.psidot[conv],
                         guess=grid.z[conv].T)
    np.testing.assert_allclose(pts.x8, grid.x8[conv], atol=1e-9)
    cold = [tr.trim(grid.h[i], grid.V[i], grid.gamma[i], grid.psidot[i]) for i in np.flatnonzero(conv)[::5]]
    for c, i in zip(cold, np.flatnonzero(conv)[::5]):
        if c.status != T.NOT_CONVERGED:
            assert c.alpha == pytest.approx(grid.x8[i, 1], abs=1e-7)


def test_jit_and_vm_agree(trimmer):
    a = trimmer("rudder-jam:10", jit=True).trim(3048, 50, -2 * DEG, 3 * DEG)
    b = trimmer("rudder-jam:10", jit=False).trim(3048, 50, -2 * DEG, 3 * DEG)
    np.testing.assert_allclose(a.unknowns, b.unknowns, atol=1e-10)
    np.testing.assert_allclose(np.sort_complex(np.array(a.eigenvalues)), np.sort_complex(np.array(b.eigenvalues)),
                               atol=1e-6)


def test_limits_are_reported(trimmer):
    """A slow trim needs alpha > 10.5 deg: converged, status 'limits violated', 'alpha' named."""
    r = trimmer("none").trim(0, 28, 0.0, 0.0)
    assert r.status == T.LIMITS_VIOLATED and "alpha" in r.violations
    steep = trimmer("none").trim(0, 60, 0.0, 10 * DEG)     # bank > 30 deg
    assert steep.status == T.LIMITS_VIOLATED and "phi" in steep.violations


# ------------------------------------------------------------------ linear analysis
def test_eigenvalues_of_known_systems():
    """Stability and PBH controllability on systems with known answers."""
    n = 8
    A = np.diag([-1.0, -2, -3, -4, -5, -6, -7, -0.005])     # one marginal root
    B = np.ones((n, 2))
    lam, stable, marginal, ctrb, rank = T.linear_analysis(A[None], B[None], np.ones(1))
    assert stable[0] and marginal[0] and ctrb[0] and rank[0] == 8
    np.testing.assert_allclose(np.sort(lam[0].real), np.sort(np.diag(A)))
    B2 = B.copy()
    B2[2] = 0.0                                             # mode -3 cannot be reached
    A2 = A.copy()
    A2[7, 7] = 0.5                                          # unstable
    lam, stable, marginal, ctrb, rank = T.linear_analysis(A2[None], B2[None], np.ones(1))
    assert not stable[0] and not ctrb[0] and rank[0] == 7


def test_modal_and_rank_pbh_tests_agree(trimmer):
    """The eigenvector PBH test used for speed equals the SVD rank test on real linearisations,
    including one made uncontrollable by removing every input but throttle."""
    tr = trimmer("rudder-jam:10")
    b = tr.trim_points(np.full(6, 3048.0), np.linspace(40, 70, 6), np.zeros(6), np.linspace(-5, 5, 6) * DEG)
    ok = b.status != T.NOT_CONVERGED
    X8, G = b.x8[ok].T, b.g[ok].T
    lin = tr.linearise(X8, G, b.h[ok])
    A, B = lin.A, lin.B
    for Bsel in (B[:, :, [0, 1, 3]], B[:, :, [3]]):
        lam, _, _, _, rank = T.linear_analysis(A, Bsel, X8[0])
        An, Bn = A.copy(), Bsel.copy()
        An[:, 0, :] /= X8[0][:, None]
        An[:, :, 0] *= X8[0][:, None]
        Bn[:, 0, :] /= X8[0][:, None]
        scale = np.maximum(1.0, np.abs(np.concatenate([An, Bn], axis=2)).max(axis=(1, 2)))
        np.testing.assert_array_equal(rank, _pbh_rank(An, Bn, lam, scale))


def test_grid_repair_floods_until_nothing_more_converges(trimmer, monkeypatch):
    """trim_grid's repair is a flood fill. Where the continuation marches break early (here: the
    aileron-jammed aircraft at 10 000 ft, gamma -3 deg, from the former cold guess that gave it 8
    deg of sideslip), the flood recovers the whole slice (543 MFE points, 9.5 m/s rad/s, as its
    neighbours in gamma have). The negative control: the former three rounds of repair leave a
    false hole of half the slice, which split such slices into islands and misled the estimator."""
    from envelope import boundary
    from envelope.membership import in_mfe

    tr = trimmer("aileron-jam:10")
    good_guess = T.Trimmer.cold_guess

    def sideslip_guess(self, h, V, gamma, psidot):           # the former guess: beta = 0.8 x the jam
        z = good_guess(self, h, V, gamma, psidot)
        z[self.structure.unknowns.index("beta")] = 0.8 * self.failure.jams[0][1]
        return z

    V, P = np.arange(26, 101, 1.0), np.arange(-16, 12.5, 1.0) * DEG

    def slice_area(rounds):
        monkeypatch.setattr(T, "REPAIR_ROUNDS", rounds)
        b = tr.trim_grid(np.array([3048.0]), V, np.array([-3 * DEG]), P)
        m = in_mfe(b.status, b.stable, b.controllable).reshape(len(P), len(V))
        return int(m.sum()), boundary.extract(V, P, m, 64).area

    n_good, _ = slice_area(None)
    monkeypatch.setattr(T.Trimmer, "cold_guess", sideslip_guess)
    n, area = slice_area(None)
    n3, area3 = slice_area(3)
    assert n >= 500 and area > 9.0 and n == n_good             # the flood recovers what a good guess gives
    assert n3 < 0.6 * n and area3 < 0.6 * area


def test_grid_repair_retries_roots_outside_the_limits(tables, trimmer):
    """With the elevator jammed the trim has many roots: marching along V, trim_grid often lands on
    one with 30-50 deg of sideslip and bank where one within the limits exists, and the plain repair
    (which retries only the points that did not converge) keeps it. ``retry_limits`` retries such a
    root from neighbours within the limits, ``mirror_seeds`` from each point's mirror image. On the
    0 deg jam at 3000 m, level: the slice's MFE grows from the plain repair's false holes (51 points;
    44 grid points whose mirror image's membership differs) to a band of 209 that is mirror-symmetric
    in psidot but for 12 grid points, as a left-right symmetric failure's must nearly be (the plain
    repair's asymmetry is the negative control). Every point gained is a trim: the plain 6-DoF Function
    gives u_dot..r_dot < 1e-8 there. On the unimpaired aircraft, whose march finds the right roots,
    the options change nothing."""
    from envelope.membership import in_mfe

    V, P = np.arange(26, 101, 2.0), np.arange(-12, 12.25, 0.5) * DEG

    def slab(failure, **opts):
        b = trimmer(failure).trim_grid(np.array([3000.0]), V, np.array([0.0]), P, **opts)
        return b, in_mfe(b.status, b.stable, b.controllable).reshape(len(P), len(V))

    def mirror_mismatch(m):
        return int((m != m[::-1]).sum())        # P is symmetric: row i's mirror is row -1 - i

    _, plain = slab("elevator-jam:0")
    b, full = slab("elevator-jam:0", retry_limits=True, mirror_seeds=True)
    _, limits_only = slab("elevator-jam:0", retry_limits=True)
    assert full.sum() > 2.5 * plain.sum() and limits_only.sum() > 1.5 * plain.sum()
    assert plain[~full].sum() == 0                                  # nothing the plain repair had is lost
    # the GTM is not exactly symmetric: where the aileron is near its limit, the mirror image of a
    # trim may need more than its travel (12 grid points differ here)
    assert mirror_mismatch(full) <= 0.1 * full.sum()
    assert mirror_mismatch(plain) > 0.5 * plain.sum()              # the control: false holes, one-sided
    gained = np.flatnonzero((full & ~plain).ravel())
    for i in gained[:: max(1, len(gained) // 6)]:
        r = b.result(int(i))
        assert r.status == T.CONVERGED
        assert np.abs(xdot_at(tables, "elevator-jam:0", r)[0:6]).max() < 1e-8
    a0, _ = slab("none")
    a1, _ = slab("none", retry_limits=True, mirror_seeds=True)
    np.testing.assert_array_equal(a0.status, a1.status)
    np.testing.assert_array_equal(a0.x8, a1.x8)


def test_the_second_repair_seeds_from_neighbouring_flight_path_angles(trimmer, monkeypatch):
    """The elevator jammed at 1.25 deg at sea level: seeded from psidot and V neighbours only, the
    slices at gamma 1 and 2 deg keep 94 and 100 MFE points where those around them keep 244-260 (whole
    slices on a wrong branch: the negative control). Seeded from the neighbouring flight-path angles
    too (envelope.trim.SECOND_REPAIR_AXES), every slice keeps 248-260, falling smoothly with gamma."""
    from envelope.membership import in_mfe

    V, P, G = np.arange(26, 101, 2.0), np.arange(-12, 12.25, 0.5) * DEG, np.arange(-1, 4.5, 1.0) * DEG

    def per_gamma(axes):
        monkeypatch.setattr(T, "SECOND_REPAIR_AXES", axes)
        b = trimmer("elevator-jam:1.25").trim_grid(np.array([0.0]), V, G, P, retry_limits=True, mirror_seeds=True)
        return in_mfe(b.status, b.stable, b.controllable).reshape(len(G), len(P), len(V)).sum(axis=(1, 2))

    within = per_gamma((2, 3))
    across = per_gamma((1, 2, 3))
    assert within[2:4].max() < 0.5 * within[[1, 4]].min()
    assert across.min() > 0.9 * across.max() and (across >= within).all()


def test_a_cold_trim_that_does_not_converge_is_continued_in_speed(tables, trimmer):
    """The unimpaired aircraft level at 6000 m and 79 m/s: from the cold guess Newton does not
    converge (the control: trim_points alone), though the trim exists. Trimmer.trim continues it in V
    from 55 m/s, and its answer is a trim of the plain 6-DoF Function (u_dot..r_dot < 1e-8) within
    every limit. Before, the main job refused such a start: "the unimpaired aircraft cannot trim the
    start manoeuvre" (the elevator campaign's case 1, at 5931 m and 79.6 m/s)."""
    tr = trimmer("none")
    assert tr.trim_points(6000.0, 79.0, 0.0, 0.0).status[0] == T.NOT_CONVERGED
    r = tr.trim(6000.0, 79.0, 0.0, 0.0)
    assert r.status == T.CONVERGED and r.V == 79.0
    assert np.abs(xdot_at(tables, "none", r)[0:6]).max() < 1e-8
    assert tr.trim(6000.0, 95.0, 0.0, 0.0).status != T.CONVERGED      # beyond the throttle: still none
