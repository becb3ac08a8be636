"""How well an estimator predicts envelopes of failure degrees it was not trained on.

    python -m envelope.evaluate --mfe-db data/mfe.h5 --estimator envelope/estimator_data/plain --json

Per held-out degree and over all of them: median and minimum polygon IoU of estimated against
true slices, mean and max boundary-point error normalised by the slice's extent, and the
**false-safe area**: the fraction of the estimated envelope that lies outside the true one
(manoeuvres it allows that the aircraft cannot fly), plain and in conservative mode (with the
area the conservative margin gives up). Areas are measured by rasterising both polygons on a
fine grid in coordinates normalised by the database's V and psidot ranges.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.path import Path as MPath

from envelope import store
from models.exit_codes import ExitCode
from envelope.estimator import Estimator, EstimatorError

RASTER = 160    # raster cells per unit of normalised coordinates


def _norm(V, P, b: store.Boundaries):
    return np.column_stack([(V - b.V_axis[0]) / np.ptp(b.V_axis), (P - b.psidot_axis[0]) / np.ptp(b.psidot_axis)])


def slice_metrics(true_xy: np.ndarray | None, est_xy: np.ndarray | None) -> dict:
    """IoU, areas and the area of est outside true for two polygons (normalised coordinates;
    None = empty)."""
    if true_xy is None and est_xy is None:
        return {"iou": 1.0, "est_area": 0.0, "true_area": 0.0, "outside": 0.0, "inside_true": 0.0}
    polys = [p for p in (true_xy, est_xy) if p is not None]
    lo = np.min([p.min(axis=0) for p in polys], axis=0) - 0.01
    hi = np.max([p.max(axis=0) for p in polys], axis=0) + 0.01
    nx, ny = (np.maximum(8, np.ceil((hi - lo) * RASTER)).astype(int))
    gx, gy = np.meshgrid(lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx,
                         lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    cell = (hi[0] - lo[0]) / nx * (hi[1] - lo[1]) / ny
    t = MPath(true_xy).contains_points(pts) if true_xy is not None else np.zeros(len(pts), bool)
    e = MPath(est_xy).contains_points(pts) if est_xy is not None else np.zeros(len(pts), bool)
    union = (t | e).sum()
    return {"iou": float((t & e).sum() / union) if union else 1.0, "est_area": float(e.sum() * cell),
            "true_area": float(t.sum() * cell), "outside": float((e & ~t).sum() * cell),
            "inside_true": float((t & e).sum() * cell)}


def slice_pairs(est: Estimator, b: store.Boundaries, X: np.ndarray) -> list[tuple]:
    """(true, estimated) boundary polygons, normalised (None = empty), of the database slices
    X (n, 3) = (h [m], gamma [rad], degree [deg])."""
    V, P, ok = est.boundary(X[:, 0], X[:, 1], X[:, 2], allow_extrapolation=True)
    pairs = []
    for n, (h, g, d) in enumerate(X):
        fi = int(np.flatnonzero(np.isclose(b.failure_degree_deg, d))[0])
        ih, ig = int(np.argmin(np.abs(b.h - h))), int(np.argmin(np.abs(b.gamma - g)))
        t_xy = None if b.flags[fi, ih, ig] & 1 else _norm(b.V[fi, ih, ig], b.psidot[fi, ih, ig], b)
        pairs.append((t_xy, _norm(V[n], P[n], b) if ok[n] else None))
    return pairs


def evaluate_slices(est: Estimator, b: store.Boundaries, X: np.ndarray) -> dict:
    """Metrics of ``est`` over the database slices X (n, 3) = (h [m], gamma [rad], degree [deg])."""
    ious, errs, errmax, outside, est_area, true_area, kept = [], [], [], 0.0, 0.0, 0.0, 0.0
    for t_xy, e_xy in slice_pairs(est, b, X):
        m = slice_metrics(t_xy, e_xy)
        if not (t_xy is None and e_xy is None):
            ious.append(m["iou"])
        if t_xy is not None and e_xy is not None:
            ext = np.ptp(t_xy, axis=0).max()
            d = np.linalg.norm(t_xy - e_xy, axis=1) / max(ext, 1e-9)
            errs.append(d.mean())
            errmax.append(d.max())
        outside += m["outside"]
        est_area += m["est_area"]
        true_area += m["true_area"]
        kept += m["inside_true"]
    return {"median_iou": float(np.median(ious)) if ious else 1.0, "min_iou": float(min(ious, default=1.0)),
            "mean_point_error": float(np.mean(errs)) if errs else 0.0,
            "max_point_error": float(max(errmax, default=0.0)),
            "false_safe_area": outside / est_area if est_area else 0.0,
            "true_area_covered": kept / true_area if true_area else 1.0}


def evaluate_degree(est: Estimator, b: store.Boundaries, fi: int, conservative: Estimator | None = None) -> dict:
    """Metrics of one failure (database index fi) over all its (h, gamma) slices."""
    H, G = np.meshgrid(b.h, b.gamma, indexing="ij")
    X = np.column_stack([H.ravel(), G.ravel(), np.full(H.size, float(b.failure_degree_deg[fi]))])
    return {mode: evaluate_slices(e, b, X) for mode, e in (("plain", est), ("conservative", conservative))
            if e is not None}


def summarise(plain: list[dict], cons: list[dict] | None = None) -> dict:
    """Metrics of several groups of slices (:func:`evaluate_slices`) as one: the median of the
    medians, the least IoU, the mean false-safe area; with ``cons``, the conservative mode's."""
    if cons is None:
        return {"median_iou": float(np.median([p["median_iou"] for p in plain])),
                "min_iou": float(min(p["min_iou"] for p in plain)),
                "mean_point_error": float(np.mean([p["mean_point_error"] for p in plain])),
                "max_point_error": float(max(p["max_point_error"] for p in plain)),
                "false_safe_area": float(np.mean([p["false_safe_area"] for p in plain])),
                "true_area_covered": float(np.mean([p["true_area_covered"] for p in plain]))}
    out = summarise(plain)
    c = summarise(cons)
    out.update(false_safe_area_max=float(max(p["false_safe_area"] for p in plain)),
               false_safe_area_conservative=c["false_safe_area"],
               area_given_up_conservative=out["true_area_covered"] - c["true_area_covered"])
    del out["mean_point_error"], out["max_point_error"], out["true_area_covered"]
    return out


def evaluate(est: Estimator, b: store.Boundaries, degrees: list[float]) -> dict:
    """Metrics of ``est`` at each of ``degrees``, plain and conservative (each degree with its own
    calibrated margin, :meth:`envelope.estimator.Estimator.margin_at`), and over all of them."""
    per = {}
    for d in degrees:
        fi = int(np.flatnonzero(np.isclose(b.failure_degree_deg, d))[0])
        per[f"{d:g}"] = evaluate_degree(est, b, fi, est.conservative(at=[d]))
        per[f"{d:g}"]["conservative"]["margin"] = est.margin_at([d])
    return {"held_out_degrees": degrees,
            **summarise([v["plain"] for v in per.values()], [v["conservative"] for v in per.values()]),
            "conservative_margin": est.margin_at(degrees), "per_degree": per}


def _figure(est: Estimator, b: store.Boundaries, degrees: list[float], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ih = int(np.argmin(np.abs(b.h - 3048.0)))
    ig = int(np.argmin(np.abs(b.gamma - np.deg2rad(-5))))
    fig, ax = plt.subplots(figsize=(7, 5))
    for c, d in enumerate(degrees):
        fi = int(np.flatnonzero(np.isclose(b.failure_degree_deg, d))[0])
        V, P, ok = est.boundary(b.h[ih], b.gamma[ig], d)
        if not b.flags[fi, ih, ig] & 1:
            ax.plot(np.r_[b.V[fi, ih, ig], b.V[fi, ih, ig, :1]], np.rad2deg(np.r_[b.psidot[fi, ih, ig],
                    b.psidot[fi, ih, ig, :1]]), color=f"C{c}", label=f"{d:g}° true")
        if ok[0]:
            ax.plot(np.r_[V[0], V[0, :1]], np.rad2deg(np.r_[P[0], P[0, :1]]), "--", color=f"C{c}",
                    label=f"{d:g}° estimated")
    ax.set(xlabel="V [m/s]", ylabel="ψ̇ [deg/s]", title=f"held-out rudder jams, h = {b.h[ih]:.0f} m, γ = -5°")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "estimator_held_out.png"
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m envelope.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mfe-db", "--db", dest="db", required=True, type=Path,
                    help="the MFE database (HDF5, python -m pipelines.database); --db is the old name")
    ap.add_argument("--estimator", type=Path, default=None, help="estimator directory (default: the shipped one)")
    ap.add_argument("--degrees", help="comma-separated degrees (default: the estimator's held-out ones)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--figure", type=Path, help="directory for the true-vs-estimated figure")
    args = ap.parse_args(argv)
    try:
        given = [float(x) for x in args.degrees.split(",")] if args.degrees else None
    except ValueError:
        print(f"error: --degrees must be comma-separated numbers in degrees, got {args.degrees!r}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        est = Estimator.load(args.estimator)
        problems = store.check(args.db)
        if problems:
            raise ValueError(f"{args.db} is not a sound MFE database: {'; '.join(problems)}")
        b = store.read_boundaries(args.db, est.meta.get("envelope", "plain"))
        if b.V.shape[-1] != est.K:
            raise ValueError(f"the estimator has K = {est.K} boundary points per slice, {args.db} has "
                             f"{b.V.shape[-1]}: evaluate an estimator on a database of its own kind")
    except (EstimatorError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    degrees = given or [float(d) for d in est.meta.get("held_out_degrees_deg", [])]
    missing = [d for d in degrees if not np.isclose(b.failure_degree_deg, d).any()]
    if not degrees or missing:
        print(f"error: degrees {missing or degrees} are not in {args.db}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    same = b.sha256 in (est.meta.get("db_sha256"), est.meta.get("held_out_db_sha256"))
    if not same:
        print(f"warning: {args.db} is not the database this estimator was trained on, nor the one it was measured "
              f"on (content sha256 {b.sha256[:12]}…, trained on {str(est.meta.get('db_sha256'))[:12]}…): its held-out "
              "degrees may not be held out here", file=sys.stderr)
    res = evaluate(est, b, degrees)
    res["same_database_as_training"] = same
    if args.figure:
        res["figure"] = str(_figure(est, b, degrees, args.figure))
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{'degree':>7} {'median IoU':>11} {'min IoU':>8} {'false-safe':>11} {'cons. false-safe':>17} {'margin':>7} "
          f"{'mean err':>9}")
    for d, v in res["per_degree"].items():
        p, c = v["plain"], v["conservative"]
        print(f"{d:>7} {p['median_iou']:11.4f} {p['min_iou']:8.4f} {100 * p['false_safe_area']:10.2f}% "
              f"{100 * c['false_safe_area']:16.2f}% {c['margin']:7.4f} {p['mean_point_error']:9.4f}")
    print(f"median_iou={res['median_iou']:.4f} min_iou={res['min_iou']:.4f} false_safe_area={res['false_safe_area']:.4f} "
          f"false_safe_area_conservative={res['false_safe_area_conservative']:.4f} "
          f"area_given_up_conservative={res['area_given_up_conservative']:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
