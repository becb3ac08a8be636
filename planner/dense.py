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


def flown_path_mismatch(sol: Solution, wind=None, per_interval: int = PER_INTERVAL, substeps: int = 1) -> float:
    """How far [m] the path that ``sol``'s manoeuvres fly departs from its planned path: the
    kinematics (eqs. 27-30, :func:`planner.ocp.dynamics`, the known ``wind``) integrated (RK4)
    from its first state with its manoeuvres blended linearly from node to node, as the
    controller flies them, against its collocation polynomials, at every dense point. The NLP
    imposes the dynamics only at its nodes: a mesh too coarse for the turns it plans has a
    polynomial path that its manoeuvres do not fly (paper.toml's 150 s segments of 5 nodes: up to
    hundreds of metres, and the controller flew 3 km off the plan)."""
    from planner.ocp import dynamics

    t, X, U = sol.dense(per_interval)

    def f(x, u):
        return np.hstack([np.ravel(v) for v in dynamics(x, u, wind)]).astype(float)

    x = X[0].astype(float).copy()
    worst = 0.0
    for k in range(len(t) - 1):
        h = (t[k + 1] - t[k]) / substeps
        for j in range(substeps):
            a, b = j / substeps, (j + 1) / substeps
            u0, u1 = U[k] + a * (U[k + 1] - U[k]), U[k] + b * (U[k + 1] - U[k])
            um = 0.5 * (u0 + u1)
            k1 = f(x, u0)
            k2 = f(x + 0.5 * h * k1, um)
            k3 = f(x + 0.5 * h * k2, um)
            k4 = f(x + h * k3, u1)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        worst = max(worst, float(np.linalg.norm(x[:3] - X[k + 1, :3])))
    return worst
