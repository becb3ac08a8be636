"""The envelope looked up from the database's slices (issue 13 item 3): a table, not networks.

NASA's damage cases (SPEC §11) are six different aircraft, not degrees of one failure: there is
nothing between case 2 and case 3 for a network to interpolate. Their envelope is therefore the
database itself: a failure's boundary at (h, gamma) is the bilinear interpolation, point by
point, of the boundaries of the four database slices around it (point k means the same place on
every slice, :mod:`envelope.boundary`), at exactly one of the cases. A slice exists only where
every slice it interpolates exists (an empty neighbour makes the cell empty: conservative).

For a jam (a continuous degree) the same table is trilinear, in the degree too: the baseline the
networks of :mod:`envelope.train` are measured against (``--hold-out``: the same held-out degrees,
:mod:`envelope.evaluate`), and the estimator of a kind no network has learned.

The table answers the estimator's interface (:class:`envelope.estimator.Estimator` with a
:class:`SliceTable` for weights), so the planner, the margins and the membership tests use it
unchanged. Held-out metrics: for damage cases, database slices the table did not see (tables built
on every other flight-path angle, and separately every other altitude, predict the slices in
between, at twice the shipped spacing); for jams, held-out degrees. The conservative margin is
calibrated on slices the table did not see (for jams: leave-one-degree-out), never on the held-out ones.
A jam's held-out degrees are either left out of the table (``--hold-out``: the table then measured is
coarser there than the whole database's), or are those of a second database on the same grid
(``--held-out-db``: the table as shipped, measured at degrees between its own; every other one of them
calibrates the margin instead, since leave-one-degree-out measures the table at twice its spacing).

    python -m envelope.slices --mfe-db data/mfe-damage.h5 --out envelope/estimator_data/damage-reserved
    python -m envelope.slices --mfe-db data/mfe-aileron.h5 --hold-out 2.5,7.5,12.5,17.5 --out DIR
    python -m envelope.slices --mfe-db data/mfe-elevator.h5 --held-out-db data/mfe-elevator-midpoints.h5 --out DIR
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
from envelope.lift_coordinates import bands, from_lift, to_lift
from models.exit_codes import ExitCode

FILE = "slices.npz"         # a slice-table estimator directory: slices.npz + meta.json
# The kinds whose table holds each slice as bands of lift coordinates and interpolates them there
# (envelope.lift_coordinates, SliceTable.lift). With the elevator jammed the pitching moment's balance holds
# alpha, and so the lift coefficient, nearly fixed by the jam: each slice is a crescent of speeds that moves
# with the jam as 1/sqrt(C_L), and its neighbours' hardly overlap. Linear in (V, psidot), the table put a
# held-out jam's crescent between its neighbours' and too wide (docs/failures.md).
LIFT_COORDINATES = frozenset({"elevator"})
# The kinds whose table, calibrated on a held-out database, keeps one conservative margin for every degree
# (its bound met on the calibration degrees together) instead of a margin by interval (margin_by_interval). With the
# elevator jammed the estimator's margin is also the flight's headroom at a band's edge: on the table of 17
# jams, at the margins by interval (0 from 1.25 deg up, where one margin gives 0.015), two cases of the
# elevator campaign flown safely before passed 30 deg of bank (twenty-ninth stop); on the table of 33 jams,
# margins by interval with none below 0.015 flew 4 of the campaign's first 24 cases unsafe, one margin
# (0.0275) 2 (thirty-first stop, docs/failures.md).
ONE_MARGIN = frozenset({"elevator"})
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
    discrete: bool = True       # damage cases: exactly one of the degrees; jams: linear between them
    lift: tuple | None = None   # (V_lo, V_hi [m/s], psidot_lo, psidot_hi [rad/s]) of the normalised outputs: the
                                # points are interpolated in lift coordinates (LIFT_COORDINATES kinds,
                                # envelope.lift_coordinates); None: linear in the normalised outputs

    def forward(self, x: np.ndarray) -> np.ndarray:
        """x (m, 3) normalised (h, gamma, degree) -> (K + 1, m, 2), the interface of
        :meth:`envelope.estimator.Weights.forward`. A discrete table answers the nearest of its
        degrees (the estimator has refused any other), a jam's interpolates between its two."""
        x = np.atleast_2d(np.asarray(x, float))
        if self.discrete:
            d = np.argmin(np.abs(x[:, 2:3] - self.degree[None, :]), axis=1)
            degrees = [(d, np.ones(len(x)))]
        else:
            d0, d1, wd = _bracket(self.degree, x[:, 2])
            degrees = [(d0, 1 - wd), (d1, wd)]
        (i0, i1, wh), (j0, j1, wg) = (_bracket(ax, x[:, c]) for c, ax in ((0, self.h), (1, self.gamma)))
        corners = [(d, i, j, wd * w) for d, wd in degrees
                   for i, j, w in ((i0, j0, (1 - wh) * (1 - wg)), (i1, j0, wh * (1 - wg)), (i0, j1, (1 - wh) * wg),
                                   (i1, j1, wh * wg))]
        out = np.zeros((x.shape[0], self.y.shape[3], 2))
        area = np.full(x.shape[0], np.inf)
        for d, i, j, w in corners:
            yc = self.y[d, i, j]                                       # (m, K + 1, 2)
            points = yc[:, :-1] if self.lift is None else np.stack(to_lift(*self._points(yc[:, :-1])), -1)
            out[:, :-1] += w[:, None, None] * points
            area = np.where(w > 1e-12, np.minimum(area, yc[:, -1, 0]), area)
        if self.lift is not None:
            V, P = from_lift(out[:, :-1, 0], out[:, :-1, 1])
            v0, v1, p0, p1 = self.lift
            out[:, :-1, 0], out[:, :-1, 1] = 2 * (V - v0) / (v1 - v0) - 1, 2 * (P - p0) / (p1 - p0) - 1
        out[:, -1, 0] = area                                           # the smallest area around: an empty
        out[:, -1, 1] = 0.0                                            # neighbour empties the cell
        return out.transpose(1, 0, 2)

    def _points(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V [m/s], psidot [rad/s]) of normalised boundary points; an empty slice's (y 0) are the
        ranges' middle."""
        v0, v1, p0, p1 = self.lift
        return v0 + (y[..., 0] + 1) / 2 * (v1 - v0), p0 + (y[..., 1] + 1) / 2 * (p1 - p0)


def _bracket(axis: np.ndarray, v: np.ndarray):
    """Lower and upper grid index and weight of v on axis (clamped to its ends)."""
    if len(axis) == 1:
        z = np.zeros(len(v), int)
        return z, z, np.zeros(len(v))
    v = np.clip(v, axis[0], axis[-1])
    i = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, len(axis) - 2)
    return i, i + 1, (v - axis[i]) / (axis[i + 1] - axis[i])


def failure_degrees(b: store.Boundaries) -> list[float]:
    """Every failure degree of ``b`` (the unimpaired aircraft has none)."""
    return [round(float(d), 6) for d in b.failure_degree_deg if np.isfinite(d)]


def table(b: store.Boundaries, ih=None, ig=None, degrees=None) -> Estimator:
    """The slice-table estimator of the failures ``degrees`` of ``b`` (default: all but the
    unimpaired aircraft), on the altitudes ``ih`` and flight-path angles ``ig`` (indices; default: all)."""
    from envelope.train import failure_kind

    kind = failure_kind(b)
    ih = np.arange(len(b.h)) if ih is None else np.asarray(ih)
    ig = np.arange(len(b.gamma)) if ig is None else np.asarray(ig)
    degrees = sorted(failure_degrees(b) if degrees is None else degrees)
    if len(degrees) < (1 if kind == "damage" else 2):
        raise ValueError(f"a table of {kind} failures needs {'a failure' if kind == 'damage' else 'two degrees'} "
                         f"besides the unimpaired aircraft; have {degrees}")
    fi = np.array([int(np.flatnonzero(np.isclose(b.failure_degree_deg, d))[0]) for d in degrees])
    h, g = b.h[ih], b.gamma[ig]
    lo = np.array([b.h.min(), b.gamma.min(), min(degrees)])
    hi = np.array([b.h.max(), b.gamma.max(), max(degrees)])
    hi = np.where(hi > lo, hi, lo + 1.0)
    vr, pr = [float(b.V_axis[0]), float(b.V_axis[-1])], [float(b.psidot_axis[0]), float(b.psidot_axis[-1])]
    sel = np.ix_(fi, ih, ig)
    empty = (b.flags[sel] & 1).astype(bool)
    V, P = b.V[sel], b.psidot[sel]
    if kind in LIFT_COORDINATES:
        V, P = V.copy(), P.copy()
        for idx in zip(*np.nonzero(~empty)):
            V[idx], P[idx] = bands(V[idx], P[idx])
    yV = np.where(empty[..., None], 0.0, 2 * (V - vr[0]) / (vr[1] - vr[0]) - 1)
    yP = np.where(empty[..., None], 0.0, 2 * (P - pr[0]) / (pr[1] - pr[0]) - 1)
    A = np.where(empty, 0.0, b.area[sel] / (np.ptp(b.V_axis) * np.ptp(b.psidot_axis)))
    y = np.concatenate([np.stack([yV, yP], -1), np.stack([2 * A - 1, np.zeros_like(A)], -1)[..., None, :]], -2)
    norm = [2 * (a - lo[c]) / (hi[c] - lo[c]) - 1 for c, a in enumerate((h, g, np.array(degrees)))]
    meta = {"K": int(b.V.shape[-1]), "hidden": 0, "type": "slices", "aircraft": b.aircraft, "kind": kind,
            "input_lo": lo.tolist(), "input_hi": hi.tolist(), "V_range": vr, "psidot_range": pr,
            "h": h.tolist(), "gamma": g.tolist(), "train_degrees_deg": degrees, "held_out_degrees_deg": [],
            "db_sha256": b.sha256, "envelope": b.envelope, "control_reserve": b.control_reserve}
    return Estimator(SliceTable(*norm, y.astype(np.float32), kind == "damage",
                                (*vr, *pr) if kind in LIFT_COORDINATES else None), meta)


def held_out_pairs(b: store.Boundaries) -> list[tuple[Estimator, np.ndarray]]:
    """(table, the slices it did not see (n, 3) [h m, gamma rad, degree deg]) pairs: every other
    flight-path angle, and every other altitude, predicted from their neighbours."""
    degrees = np.array(failure_degrees(b))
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


def leave_one_degree_out(b: store.Boundaries, train: list[float]) -> list[tuple[Estimator, np.ndarray]]:
    """(table without degree d, every slice of d) for every interior degree d of ``train``: the
    jam table's calibration pairs. :func:`envelope.train.train` can afford four (a network each);
    a table is cheap, and four missed the left aileron's 16.25 deg, where the envelope changes fast
    (37 % false-safe left out; the four picked needed no margin at all)."""
    picks = train[1:-1]
    H, G = np.meshgrid(b.h, b.gamma, indexing="ij")
    return [(table(b, degrees=[x for x in train if x != d]),
             np.column_stack([H.ravel(), G.ravel(), np.full(H.size, d)])) for d in picks]


def held_out_metrics(b: store.Boundaries, margin: float) -> dict:
    """The held-out metrics (:func:`envelope.evaluate.evaluate_slices`) of the pairs of
    :func:`held_out_pairs`, plain and with ``margin``, over all of them and per failure."""
    from envelope.evaluate import evaluate_slices, summarise

    pairs = held_out_pairs(b)
    out = {"held_out": "every other flight-path angle and every other altitude, from tables without them "
                       "(twice the shipped spacing)"}
    per = {}
    for d in failure_degrees(b):
        per[f"{d:g}"] = {mode: summarise([evaluate_slices(e.conservative(m), b, X[np.isclose(X[:, 2], d)])
                                          for e, X in pairs])
                         for mode, m in (("plain", 0.0), ("conservative", margin))}
    out.update(summarise([v["plain"] for v in per.values()], [v["conservative"] for v in per.values()]))
    out["per_degree"] = per
    return out


def truth_problems(b: store.Boundaries, truth: store.Boundaries) -> list[str]:
    """Why the slices of ``truth`` cannot measure a table built on ``b`` (empty list: they can): the
    same aircraft, failure kind, envelope and control reserve, the same (h, gamma, V, psidot) grid and
    K, and none of the table's degrees."""
    from envelope.train import failure_kind

    problems = [f"it differs from the table's database in {d}" for d in store.grid_differences(b, truth)]
    if failure_kind(truth) != failure_kind(b):
        problems.append(f"the failure kind is {failure_kind(truth)!r} there and {failure_kind(b)!r} in the table's "
                        "database")
    shared = sorted(set(failure_degrees(truth)) & set(failure_degrees(b)))
    if shared:
        problems.append(f"it holds the table's own degrees {shared}: those are not held out")
    if not failure_degrees(truth):
        problems.append("it holds no failure degree")
    return problems


def margin_by_interval(degrees: list[float], need: dict[float, float]) -> list[float]:
    """The conservative margin of each interval between the sorted table ``degrees``: the largest
    ``need`` (calibration degree -> its margin, :func:`envelope.train.calibrate_margin`) of the
    degrees inside it, or where it holds none, the larger of the nearest calibrated intervals' on either
    side (a held-out degree lies in such an interval: its margin is never its own; where every interval
    holds a held-out or a calibration degree, the nearest are its neighbours). Where no interval is
    calibrated, every one takes the largest need of all."""
    inside = [[m for d, m in need.items() if lo < d < hi] for lo, hi in zip(degrees[:-1], degrees[1:])]
    own = [max(v) if v else None for v in inside]
    worst = max(need.values())
    out = []
    for k, m in enumerate(own):
        left = next((x for x in own[k - 1::-1] if x is not None), None) if k else None
        right = next((x for x in own[k + 1:] if x is not None), None)
        near = [x for x in (left, right) if x is not None]
        out.append(float(m if m is not None else (max(near) if near else worst)))
    return out


def build(b: store.Boundaries, bound: float = BOUND, hold_out=(), truth: store.Boundaries | None = None) -> Estimator:
    """The table of ``b`` with its conservative margin calibrated on slices it did not see
    (:func:`envelope.train.calibrate_margin`) and its held-out metrics in its metadata. Damage
    cases: all cases, held-out slices (:func:`held_out_pairs`). Jams: every degree but
    ``hold_out``, calibrated leave-one-degree-out, measured on the held-out degrees
    (:func:`envelope.evaluate.evaluate`, as a network is); or, with ``truth`` (a database of other
    degrees on the same grid, :func:`truth_problems`), every degree of ``b`` in the table: the table as
    shipped, at degrees between its own, its margin calibrated interval by interval on every other degree
    of ``truth`` (the first, the third, ...: :func:`margin_by_interval`; one margin for them all in the
    :data:`ONE_MARGIN` kinds) and measured on the others."""
    from envelope.evaluate import evaluate
    from envelope.train import calibrate_margin, failure_kind

    t0 = time.perf_counter()
    if truth is not None and hold_out:
        raise ValueError("give held-out degrees or a database of held-out degrees, not both")
    if truth is not None:
        problems = (["damage cases are not interpolated: their held-out metrics are of slices"]
                    if failure_kind(b) == "damage" else truth_problems(b, truth))
        if problems:
            raise ValueError(f"the held-out database cannot measure this table: {'; '.join(problems)}")
    if failure_kind(b) == "damage":
        if hold_out:
            raise ValueError("damage cases are not interpolated, so none is held out: their held-out metrics are "
                             "of slices (drop --hold-out)")
        margin = calibrate_margin(held_out_pairs(b), b, bound)
        est = table(b)
        est.meta.update(conservative_margin=margin, conservative_calibration=(
            f"held-out slices (every other gamma, every other h) below {bound:g} false-safe area"),
            held_out_metrics=held_out_metrics(b, margin))
    else:
        held = [d for d in failure_degrees(b) if any(np.isclose(d, x) for x in hold_out)]
        if len(held) != len(hold_out):
            raise ValueError(f"held-out degrees {list(hold_out)} are not all in the database "
                             f"({failure_degrees(b)})")
        train = [d for d in failure_degrees(b) if d not in held]
        est = table(b, degrees=train)
        if truth is None:
            margin = calibrate_margin(leave_one_degree_out(b, train), b, bound)
            est.meta.update(held_out_degrees_deg=held, conservative_margin=margin, conservative_calibration=(
                f"leave-one-degree-out tables below {bound:g} false-safe area"))
        else:
            # every other degree of truth calibrates the margin (the table as shipped, at degrees between its
            # own: leave-one-degree-out would measure it at twice its spacing), the others are measured
            calibration, held = failure_degrees(truth)[0::2], failure_degrees(truth)[1::2]
            if not held:
                raise ValueError("the held-out database holds one degree: it needs two at least, every other one "
                                 "calibrating the conservative margin and the others measured")
            H, G = np.meshgrid(truth.h, truth.gamma, indexing="ij")
            inputs = {d: (est, np.column_stack([H.ravel(), G.ravel(), np.full(H.size, d)])) for d in calibration}
            est.meta.update(held_out_degrees_deg=held, calibration_degrees_deg=calibration,
                            held_out_db_sha256=truth.sha256)
            if failure_kind(b) in ONE_MARGIN:       # one margin, its bound on the calibration degrees together
                est.meta.update(conservative_margin=calibrate_margin(list(inputs.values()), truth, bound),
                                conservative_calibration=(
                                    f"every other degree of the held-out database (calibration_degrees_deg) below "
                                    f"{bound:g} false-safe area"))
            else:
                need = {d: calibrate_margin([x], truth, bound) for d, x in inputs.items()}
                profile = margin_by_interval(train, need)
                est.meta.update(conservative_margin=max(profile),
                                conservative_margin_by_interval={"edges_deg": train, "margin": profile},
                                conservative_calibration=(
                                    f"each interval between the table's degrees: the margin that keeps its degree of "
                                    f"the held-out database (every other one, calibration_degrees_deg) below {bound:g} "
                                    "false-safe area, or the larger of the nearest calibrated intervals' where it "
                                    "holds none"))
        if held:
            est.meta["held_out_metrics"] = {k: v for k, v in evaluate(est, b if truth is None else truth, held).items()
                                            if k != "per_degree"}
    est.meta["build_time_s"] = time.perf_counter() - t0
    return est


def save(est: Estimator, path: Path) -> None:
    t = est.weights
    path.mkdir(parents=True, exist_ok=True)
    extra = {} if t.lift is None else {"lift": np.asarray(t.lift, float)}
    np.savez_compressed(path / FILE, h=t.h, gamma=t.gamma, degree=t.degree, y=t.y, discrete=t.discrete, **extra)
    (path / "meta.json").write_text(json.dumps(est.meta, indent=1, sort_keys=True))


def _replace(est: Estimator, out: Path) -> None:
    """Write ``est`` beside ``out`` and swap it in (an earlier estimator there is replaced whole)."""
    import shutil
    import tempfile

    from models.outputs import swap_in

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new.", dir=out.parent))
    try:
        save(est, tmp)
        swap_in(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def load(path: Path) -> SliceTable:
    try:
        with np.load(path / FILE) as z:
            if "speed_range" in z.files:
                raise ValueError("its speeds are scaled about each slice's mean, an interpolation this program no "
                                 "longer reads (lift coordinates replaced it)")
            lift = tuple(float(v) for v in z["lift"]) if "lift" in z.files else None
            return SliceTable(*(np.asarray(z[k], float) for k in ("h", "gamma", "degree", "y")), bool(z["discrete"]),
                              lift)
    except (OSError, KeyError, ValueError) as exc:
        raise EstimatorError(f"cannot load a slice table from {path}: {exc}; rebuild it with "
                             "`python -m envelope.slices`") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m envelope.slices", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mfe-db", required=True, type=Path, nargs="+",
                    help="the MFE database (python -m pipelines.database); several on the same grid make one table "
                         "of all their failures (store.merge_boundaries)")
    ap.add_argument("--out", required=True, type=Path, help="the estimator directory to write (a new one)")
    ap.add_argument("--envelope", choices=sorted(store.BOUNDARY_PREFIXES), default="reserved",
                    help="the plain MFE, or the one that keeps the database's control reserve (default)")
    ap.add_argument("--false-safe-bound", type=float, default=BOUND)
    ap.add_argument("--hold-out", default="", help="jams: comma-separated degrees left out of the table and measured "
                                                   "(as envelope.train's); damage cases: none")
    ap.add_argument("--held-out-db", type=Path, help="jams: a database of other degrees on the same grid (its own "
                    "config): every degree of --mfe-db goes in the table, every other one of these calibrates its "
                    "margin, and it is measured on the rest")
    args = ap.parse_args(argv)
    try:
        hold_out = tuple(float(x) for x in args.hold_out.split(",") if x.strip())
    except ValueError:
        ap.error(f"--hold-out must be comma-separated degrees, got {args.hold_out!r}")
    from envelope.promote import is_estimator_dir

    if args.out.exists() and not (args.out.is_dir() and is_estimator_dir(args.out)):
        print(f"error: {args.out} exists and is not an estimator directory (meta.json and weights.npz or "
              "slices.npz, nothing else): nothing there is deleted; choose another --out", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        for db in args.mfe_db:
            problems = store.check(db)
            if problems:
                raise ValueError(f"{db} is not a sound MFE database: {'; '.join(problems)}")
        b = store.merge_boundaries([store.read_boundaries(db, args.envelope) for db in args.mfe_db])
        truth = None
        if args.held_out_db is not None:
            problems = store.check(args.held_out_db)
            if problems:
                raise ValueError(f"{args.held_out_db} is not a sound MFE database: {'; '.join(problems)}")
            truth = store.read_boundaries(args.held_out_db, args.envelope)
        est = build(b, args.false_safe_bound, hold_out, truth)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    _replace(est, args.out)
    print(f"slice table of {est.kind} failures {est.meta['train_degrees_deg']} ({args.envelope} envelope) -> {args.out}")
    m = est.meta.get("held_out_metrics")
    if m is None:
        return 0
    print(f"held out ({est.meta['held_out_degrees_deg'] or 'slices'}): median_iou={m['median_iou']:.4f} min_iou={m['min_iou']:.4f} "
          f"false_safe_area={m['false_safe_area']:.4f} false_safe_area_conservative="
          f"{m['false_safe_area_conservative']:.4f} area_given_up_conservative={m['area_given_up_conservative']:.4f} "
          f"conservative_margin={est.meta['conservative_margin']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
