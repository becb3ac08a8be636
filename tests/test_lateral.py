"""A flown plan keeps its clearance over the highest terrain within a lateral allowance
(planner.terrain ``elevation_within``, planner.roles.LATERAL_BUFFER_M): the aircraft tracks its
plan to metres sideways, and on a steep flank each metre sideways is metres of terrain (damage
case 4 of the paper's world flew 6 m under the clearance, 10 m sideways of a plan 17 m above it,
on a slope of 2.4). The independent truth is the terrain itself, sampled on the circle of the
allowance about each point; symbolic and numeric forms must agree."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.terrain import Clearance, GaussianTerrain, GridTerrain, Peak

PAPER_PEAK = Peak(7500.0, 9000.0, 7000.0, 2500.0, 2500.0)      # scenarios/paper.toml's highest
TERRAIN = GaussianTerrain((PAPER_PEAK, Peak(11500.0, 6000.0, 5500.0, 2500.0, 2000.0)))


def _disc_max(ter, x, y, r, n=256):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.max([ter.elevation(x + s * r * np.cos(a), y + s * r * np.sin(a)).max() for s in (0.5, 1.0)]
                  + [ter.elevation(x, y)])


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 16_000.0), st.floats(0.0, 16_000.0), st.floats(1.0, 50.0))
def test_the_lifted_terrain_covers_the_disc_about_each_point(x, y, r):
    """Within the second-order term r^2 |H| / 2 (|H| <= 2 A / s^2 for a Gaussian: 0.7 m at 25 m,
    2.8 m at 50 m on these peaks), the highest terrain on a disc of radius r is under
    elevation_within(r); and it is no more than r times the slope above."""
    top = _disc_max(TERRAIN, x, y, r)
    lifted = float(TERRAIN.elevation_within(x, y, r))
    curvature = max(2 * p.height / min(p.sx, p.sy) ** 2 for p in TERRAIN.peaks)
    assert top <= lifted + 0.5 * r**2 * curvature + 1e-6
    z = float(TERRAIN.elevation(x, y))
    assert lifted - z <= r * 2.5 + 1e-9                     # the steepest slope of these peaks is 2.4


def test_on_the_steepest_flank_the_plain_elevation_misses_what_20_m_sideways_holds():
    """Negative control: on the flank of paper.toml's 7000 m peak the terrain 20 m sideways is
    tens of metres above the point's own elevation, which the plain clearance counted."""
    x, y = PAPER_PEAK.x + PAPER_PEAK.sx / np.sqrt(2), PAPER_PEAK.y    # the steepest point
    top, z = _disc_max(TERRAIN, x, y, 20.0), float(TERRAIN.elevation(x, y))
    assert top - z > 40.0
    assert float(TERRAIN.elevation_within(x, y, 20.0)) >= top - 0.5
    assert float(TERRAIN.elevation_within(x, y, 0.0)) == z


def test_the_nlp_rows_and_the_numeric_check_agree():
    cl = Clearance(609.6, (16000.0, 19000.0), 10_000.0)
    xs, ys, hs = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    f = ca.Function("c", [xs, ys, hs], [ca.mmin(ca.vertcat(*TERRAIN.clearance_exprs(xs, ys, hs, cl, 20.0)))])
    req = ca.Function("r", [xs, ys], [cl.required_expr(xs, ys)])      # the NLP's smooth taper, as it is
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(0, 16000, (20, 2)):
        h = 6000.0
        want = h - float(TERRAIN.elevation_within(x, y, 20.0)) - float(req(x, y))
        assert float(f(x, y, h)) == pytest.approx(want, abs=1e-6)


def test_a_dem_lifts_by_its_spline_slope():
    """A DEM sampled from the Gaussian every 50 m lifts as the Gaussian does (its spline's slope),
    numerically and in the NLP's rows."""
    xg, yg = np.arange(3000.0, 12000.0, 50.0), np.arange(4000.0, 14000.0, 50.0)
    X, Y = np.meshgrid(xg, yg, indexing="ij")
    single = GaussianTerrain((PAPER_PEAK,))
    dem = GridTerrain(xg, yg, single.elevation(X, Y))
    pts = np.array([[PAPER_PEAK.x + 1768.0, PAPER_PEAK.y], [PAPER_PEAK.x - 900.0, PAPER_PEAK.y + 1200.0],
                    [PAPER_PEAK.x + 300.0, PAPER_PEAK.y - 2500.0]])
    want = single.elevation_within(pts[:, 0], pts[:, 1], 20.0)
    np.testing.assert_allclose(dem.elevation_within(pts[:, 0], pts[:, 1], 20.0), want, atol=0.5)
    cl = Clearance(0.0, (0.0, 0.0), 1.0)
    xs, ys, hs = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("h")
    f = ca.Function("c", [xs, ys, hs], [dem.clearance_exprs(xs, ys, hs, cl, 20.0)[0]])
    for (px, py), w in zip(pts, want):
        assert -float(f(px, py, 0.0)) == pytest.approx(w, abs=2.0)
    lift = dem.elevation_within(pts[:, 0], pts[:, 1], 20.0) - dem.elevation(pts[:, 0], pts[:, 1])
    assert lift.min() > 10.0                                    # control: a real lift on these flanks


def test_flown_roles_carry_the_lateral_buffer_and_the_reference_plan_does_not():
    from planner.roles import APPROACH, GUIDE, LATERAL_BUFFER_M, ONE_PIECE, SEGMENT

    assert SEGMENT.lateral_buffer_m == APPROACH.lateral_buffer_m == GUIDE.lateral_buffer_m == LATERAL_BUFFER_M > 0
    assert ONE_PIECE.lateral_buffer_m == 0.0


def test_a_hold_is_checked_between_its_old_samples_and_over_the_flank():
    """The hold's helix along a flank whose 12 old samples (5 s apart) all cleared, but which dips
    between them, or within the lateral buffer sideways, is no hold now; higher up it is."""
    from planner.hold import Hold, _clear
    from planner.ocp import State

    cl = Clearance(609.6, (16000.0, 19000.0), 10_000.0)
    x0 = PAPER_PEAK.x + PAPER_PEAK.sx / np.sqrt(2)
    # level and straight east along the steepest flank, 1 m above what the 12 old samples needed
    hold = Hold(60.0, 0.0, 0.0, 60.0, 0.0)
    ys = PAPER_PEAK.y - 1800.0 + 60.0 * np.linspace(0, 60, 12)
    need = float(np.max(TERRAIN.elevation(np.full(12, x0), ys) + cl.required(np.full(12, x0), ys)))
    start = State(x0, PAPER_PEAK.y - 1800.0, need + 1.0, np.pi / 2)
    assert not _clear(hold, start, 60.0, 12, TERRAIN, cl, None)
    assert _clear(hold, State(start.x, start.y, need + 80.0, start.psi), 60.0, 12, TERRAIN, cl, None)   # control


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 30_000.0), st.floats(0.0, 2 * np.pi))
def test_the_nlps_clearance_taper_is_never_below_the_checked_one(d, bearing):
    """The NLP's smooth taper (Clearance.required_expr) lies between the exact required clearance
    of the dense check and 1 m above it. Negative control (below): the former smoothing, without
    its eps / 2, lay 6 m below at the approach zone's edge, where repaired segments then stayed
    '5-6 m below the terrain clearance and its buffer after 3 repairs'."""
    from planner.terrain import REQUIRED_SMOOTHING

    cl = Clearance(609.6, (1000.0, -2000.0), 10_000.0)
    x, y = 1000.0 + d * np.cos(bearing), -2000.0 + d * np.sin(bearing)
    xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
    smooth = float(ca.Function("r", [xs, ys], [cl.required_expr(xs, ys)])(x, y))
    exact = float(cl.required(x, y))
    assert exact - 1e-6 <= smooth <= exact + 609.6 * REQUIRED_SMOOTHING / 2 + 0.1


def test_the_former_taper_was_below_at_the_zone_edge():
    """The negative control of the property above, at the zone's edge."""
    b, eps = 1.0, 0.02
    assert 609.6 * (1 - (1 + b - np.sqrt((1 - b) ** 2 + eps**2)) / 2) > 6.0
    cl = Clearance(609.6, (0.0, 0.0), 10_000.0)
    xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
    assert float(ca.Function("r", [xs, ys], [cl.required_expr(xs, ys)])(10_000.0, 0.0)) >= 609.6 - 1e-6
