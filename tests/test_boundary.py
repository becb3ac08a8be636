"""Slice boundaries on regions whose boundary is known analytically (envelope.boundary)."""
from __future__ import annotations

import numpy as np
import pytest

from envelope import boundary as B

V = np.arange(25.0, 100.01, 1.0)                  # cell 1 m/s
P = np.deg2rad(np.arange(-12, 12.01, 0.5))        # cell 0.5 deg/s
CELL = np.array([1.0, np.deg2rad(0.5)])


def ellipse(x, y, c=(60.0, 0.02), a=25.0, b=0.15):
    return ((x - c[0]) / a) ** 2 + ((y - c[1]) / b) ** 2 < 1


def ellipse_curve(c=(60.0, 0.02), a=25.0, b=0.15, n=200_000):
    t = np.linspace(0, 2 * np.pi, n)
    return np.column_stack([c[0] + a * np.cos(t), c[1] + b * np.sin(t)])


def notch(x, y):
    return ((x - 60) / 12) ** 2 + ((y - 0.17) / 0.1) ** 2 < 1


def kidney(x, y):
    """Non-convex: an ellipse with a bite taken out of its top."""
    return ellipse(x, y) & ~notch(x, y)


def kidney_curve():
    e = ellipse_curve()
    t = np.linspace(0, 2 * np.pi, 200_000)
    n = np.column_stack([60 + 12 * np.cos(t), 0.17 + 0.1 * np.sin(t)])
    return np.vstack([e[~notch(e[:, 0], e[:, 1])], n[ellipse(n[:, 0], n[:, 1])]])


def slice_of(shape):
    Vg, Pg = np.meshgrid(V, P)
    return shape(Vg, Pg)


def distance_in_cells(pts, curve):
    d = (pts[:, None, :] - curve[None, ::20, :]) / CELL
    near = np.argmin(np.hypot(d[..., 0], d[..., 1]), axis=1)
    out = []
    for p, i in zip(pts, near):        # refine on the full-resolution curve around the nearest sample
        seg = curve[max(0, 20 * i - 40): 20 * i + 40]
        out.append(np.hypot(*((seg - p) / CELL).T).min())
    return np.array(out)


@pytest.mark.parametrize("shape,curve", [(ellipse, ellipse_curve), (kidney, kidney_curve)])
def test_boundary_within_two_percent_of_a_cell(shape, curve):
    b = B.extract(V, P, slice_of(shape), K=64, refine=lambda pts, seeds: shape(pts[:, 0], pts[:, 1]), steps=6)
    assert b.flags == 0 and b.n_islands == 1
    d = distance_in_cells(np.column_stack([b.V, b.psidot]), curve())
    assert d.max() < 0.02, d.max()


def test_unrefined_boundary_is_only_grid_accurate():
    """Without bisection the vertices sit at edge midpoints: up to half a cell off (the test
    above can fail)."""
    b = B.extract(V, P, slice_of(ellipse), K=64, refine=None)
    d = distance_in_cells(np.column_stack([b.V, b.psidot]), ellipse_curve())
    assert d.max() > 0.1


def test_canonical_start_orientation_and_spacing():
    b = B.extract(V, P, slice_of(ellipse), K=64, refine=lambda p, s: ellipse(p[:, 0], p[:, 1]))
    assert b.V[0] == pytest.approx(85.0, abs=0.05) and b.psidot[0] == pytest.approx(0.02, abs=1e-3)
    assert b.psidot[1] > b.psidot[0] and b.V[16] < b.V[0]          # counter-clockwise in (V, psidot)
    u = np.column_stack([(b.V - V[0]) / (V[-1] - V[0]), (b.psidot - P[0]) / (P[-1] - P[0])])
    step = np.linalg.norm(np.diff(np.vstack([u, u[:1]]), axis=0), axis=1)
    assert step.std() / step.mean() < 0.05                           # even arc-length spacing
    assert B.polygon_area(b.V, b.psidot) == pytest.approx(np.pi * 25 * 0.15, rel=0.01)


def test_point_k_means_the_same_place_on_neighbouring_slices():
    a = B.extract(V, P, slice_of(ellipse), refine=lambda p, s: ellipse(p[:, 0], p[:, 1]))
    shifted = lambda x, y: ellipse(x, y, c=(62.0, 0.03), a=24.0)  # noqa: E731
    b = B.extract(V, P, slice_of(shifted), refine=lambda p, s: shifted(p[:, 0], p[:, 1]))
    assert np.max(np.abs(a.V - b.V)) < 3.5 and np.max(np.abs(a.psidot - b.psidot)) < 0.02


def test_flags():
    empty = B.extract(V, P, np.zeros((P.size, V.size), bool))
    assert empty.flags == B.EMPTY and np.isnan(empty.V).all()
    two = lambda x, y: ellipse(x, y, (40, 0), 8, 0.08) | ellipse(x, y, (75, 0), 12, 0.1)  # noqa: E731
    b = B.extract(V, P, slice_of(two), refine=lambda p, s: two(p[:, 0], p[:, 1]))
    assert b.flags & B.ISLANDS and b.n_islands == 2 and b.V.min() > 62   # the larger island is kept
    ring = lambda x, y: ellipse(x, y) & ~ellipse(x, y, a=10, b=0.06)   # noqa: E731
    assert B.extract(V, P, slice_of(ring)).flags & B.HOLES
    big = lambda x, y: ellipse(x, y, a=50)                             # cut by the grid's V range
    e = B.extract(V, P, slice_of(big), refine=lambda p, s: big(p[:, 0], p[:, 1]))
    assert e.flags & B.GRID_EDGE and e.V.max() <= V[-1] + 1e-9 and e.V.min() >= V[0] - 1e-9


def test_refinement_passes_member_seeds():
    seen = []

    def member(pts, seeds):
        seen.append(seeds)
        return ellipse(pts[:, 0], pts[:, 1])

    m = slice_of(ellipse)
    B.extract(V, P, m, refine=member, steps=2)
    seeds = np.concatenate(seen)
    assert m.ravel()[seeds].all()                                   # every seed is a member grid point
