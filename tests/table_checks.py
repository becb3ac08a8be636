"""Checks of a shipped slice table against the aircraft, shared by the failure kinds' tests
(tests/test_aileron.py, test_rudder_segment.py, test_elevator_side.py): manoeuvres well inside a
table's conservative slice, and whether the impaired aircraft trims them as reserved-MFE members (the
trim is the independent truth); a table's -d as the mirror image of its +d."""
from __future__ import annotations

import numpy as np

from models.limits import CONTROL_RESERVE


def well_inside(est, h: float, gamma: float, degree: float, shrink: float = 0.6, every: int = 8):
    """(V, psidot) points of ``est``'s slice at (h, gamma, degree), drawn ``shrink`` of the way from its
    mean to every ``every``-th boundary point. The slice must exist."""
    bV, bP, ok = est.boundary(h, gamma, degree)
    assert bool(ok[0]), f"no slice at {h} m, {np.rad2deg(gamma):g} deg, {degree:g} deg"
    cV, cP = bV[0].mean(), bP[0].mean()
    return cV + shrink * (bV[0] - cV)[::every], cP + shrink * (bP[0] - cP)[::every]


def reserved_members(trimmer, failure: str, h: float, gamma: float, V, P) -> np.ndarray:
    """Which manoeuvres (V, psidot) at (h, gamma) the aircraft with ``failure`` trims as MFE members
    keeping the default control reserve on every working control."""
    from envelope.membership import in_mfe
    from envelope.reserve import keeps_reserve

    tr = trimmer(failure)
    V, P = np.asarray(V, float), np.asarray(P, float)
    b = tr.trim_points(np.full(V.size, h), V, np.full(V.size, gamma), P)
    return in_mfe(b.status, b.stable, b.controllable) & keeps_reserve(b.g, tr.structure.free_groups, CONTROL_RESERVE,
                                                                      tr.aircraft.flown_travel)


def assert_mirror_image(est, h: float, gamma: float, degree: float) -> None:
    """``est`` answers -degree as the mirror image of +degree (psidot negated, points reversed), and
    the slice is not its own mirror image (the negative control)."""
    V, P, ok = est.boundary(h, gamma, degree)
    Vm, Pm, okm = est.boundary(h, gamma, -degree)
    assert bool(ok[0]) and bool(okm[0])
    np.testing.assert_allclose(Vm[0], V[0, ::-1])
    np.testing.assert_allclose(Pm[0], -P[0, ::-1])
    assert not np.allclose(Pm[0], P[0])


def assert_one_sided_pair(left, right, h: float, gamma: float, degree: float) -> None:
    """A one-sided jam's pair of tables: ``left`` answers both signs from its own slices (its -degree
    is not the mirror image of +degree: a left jam's mirror is a right one), and ``right`` is
    ``left`` seen in a mirror at the same degree (psidot negated, points reversed)."""
    assert left.is_table and not left.mirrors and left.mirror_of is None
    assert right.mirror_of == left.kind
    V, P, ok = left.boundary(h, gamma, degree)
    Vm, Pm, okm = left.boundary(h, gamma, -degree)
    assert bool(ok[0]) and bool(okm[0])
    assert not (np.allclose(Vm[0], V[0, ::-1], atol=0.5) and np.allclose(Pm[0], -P[0, ::-1], atol=0.002))
    Vr, Pr, okr = right.boundary(h, gamma, degree)
    assert bool(okr[0])
    np.testing.assert_allclose(Vr[0], V[0, ::-1])
    np.testing.assert_allclose(Pr[0], -P[0, ::-1])
