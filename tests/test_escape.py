"""The terrain escape (planner.hold.escape_hold): where no steady manoeuvre keeps the required
clearance, the one that keeps the aircraft highest above it. Independent truths: on flat ground
the least margin of a manoeuvre that does not descend is its start's, h - base - h_cl, in closed
form; over a peak, a brute-force search of every candidate on a ten-times finer time grid."""
from __future__ import annotations

import numpy as np
import pytest

from models.units import DEG


@pytest.fixture(scope="module")
def envelope():
    """The reference case's planning envelope (rudder jammed at 10 deg)."""
    from envelope.estimator import Estimator
    from planner.plan import envelope_for
    from planner.scenario import Scenario
    from tests.test_planner import MINI

    sc = Scenario.from_dict(MINI)
    return envelope_for(sc, Estimator.load().conservative())


def _world(peaks, h_cl):
    from planner.terrain import Clearance, GaussianTerrain, Peak

    return GaussianTerrain(tuple(Peak(*p) for p in peaks)), Clearance(h_cl, (90_000.0, 0.0), 6000.0)


def test_on_flat_ground_the_escape_falls_short_by_the_start_height_missing(envelope):
    """2500 m over flat ground with 2600 m of clearance required: every manoeuvre falls short,
    and none by less than the 100 m missing at the start. Negative control: the hold refuses."""
    from planner.hold import NoHold, choose_hold, escape_hold
    from planner.ocp import Runway, State

    terrain, clearance = _world([], 2600.0)
    start = State(0.0, 0.0, 2500.0, 0.0)
    with pytest.raises(NoHold):
        choose_hold(envelope, terrain, clearance, start, 55.0, 0.0, Runway(90_000.0, 0.0, 0.0), 60.0)
    esc = escape_hold(envelope, terrain, clearance, start, 55.0, 60.0)
    assert esc.least_margin_m == pytest.approx(-100.0, abs=1e-6)
    assert esc.gamma >= 0.0                                  # a descent would lose more
    assert abs(esc.V - 55.0) <= 5.0                          # the nearest to the airspeed flown among equals


def test_over_a_peak_ahead_the_escape_is_the_best_manoeuvre_found_by_brute_force(envelope):
    """An aircraft at 2200 m on the slope of a broad 2300 m peak 2 km ahead, 300 m of clearance
    (60 m short already): flying on meets the summit; the escape is the manoeuvre with the greatest
    least margin over a minute, to within what its 1-s checks can miss, found again by brute force
    over every candidate every 0.1 s. Negative control: straight ahead falls hundreds of metres
    shorter, and no hold keeps the clearance."""
    from planner.hold import SAMPLES, NoHold, _grid, _well_inside, choose_hold, escape_hold
    from planner.ocp import Runway, State, helix
    from planner.roles import LATERAL_BUFFER_M

    terrain, clearance = _world([(2000.0, 0.0, 2300.0, 5000.0, 5000.0)], 300.0)
    start = State(0.0, 0.0, 2200.0, 0.0)
    with pytest.raises(NoHold):
        choose_hold(envelope, terrain, clearance, start, 55.0, 0.0, Runway(90_000.0, 0.0, 0.0), 60.0)
    esc = escape_hold(envelope, terrain, clearance, start, 55.0, 60.0)

    V, G, P = _grid(envelope, start.h, envelope.gamma)
    ok = _well_inside(envelope, start.h, V, G, P)
    t = np.linspace(0.0, 60.0, 601)

    def least(v, g, p):
        x, y, h, _ = helix(start.array(), [v, g, p], t)
        return float(np.min(h - terrain.elevation_within(x, y, LATERAL_BUFFER_M) - clearance.h_cl))

    brute = np.array([least(v, g, p) for v, g, p in zip(V[ok], G[ok], P[ok])])
    assert SAMPLES <= 61 and esc.least_margin_m == pytest.approx(brute.max(), abs=5.0)
    assert least(esc.V, esc.gamma, esc.psidot) >= brute.max() - 5.0
    straight = least(esc.V, 0.0, 0.0)
    assert straight < esc.least_margin_m - 200.0
    assert abs(esc.psidot) > 0.2 * DEG or esc.gamma > 0.0    # it turns away or climbs


def test_below_the_atmosphere_models_range_no_manoeuvre_is_held(gtm):
    """A helix that reaches below the altitudes the model is defined at (SPEC §8, -500 m) is not a
    manoeuvre to hold (planner.hold._trims): no trim exists there. Found when a test made a segment
    1000 s late, the aircraft flown on down its plan's tail: the refusal's escape raised the trim's
    error, a program error, instead of the hold saying no. Negative control: the trim itself refuses the
    altitude with its reason."""
    from envelope.trim import TrimInputError, Trimmer
    from planner.hold import Hold, _trims

    tr = Trimmer(gtm, "rudder-jam:10", jit=False)
    hold = Hold(55.0, -3 * DEG, 0.0, 60.0, 0.0)
    assert _trims(tr, hold, [2000.0, 1800.0])
    assert not _trims(tr, hold, [-400.0, -600.0])
    with pytest.raises(TrimInputError, match="troposphere model's range, -500 .. 11000 m"):
        tr.trim_points(np.array([-600.0]), np.array([55.0]), np.array([-3 * DEG]), np.array([0.0]))


def _crossings_inside(x, y, px, py):
    """The reference: even-odd by counting the edges a ray to +x crosses (numpy), the hold's test
    until the sixteenth stop."""
    x0, y0 = px[None, :], py[None, :]
    x1, y1 = np.roll(px, -1)[None, :], np.roll(py, -1)[None, :]
    X, Y = x[:, None], y[:, None]
    crosses = (y0 > Y) != (y1 > Y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (Y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (X < xc)).sum(axis=1) % 2 == 1


def test_the_holds_point_in_polygon_is_even_odd_as_a_crossing_count():
    """Two methods: the hold's membership test (matplotlib's, in C) answers as a crossing count does
    on 20 000 random points, for a noisy ring, a figure eight, a 128-point star and a pentagram
    (whose centre even-odd leaves out). Control: the pentagram winds twice about its centre, so a
    non-zero winding rule would count it in; the hold's test leaves it out."""
    from matplotlib.path import Path

    from planner.hold import _inside_polygon

    rng = np.random.default_rng(0)
    th = np.linspace(0.0, 2 * np.pi, 128, endpoint=False)
    spikes = np.where(np.arange(128) % 2, 1.0, 0.3)
    rings = [(np.cos(th) * (1 + 0.1 * rng.standard_normal(128)), np.sin(th) * (1 + 0.1 * rng.standard_normal(128))),
             (np.sin(2 * th), np.sin(th)), (np.cos(th) * spikes, np.sin(th) * spikes),
             (np.cos(np.arange(5) * 4 * np.pi / 5), np.sin(np.arange(5) * 4 * np.pi / 5))]
    x, y = rng.uniform(-1.5, 1.5, 20000), rng.uniform(-1.5, 1.5, 20000)
    for px, py in rings:
        assert np.array_equal(_inside_polygon(x, y, Path(np.column_stack([px, py]))), _crossings_inside(x, y, px, py))
    px, py = rings[-1]
    turns = np.diff(np.unwrap(np.r_[np.arctan2(py, px), np.arctan2(py[0], px[0])])).sum() / (2 * np.pi)
    assert round(turns) == 2                                  # non-zero winding: inside
    assert not _inside_polygon(np.zeros(1), np.zeros(1), Path(np.column_stack([px, py])))[0]
