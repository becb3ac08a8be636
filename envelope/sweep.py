"""One unit of an envelope sweep: every trim of one (failure, altitude) slab and the boundary
of each of its (V, psidot) slices (paper §II.B).

A slab is the grid gamma x psidot x V at one h, trimmed by continuation
(:meth:`envelope.trim.Trimmer.trim_grid`); the boundary of each gamma slice is then refined
by bisection trims along the crossing grid edges (:mod:`envelope.boundary`). Slabs are
independent, deterministic and small (seconds), so a sweep can run them anywhere (here, in
a process pool, or on a Dask cluster) and resume after an interruption slab by slab.

MFE membership (paper §II.B): the trim converged, lies within the limits of SPEC §10, and is
stable, or unstable with a full-rank controllability matrix (lost surfaces removed).
The *reserved* MFE (issue 11 item 5) asks besides that every working control keeps
``control_reserve`` of its flown travel (:mod:`envelope.reserve`); its slices get their own
boundaries, refined by their own bisection trims.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from envelope import boundary, reserve
from envelope.membership import in_mfe
from envelope.trim import VIOLATION_NAMES, Trimmer
from models.failures import Failure
from models.limits import CONTROL_RESERVE


@dataclass(frozen=True)
class SlabTask:
    """h [m]; gamma [rad], psidot [rad/s], V [m/s] grid axes; K boundary points."""

    failure: str
    h: float
    gamma: tuple[float, ...]
    psidot: tuple[float, ...]
    V: tuple[float, ...]
    K: int = 64
    refine_steps: int = 6
    jit: bool = True
    threads: int = 2
    control_reserve: float = CONTROL_RESERVE
    aircraft: str = "gtm"               # models.aircraft.AIRCRAFT
    retry_limits: bool = False          # the repair's options (envelope.trim.Trimmer.trim_grid)
    mirror_seeds: bool = False

    @property
    def key(self) -> str:
        return f"{self.failure}@h={self.h:g}"

    @property
    def n_trims(self) -> int:
        return len(self.gamma) * len(self.psidot) * len(self.V)


@lru_cache(maxsize=None)
def _aircraft(name: str = "gtm"):
    from models.aircraft import load

    return load(name)


@lru_cache(maxsize=None)
def _problem(canonical: Failure, jit: bool, threads: int, aircraft: str = "gtm"):
    """The compiled trim problem of one failure structure, once per process."""
    return Trimmer(_aircraft(aircraft), canonical, jit=jit, threads=threads).problem


def trimmer(label: str, jit: bool = True, threads: int = 2, aircraft: str = "gtm") -> Trimmer:
    """A trimmer for ``label`` of ``aircraft`` sharing the compiled problem of its structure (per process)."""
    ac = _aircraft(aircraft)
    f = Failure.parse(label, ac.failures)
    canonical = dataclasses.replace(f, jams=tuple((s, 0.0) for s, _ in f.jams), label="structure")
    return Trimmer(ac, f, problem=_problem(canonical, jit, threads, aircraft))


def run_slab(task: SlabTask) -> dict[str, np.ndarray]:
    """Trim one slab and extract its boundaries, plain and reserved. Arrays are shaped
    (gamma, psidot, V[, ...]); boundary arrays (gamma, K)."""
    tr = trimmer(task.failure, task.jit, task.threads, task.aircraft)
    free, travel = tr.structure.free_groups, tr.aircraft.flown_travel
    gam, psi, V = (np.asarray(a, float) for a in (task.gamma, task.psidot, task.V))
    b = tr.trim_grid(np.array([task.h]), V, gam, psi, retry_limits=task.retry_limits, mirror_seeds=task.mirror_seeds)
    shape = (len(gam), len(psi), len(V))
    member = in_mfe(b.status, b.stable, b.controllable).reshape(shape)
    member_r = member & reserve.keeps_reserve(b.g, free, task.control_reserve, travel).reshape(shape)
    Z = b.z.reshape(shape + (6,))
    out = {
        "x8": b.x8.reshape(shape + (8,)), "g": b.g.reshape(shape + (4,)),
        "residual": b.residual.reshape(shape), "status": b.status.reshape(shape).astype(np.int8),
        "violations": (b.violations.astype(np.int16) << np.arange(len(VIOLATION_NAMES), dtype=np.int16)
                       ).sum(axis=1).astype(np.int16).reshape(shape),
        "eigenvalues": b.eigenvalues.reshape(shape + (8,)),
        "stable": b.stable.reshape(shape), "marginal": b.marginal.reshape(shape),
        "controllable": b.controllable.reshape(shape),
        "controllability_rank": b.controllability_rank.reshape(shape).astype(np.int8),
        "iterations": b.iterations.reshape(shape).astype(np.int16), "in_mfe": member,
        "travel_left": reserve.travel_left(b.g, free, travel).reshape(shape + (4,)), "in_reserved_mfe": member_r,
    }
    refine_trims = 0
    for prefix, grid_member, reserved in (("boundary", member, False), ("reserved_boundary", member_r, True)):
        bV, bP = np.full((len(gam), task.K), np.nan), np.full((len(gam), task.K), np.nan)
        flags, islands, area = (np.zeros(len(gam), np.int8), np.zeros(len(gam), np.int16), np.zeros(len(gam)))
        for ig, g in enumerate(gam):
            def refine(pts, seeds, ig=ig, g=g, reserved=reserved):
                nonlocal refine_trims
                refine_trims += len(pts)
                r = tr.trim_points(np.full(len(pts), task.h), pts[:, 0], np.full(len(pts), g), pts[:, 1],
                                   guess=Z[ig].reshape(-1, 6)[seeds].T)
                ok = in_mfe(r.status, r.stable, r.controllable)
                return ok & reserve.keeps_reserve(r.g, free, task.control_reserve, travel) if reserved else ok

            sb = boundary.extract(V, psi, grid_member[ig], task.K, refine, task.refine_steps)
            bV[ig], bP[ig], flags[ig], islands[ig], area[ig] = sb.V, sb.psidot, sb.flags, sb.n_islands, sb.area
        out.update({f"{prefix}_V": bV, f"{prefix}_psidot": bP, f"{prefix}_flags": flags,
                    f"{prefix}_islands": islands, f"{prefix}_area": area})
    out["refine_trims"] = np.array(refine_trims)
    return out
