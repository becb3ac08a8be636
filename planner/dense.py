"""Dense checks of a solved mesh between its nodes: where its path cuts the terrain or leaves
the estimated envelope (the networks themselves, not the NLP's smooth representation).
Used to refine meshes and to accept a real-time segment; :mod:`planner.verify` is the
independent check of a whole plan."""
from __future__ import annotations

import numpy as np

from planner.ocp import Problem, Solution

PER_INTERVAL = 10         # dense points per node interval
CLEARANCE_TOL_M = 1.0     # a dense point lower than the required clearance by more than this cuts


def clearance_margin(problem: Problem, X: np.ndarray, lateral_m=0.0) -> np.ndarray:
    """Height above terrain minus the required clearance [m] at states X (m, 4); with
    ``lateral_m``, above the highest terrain within that distance sideways (:mod:`planner.terrain`)."""
    ter, cl = problem.terrain, problem.clearance
    ground = ter.elevation(X[:, 0], X[:, 1]) if np.all(np.asarray(lateral_m) == 0) else \
        ter.elevation_within(X[:, 0], X[:, 1], lateral_m)
    return X[:, 2] - ground - cl.required(X[:, 0], X[:, 1])


def cutting_intervals(problem: Problem, sol: Solution, per_interval: int = PER_INTERVAL,
                      tol: float = CLEARANCE_TOL_M) -> np.ndarray:
    """Mesh intervals where the dense path violates the clearance by more than ``tol`` [m]."""
    t, X, _ = sol.dense(per_interval)
    bad = clearance_margin(problem, X) < -tol
    if not bad.any():
        return np.array([], int)
    return np.unique(sol.mesh.interval_of(sol.tau_of(t[bad])))


def bad_intervals(problem: Problem, sol: Solution, per_interval: int = PER_INTERVAL) -> np.ndarray:
    """Mesh intervals whose dense path cuts the terrain or leaves the estimated envelope."""
    t, X, U = sol.dense(per_interval)
    env = problem.envelope.envelope
    out = ~env.contains(np.clip(X[:, 2], env.h[0], env.h[-1]), U[:, 0], U[:, 1], U[:, 2])
    leaving = np.unique(sol.mesh.interval_of(sol.tau_of(t[out]))) if out.any() else np.array([], int)
    return np.union1d(cutting_intervals(problem, sol, per_interval), leaving).astype(int)
