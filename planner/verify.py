"""An independent check of any plan (one piece or a list of segments).

The solution polynomials are evaluated densely between nodes (``per_interval`` points per node
interval); at every dense point: the height above terrain (against the required clearance,
and the minimum outside the approach zone), membership of (V, gamma, psidot) in the
estimated envelope (the networks themselves, not the NLP's smooth representation), and
membership in the true MFE by trimming the impaired aircraft there. It also reports how far the
plan's manoeuvres, flown node to node as the controller flies them, depart from its path.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from envelope.estimator import Envelope
from envelope.membership import in_mfe
from envelope.trim import Trimmer
from planner.dense import CLEARANCE_TOL_M, PER_INTERVAL, flown_path_mismatch
from planner.ocp import Problem, Solution


STALL_MARGIN_TOL = np.deg2rad(0.2)   # the floor's lift scaling holds to 0.1 deg (tests/test_speed_floor.py),
                                     # and the dense points lie between the nodes that carry its rows


@dataclass(frozen=True)
class DenseCheck:
    """What the dense check of a plan found, at ``dense_points`` points: the least height above
    terrain outside the approach zone [m] (None: every point is inside it) and anywhere [m]; how
    many points are below the required clearance (less its 1 m tolerance), outside the estimated
    envelope, and (None: not checked) outside the true envelope (the impaired aircraft cannot trim)."""

    dense_points: int
    min_clearance_m: float | None
    min_height_above_terrain_m: float
    clearance_violations: int
    envelope_violations: int
    trim_envelope_violations: int | None = None
    path_mismatch_m: float | None = None   # how far the manoeuvres, flown node to node, depart from the
                                           # planned path (planner.dense.flown_path_mismatch): reported
    max_trim_alpha_deg: float | None = None      # the largest trim alpha of the impaired aircraft at the points
                                                 # (None: not trimmed): the stall margin's second method, reported
    stall_margin_violations: int | None = None   # points whose trim alpha is above the limit less the stall margin
                                                 # by more than STALL_MARGIN_TOL (None: no margin or no trims)

    @property
    def passed(self) -> bool:
        return (self.clearance_violations == 0 and self.envelope_violations == 0
                and not self.trim_envelope_violations)

    @property
    def failures(self) -> str:
        """The reason of a failed check, in words."""
        return (f"the dense check of {self.dense_points} points found {self.clearance_violations} below the "
                f"clearance, {self.envelope_violations} outside the estimated envelope and "
                f"{self.trim_envelope_violations or 0} that the impaired aircraft cannot trim (outside the true "
                "envelope)")

    def as_dict(self) -> dict:
        return asdict(self)


def dense(solutions: list[Solution], per_interval: int = PER_INTERVAL):
    ts, Xs, Us = [], [], []
    for s in solutions:
        t, X, U = s.dense(per_interval)
        ts.append(t[:-1])
        Xs.append(X[:-1])
        Us.append(U[:-1])
    last = solutions[-1]
    ts.append(last.t[-1:])
    Xs.append(last.X[-1:])
    Us.append(last.U[-1:])
    return np.concatenate(ts), np.vstack(Xs), np.vstack(Us)


def verify(problem: Problem, envelope: Envelope, solutions: list[Solution], trimmer: Trimmer | None = None,
           per_interval: int = PER_INTERVAL) -> DenseCheck:
    t, X, U = dense(solutions, per_interval)
    ter, cl = problem.terrain, problem.clearance
    above = X[:, 2] - ter.elevation(X[:, 0], X[:, 1])
    need = cl.required(X[:, 0], X[:, 1])
    outside = cl.outside_zone(X[:, 0], X[:, 1])
    h0, h1 = envelope.h[0], envelope.h[-1]
    inside_est = envelope.contains(np.clip(X[:, 2], h0, h1), U[:, 0], U[:, 1], U[:, 2])
    trim_bad = alpha_max = stall_bad = None
    if trimmer is not None:
        b = trimmer.trim_points(X[:, 2], U[:, 0], U[:, 1], U[:, 2])
        trimmed = in_mfe(b.status, b.stable, b.controllable)
        trim_bad = int((~trimmed).sum())
        alpha = np.where(trimmed, b.x8[:, 1], -np.inf)
        alpha_max = float(np.rad2deg(alpha.max())) if trimmed.any() else None
        if problem.speed_floor is not None:      # the trims themselves, against the floor's lift scaling
            ceiling = trimmer.aircraft.trim_limits["alpha"][1] - problem.speed_floor.margin
            stall_bad = int((alpha > ceiling + STALL_MARGIN_TOL).sum())
    mismatch = max(flown_path_mismatch(s, problem.wind, per_interval) for s in solutions)
    return DenseCheck(int(len(t)), float(above[outside].min()) if outside.any() else None, float(above.min()),
                      int((above < need - CLEARANCE_TOL_M).sum()), int((~inside_est).sum()), trim_bad, mismatch,
                      alpha_max, stall_bad)
