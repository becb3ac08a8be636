"""The envelope of a discrete failure looked up from its database slices (issue 13 item 3).

NASA's damage cases (SPEC §11) are six different aircraft, not degrees of one failure: there is
nothing between case 2 and case 3 for a network to interpolate. Their envelope is therefore the
database itself: a failure's boundary at (h, gamma) is the bilinear interpolation, point by
point, of the boundaries of the four database slices around it (point k means the same place on
every slice, :mod:`envelope.boundary`), at exactly one of the cases. A slice exists only where
every slice it interpolates exists (an empty neighbour makes the cell empty: conservative).

The table answers the estimator's interface (:class:`envelope.estimator.Estimator` with a
:class:`SliceTable` for weights), so the planner, the margins and the membership tests use it
unchanged. Its held-out metrics are measured on database slices it did not see: tables built on
every other flight-path angle (and, separately, every other altitude) predict the slices in
between, twice the shipped spacing; the conservative margin is calibrated on the same pairs.

    python -m envelope.slices --mfe-db data/mfe-damage.h5 --out envelope/estimator_data/damage-reserved
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envelope import store
from envelope.estimator import Estimator, EstimatorError
from models.exit_codes import ExitCode

FILE = "slices.npz"         # a slice-table estimator directory: slices.npz + meta.json
BOUND = 0.005               # the conservative margin's false-safe bound (as envelope.train's default)


@dataclass(frozen=True, eq=False)
class SliceTable:
    """Normalised outputs of every database slice, as the networks would give them:
    y (n_degree, n_h, n_gamma, K + 1, 2), rows 0..K-1 the boundary points, row K (2 A - 1, 0) with A the
    normalised area (0: empty); axes normalised like the estimator's inputs."""

    h: np.ndarray
    gamma: np.ndarray
    degree: np.ndarray
    y: np.ndarray

    def forward(self, x: np.ndarray) -> np.ndarray:
        """x (m, 3) normalised (h, gamma, degree) -> (K + 1, m, 2), the interface of
        :meth:`envelope.estimator.Weights.forward`; the degree is the nearest of the table's
        (the estimator has refused any other)."""
        x = np.atleast_2d(np.asarray(x, float))
        d = np.argmin(np.abs(x[:, 2:3] - self.degree[None, :]), axis=1)
        (i0, i1, wh), (j0, j1, wg) = (_bracket(ax, x[:, c]) for c, ax in ((0, self.h), (1, self.gamma)))
        corners = [(i0, j0, (1 - wh) * (1 - wg)), (i1, j0, wh * (1 - wg)), (i0, j1, (1 - wh) * wg), (i1, j1, wh * wg)]
        out = np.zeros((x.shape[0], self.y.shape[3], 2))
        area = np.full(x.shape[0], np.inf)
        for i, j, w in corners:
            yc = self.y[d, i, j]                                       # (m, K + 1, 2)
            out += w[:, None, None] * yc
            area = np.where(w > 1e-12, np.minimum(area, yc[:, -1, 0]), area)
        out[:, -1, 0] = area                                           # the smallest area around: an empty
        out[:, -1, 1] = 0.0                                            # neighbour empties the cell
        return out.transpose(1, 0, 2)


def _bracket(axis: np.ndarray, v: np.ndarray):
    """Lower and upper grid index and weight of v on axis (clamped to its ends)."""
    if len(axis) == 1:
        z = np.zeros(len(v), int)
        return z, z, np.zeros(len(v))
    v = np.clip(v, axis[0], axis[-1])
    i = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, len(axis) - 2)
    return i, i + 1, (v - axis[i]) / (axis[i + 1] - axis[i])


def table(b: store.Boundaries, ih=None, ig=None) -> Estimator:
    """The slice-table estimator of every failure of ``b`` but the unimpaired one, on the
    altitudes ``ih`` and flight-path angles ``ig`` (indices; default: all)."""
    ih = np.arange(len(b.h)) if ih is None else np.asarray(ih)
    ig = np.arange(len(b.gamma)) if ig is None else np.asarray(ig)
    fi = np.flatnonzero(np.isfinite(b.failure_degree_deg))
    degrees = [float(b.failure_degree_deg[i]) for i in fi]
    if not degrees:
        raise ValueError("the database holds no failure but the unimpaired aircraft")
    h, g = b.h[ih], b.gamma[ig]
    lo = np.array([b.h.min(), b.gamma.min(), min(degrees)])
    hi = np.array([b.h.max(), b.gamma.max(), max(degrees)])
    hi = np.where(hi > lo, hi, lo + 1.0)
    vr, pr = [float(b.V_axis[0]), float(b.V_axis[-1])], [float(b.psidot_axis[0]), float(b.psidot_axis[-1])]
    sel = np.ix_(fi, ih, ig)
    empty = (b.flags[sel] & 1).astype(bool)
    V, P = b.V[sel], b.psidot[sel]
    yV = np.where(empty[..., None], 0.0, 2 * (V - vr[0]) / (vr[1] - vr[0]) - 1)
    yP = np.where(empty[..., None], 0.0, 2 * (P - pr[0]) / (pr[1] - pr[0]) - 1)
    A = np.where(empty, 0.0, b.area[sel] / (np.ptp(b.V_axis) * np.ptp(b.psidot_axis)))
    y = np.concatenate([np.stack([yV, yP], -1), np.stack([2 * A - 1, np.zeros_like(A)], -1)[..., None, :]], -2)
    norm = [2 * (a - lo[c]) / (hi[c] - lo[c]) - 1 for c, a in enumerate((h, g, np.array(degrees)))]
    from envelope.train import failure_kind

    meta = {"K": int(b.V.shape[-1]), "hidden": 0, "type": "slices", "aircraft": b.aircraft, "kind": failure_kind(b),
            "input_lo": lo.tolist(), "input_hi": hi.tolist(), "V_range": vr, "psidot_range": pr,
            "h": h.tolist(), "gamma": g.tolist(), "train_degrees_deg": degrees, "held_out_degrees_deg": [],
            "db_sha256": b.sha256, "envelope": b.envelope, "control_reserve": b.control_reserve}
    return Estimator(SliceTable(*norm, y.astype(np.float32)), meta)


def held_out_pairs(b: store.Boundaries) -> list[tuple[Estimator, np.ndarray]]:
    """(table, the slices it did not see (n, 3) [h m, gamma rad, degree deg]) pairs: every other
    flight-path angle, and every other altitude, predicted from their neighbours."""
    degrees = b.failure_degree_deg[np.isfinite(b.failure_degree_deg)]
    pairs = []
    for axis, n in ((1, len(b.gamma)), (0, len(b.h))):
        kept, left = np.arange(0, n, 2), np.arange(1, n - 1, 2)       # interior slices between two kept ones
        if not len(left):
            continue
        est = table(b, ih=kept if axis == 0 else None, ig=kept if axis == 1 else None)
        hs = b.h[left] if axis == 0 else b.h
        gs = b.gamma[left] if axis == 1 else b.gamma
        H, G, D = np.meshgrid(hs, gs, degrees, indexing="ij")
        pairs.append((est, np.column_stack([H.ravel(), G.ravel(), D.ravel()])))
    return pairs


def held_out_metrics(b: store.Boundaries, margin: float) -> dict:
    """The held-out metrics (:func:`envelope.evaluate.evaluate_slices`) of the pairs of
    :func:`held_out_pairs`, plain and with ``margin``, over all of them and per failure."""
    from envelope.evaluate import evaluate_slices, summarise

    pairs = held_out_pairs(b)
    out = {"held_out": "every other flight-path angle and every other altitude, from tables without them "
                       "(twice the shipped spacing)"}
    per = {}
    for d in b.failure_degree_deg[np.isfinite(b.failure_degree_deg)]:
        per[f"{d:g}"] = {mode: summarise([evaluate_slices(e.conservative(m), b, X[np.isclose(X[:, 2], d)])
                                          for e, X in pairs])
                         for mode, m in (("plain", 0.0), ("conservative", margin))}
    out.update(summarise([v["plain"] for v in per.values()], [v["conservative"] for v in per.values()]))
    out["per_degree"] = per
    return out


def build(b: store.Boundaries, bound: float = BOUND) -> Estimator:
    """The shipped table of ``b`` with its conservative margin calibrated on the held-out pairs
    (:func:`envelope.train.calibrate_margin`) and their metrics in its metadata."""
    from envelope.train import calibrate_margin

    t0 = time.perf_counter()
    margin = calibrate_margin(held_out_pairs(b), b, bound)
    est = table(b)
    est.meta.update(conservative_margin=margin, conservative_calibration=(
        f"held-out slices (every other gamma, every other h) below {bound:g} false-safe area"),
        held_out_metrics=held_out_metrics(b, margin), build_time_s=time.perf_counter() - t0)
    return est


def save(est: Estimator, path: Path) -> None:
    t = est.weights
    path.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path / FILE, h=t.h, gamma=t.gamma, degree=t.degree, y=t.y)
    (path / "meta.json").write_text(json.dumps(est.meta, indent=1, sort_keys=True))


def load(path: Path) -> SliceTable:
    try:
        with np.load(path / FILE) as z:
            return SliceTable(*(np.asarray(z[k], float) for k in ("h", "gamma", "degree")), np.asarray(z["y"], float))
    except (OSError, KeyError, ValueError) as exc:
        raise EstimatorError(f"cannot load a slice table from {path}: {exc}; rebuild it with "
                             "`python -m envelope.slices`") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m envelope.slices", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mfe-db", required=True, type=Path, help="the MFE database (python -m pipelines.database)")
    ap.add_argument("--out", required=True, type=Path, help="the estimator directory to write (a new one)")
    ap.add_argument("--envelope", choices=sorted(store.BOUNDARY_PREFIXES), default="reserved",
                    help="the plain MFE, or the one that keeps the database's control reserve (default)")
    ap.add_argument("--false-safe-bound", type=float, default=BOUND)
    args = ap.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        print(f"error: {args.out} is not empty; write to a new directory and promote it "
              "(python -m envelope.promote)", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        problems = store.check(args.mfe_db)
        if problems:
            raise ValueError(f"{args.mfe_db} is not a sound MFE database: {'; '.join(problems)}")
        b = store.read_boundaries(args.mfe_db, args.envelope)
        est = build(b, args.false_safe_bound)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    save(est, args.out)
    m = est.meta["held_out_metrics"]
    print(f"slice table of {est.kind} failures {est.meta['train_degrees_deg']} ({args.envelope} envelope) -> {args.out}")
    print(f"held out: median_iou={m['median_iou']:.4f} min_iou={m['min_iou']:.4f} "
          f"false_safe_area={m['false_safe_area']:.4f} false_safe_area_conservative="
          f"{m['false_safe_area_conservative']:.4f} area_given_up_conservative={m['area_given_up_conservative']:.4f} "
          f"conservative_margin={est.meta['conservative_margin']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
