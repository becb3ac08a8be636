"""Batched trim against scipy.optimize.least_squares one point at a time, same points, same run.

    python benchmarks/bench_trim.py [--failure rudder-jam:10] [--baseline-points 300]

Batched: Trimmer.trim_grid (continuation, CSE + JIT Functions mapped over 2 threads) on a
grid of 24 948 manoeuvres (h 0/1000/3048/6000 m, gamma -5..5 deg, psidot -10..10 deg/s,
V 25..90 m/s), every converged trim classified (central-difference linearisation,
eigenvalues, PBH controllability). Baseline: least_squares (trf, 2-point Jacobian) on the
same compiled residual, one point at a time from the same cold guess, then the same
classification per point; timed on a random sample of the grid and scaled as a rate.
Re-trim: one warm trim from a neighbouring manoeuvre (V + 0.5 m/s), median of 200.
The last line is: trims_per_s=<x> scipy_per_s=<y> ratio=<x/y> retrim_ms=<z>
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import least_squares
from tqdm import tqdm

from envelope.trim import NOT_CONVERGED, TOL, Trimmer
from models.aircraft import load as load_aircraft
from models.units import DEG


def grid():
    return (np.array([0.0, 1000.0, 3048.0, 6000.0]), np.arange(25.0, 90.01, 2.5),
            np.arange(-5, 5.01, 1.0) * DEG, np.arange(-10, 10.01, 1.0) * DEG)


def scipy_trim(tr: Trimmer, h, V, gamma, psidot):
    """One point: least_squares on the residual, then the same classification."""
    P = tr._params(*(np.atleast_1d(float(x)) for x in (h, V, gamma, psidot)))
    z0 = tr.cold_guess(*P[:4])[:, 0]
    f = tr.problem.residual.function
    sol = least_squares(lambda z: np.array(f(z, P[:, 0]).full()).ravel(), z0, method="trf",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
    conv = np.abs(sol.fun).max() <= TOL
    if conv:
        x8, g = (np.array(o.full()) for o in tr.problem.point.function(sol.x, P[:, 0]))
        tr.classify(x8, g, np.atleast_1d(float(h)))
    return conv


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--failure", default="rudder-jam:10")
    ap.add_argument("--baseline-points", type=int, default=300)
    args = ap.parse_args(argv)
    gtm = load_aircraft("gtm")
    t0 = time.perf_counter()
    tr = Trimmer(gtm, args.failure)
    print(f"build (CSE + JIT) {time.perf_counter() - t0:.2f} s")
    h, V, g, p = grid()
    tr.trim_grid(h[:1], V[::4], g[::5], p[::5])        # warm-up: mapped Functions built once
    t0 = time.perf_counter()
    b = tr.trim_grid(h, V, g, p)
    t_batch = time.perf_counter() - t0
    conv = b.status != NOT_CONVERGED
    rate = conv.sum() / t_batch
    print(f"batched: {len(b)} points, {conv.sum()} converged and classified in {t_batch:.2f} s "
          f"({rate:.0f}/s); in the limits {int((b.status == 0).sum())}, stable {int(b.stable.sum())}")

    rng = np.random.default_rng(0)
    idx = rng.choice(len(b), size=min(args.baseline_points, len(b)), replace=False)
    tr_vm = Trimmer(gtm, args.failure, problem=tr.problem)
    t0 = time.perf_counter()
    n_conv = sum(scipy_trim(tr_vm, b.h[i], b.V[i], b.gamma[i], b.psidot[i])
                 for i in tqdm(idx, desc="scipy baseline", unit="trim"))
    t_scipy = time.perf_counter() - t0
    scipy_rate = max(n_conv, 1) / t_scipy
    print(f"scipy least_squares: {len(idx)} points, {n_conv} converged in {t_scipy:.2f} s ({scipy_rate:.1f}/s)")

    i0 = int(np.flatnonzero(conv & (b.V < 80))[len(np.flatnonzero(conv & (b.V < 80))) // 2])
    base = b.result(i0)
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        r = tr.trim(base.h, base.V + 0.5, base.gamma, base.psidot, guess=base)
        times.append(time.perf_counter() - t0)
    assert r.status != NOT_CONVERGED
    retrim_ms = 1e3 * float(np.median(times))
    print(f"re-trim from a neighbour: median {retrim_ms:.3f} ms ({r.iterations} iterations)")
    print(f"trims_per_s={rate:.0f} scipy_per_s={scipy_rate:.1f} ratio={rate / scipy_rate:.0f} retrim_ms={retrim_ms:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
