"""The trim's root finder: batched Newton with Broyden updates, on columns (:func:`solve`);
its constants below, each with its reason."""
from __future__ import annotations

import numpy as np

from envelope.batch import Batched

TOL = 1e-10              # converged when max |residual| (scaled, 1/s) is below this
STEP_CLIP = 0.2          # largest step of any unknown [rad, or throttle fraction]: a full Newton step
                         # from a poor guess jumps across the tables' kinks (set by hand, not tuned)
HALVINGS = 3             # backtracking halvings of a step that does not reduce max |r|
SLOW_RATIO = 0.5         # a residual that does not fall below this share of the last gets an exact Jacobian
STALL_ITERATIONS = 4     # a point whose best residual has not improved for this many iterations is abandoned
HOPELESS_AFTER = 12      # ... as is one still above HOPELESS_RESIDUAL after this many iterations
HOPELESS_RESIDUAL = 1e-3  # [1/s]: both abandonments spend no more time outside the trimmable region


def blocks(J: np.ndarray, n: int) -> np.ndarray:
    """6 x 6n horizontally stacked Jacobians -> n x 6 x 6."""
    return J.reshape(6, n, 6).transpose(1, 0, 2)


def solve(residual: Batched, newton: Batched, P: np.ndarray, Z0: np.ndarray, J0: np.ndarray | None = None,
          max_iter: int = 40):
    """Batched root finding of ``residual(z, p)`` on columns of P, Z0 (6 x N); ``newton(z, p)``
    gives the residual and its exact Jacobian.

    Newton with the exact AD Jacobian where no Jacobian is given, Broyden updates of a
    neighbour's Jacobian otherwise (continuation); a fresh exact Jacobian whenever the
    residual fails to halve (:data:`SLOW_RATIO`). Steps are clipped to :data:`STEP_CLIP` (rad,
    or throttle fraction) and halved (up to :data:`HALVINGS` times) where they do not reduce
    max |r|; where no halving helps the full step is taken anyway (non-monotone: crossing a
    stall branch or a table kink can raise |r| for one step). The best iterate is kept; a point
    whose best has not improved for :data:`STALL_ITERATIONS` iterations, or is still above
    :data:`HOPELESS_RESIDUAL` after :data:`HOPELESS_AFTER`, is abandoned (outside the trimmable
    region).
    Returns (Z, R, J, iterations): the best iterates and their residuals (6 x N).
    """
    Z = Z0.copy()
    n = Z.shape[1]
    if J0 is None:
        R, J = newton(Z, P)
        J = blocks(J, n)
    else:
        (R,) = residual(Z, P)
        J = J0.copy()

    def inf_norm(r):
        nr = np.abs(r).max(axis=0)
        nr[~np.isfinite(nr)] = np.inf
        return nr

    its = np.zeros(n, int)
    norm = inf_norm(R)
    Zb, Rb, best = Z.copy(), R.copy(), norm.copy()
    best_it = np.zeros(n, int)          # iteration of the last improvement of the best
    alive = np.ones(n, bool)
    for it in range(max_iter):
        act = np.flatnonzero(alive & (best > TOL))
        if act.size == 0:
            break
        Ja, Ra = J[act], R[:, act].T
        ok = np.isfinite(Ja).all(axis=(1, 2)) & np.isfinite(Ra).all(axis=1)
        Ja[~ok], Ra[~ok] = np.eye(6), 0.0
        try:
            dz = -np.linalg.solve(Ja, Ra[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular Jacobian in the batch: least squares
            dz = -np.einsum("nij,nj->ni", np.linalg.pinv(Ja), Ra)
        dz /= np.maximum(1.0, np.abs(dz).max(axis=1) / STEP_CLIP)[:, None]
        Zn = Z[:, act] + dz.T
        (Rn,) = residual(Zn, P[:, act])
        nn = inf_norm(Rn)
        full = (dz.copy(), Zn.copy(), Rn.copy(), nn.copy())
        for _ in range(HALVINGS):   # backtracking
            bad = np.flatnonzero(~(nn < norm[act]))
            if bad.size == 0:
                break
            dz[bad] *= 0.5
            Zt = Z[:, act[bad]] + dz[bad].T
            (Rt,) = residual(Zt, P[:, act[bad]])
            Zn[:, bad], Rn[:, bad], nn[bad] = Zt, Rt, inf_norm(Rt)
        worse = np.flatnonzero(~(nn < norm[act]) & np.isfinite(full[3]))
        dz[worse], Zn[:, worse], Rn[:, worse], nn[worse] = (full[0][worse], full[1][:, worse],
                                                            full[2][:, worse], full[3][worse])
        its[act] += 1
        # Broyden's good update: J += (dr - J dz) dz^T / dz^T dz
        dr = (Rn - R[:, act]).T
        denom = np.einsum("ij,ij->i", dz, dz)
        upd = (dr - np.einsum("nij,nj->ni", Ja, dz)) / np.maximum(denom, 1e-300)[:, None]
        upd[~(denom > 0) | ~np.isfinite(upd).all(axis=1)] = 0.0
        J[act] = Ja + upd[:, :, None] * dz[:, None, :]
        take = np.isfinite(nn)
        slow = act[~(nn < SLOW_RATIO * norm[act] + TOL)]
        Z[:, act[take]], R[:, act[take]], norm[act[take]] = Zn[:, take], Rn[:, take], nn[take]
        improved = nn < best[act]
        acc = act[improved]
        Zb[:, acc], Rb[:, acc], best[acc], best_it[acc] = Zn[:, improved], Rn[:, improved], nn[improved], it
        alive &= ~((it - best_it >= STALL_ITERATIONS) | ((it >= HOPELESS_AFTER) & (best > HOPELESS_RESIDUAL)))
        # where the residual did not halve, restart from an exact Jacobian
        slow = slow[(best[slow] > TOL) & alive[slow]]
        if slow.size:
            Rs, Js = newton(Z[:, slow], P[:, slow])
            J[slow], R[:, slow] = blocks(Js, slow.size), Rs
            norm[slow] = inf_norm(Rs)
    return Zb, Rb, J, its
