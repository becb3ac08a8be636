"""Train the neural envelope estimator on an MFE database (paper §II.B, Fig. 1).

    python -m envelope.train --mfe-db data/mfe.h5 --out data/estimator/
    python -m envelope.train --mfe-db data/mfe.h5 --out envelope/estimator_data/plain   # make estimator

K + 1 tanh MLPs (3 -> H -> H -> 2) packed along a leading network axis and trained together
with torch on the CPU (full batch, Adam with a cosine learning-rate decay, fixed seed, early
stopping on a validation split of the training degrees). Failure degrees listed in ``--hold-out`` never enter training; they
are what ``python -m envelope.evaluate`` measures. The conservative margin (slices shrunk
inward along the normals) is calibrated by leave-one-degree-out models so that the false-safe
area of a degree never trained on stays below ``--false-safe-bound``. Written: ``weights.npz`` (float32 arrays) + ``meta.json``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from envelope import store
from envelope.estimator import Estimator, Weights
from models.exit_codes import ExitCode

DEFAULT_HOLD_OUT = (2.5, 7.5, 12.5, 17.5, 22.5)
LOO_EPOCHS = 0.3      # leave-one-out calibration models get this fraction of the epoch budget


def failure_kind(b: store.Boundaries) -> str:
    """The one failure kind of a database's failures (``rudder-jam:10`` -> ``rudder``; NASA's
    ``damage:2`` -> ``damage``)."""
    kinds = {label.split("-jam:")[0] if "-jam:" in label else label.split(":")[0]
             for label in b.failure_label if label != "none"}
    if len(kinds) != 1:
        raise ValueError(f"an estimator learns one failure kind; the database holds {sorted(kinds) or 'none'}")
    return kinds.pop()


def dataset(b: store.Boundaries, degrees: list[float]):
    """Inputs (n, 3) [h m, gamma rad, degree deg], point targets (n, K, 2) [m/s, rad/s],
    mask (n,) non-empty, normalised area (n,)."""
    X, Y, M, A = [], [], [], []
    cell = np.ptp(b.V_axis) * np.ptp(b.psidot_axis)
    for d in degrees:
        fi = int(np.flatnonzero(np.isclose(b.failure_degree_deg, d))[0])
        for ih, ig in np.ndindex(len(b.h), len(b.gamma)):
            X.append([b.h[ih], b.gamma[ig], d])
            empty = bool(b.flags[fi, ih, ig] & 1)
            Y.append(np.zeros((b.V.shape[-1], 2)) if empty else np.stack([b.V[fi, ih, ig], b.psidot[fi, ih, ig]], -1))
            M.append(not empty)
            A.append(0.0 if empty else b.area[fi, ih, ig] / cell)
    return np.array(X), np.array(Y), np.array(M), np.array(A)


def train(b: store.Boundaries, hold_out=DEFAULT_HOLD_OUT, hidden: int = 32, seed: int = 0, max_epochs: int = 10000,
          patience: int = 1500, lr: float = 5e-3, val_fraction: float = 0.15, false_safe_bound: float = 0.005,
          progress: bool = True, calibrate: bool = True) -> Estimator:
    try:
        import torch
    except ImportError:
        raise ImportError("training the estimator needs torch: pip install 'mfeplan[train]' (planning does not)") \
            from None
    from tqdm import tqdm

    t0 = time.perf_counter()
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    degs = [round(float(d), 6) for d in b.failure_degree_deg if np.isfinite(d)]
    held = [d for d in degs if any(np.isclose(d, h) for h in hold_out)]
    train_deg = [d for d in degs if d not in held]
    if len(train_deg) < 2:
        raise ValueError(f"need at least two training degrees, have {train_deg}")
    X, Y, M, A = dataset(b, train_deg)
    K = Y.shape[1]
    lo = np.array([b.h.min(), b.gamma.min(), min(train_deg)])
    hi = np.array([b.h.max(), b.gamma.max(), max(train_deg)])
    hi = np.where(hi > lo, hi, lo + 1.0)
    vr = [float(b.V_axis[0]), float(b.V_axis[-1])]
    pr = [float(b.psidot_axis[0]), float(b.psidot_axis[-1])]
    xn = 2 * (X - lo) / (hi - lo) - 1
    yn = np.stack([2 * (Y[..., 0] - vr[0]) / (vr[1] - vr[0]) - 1, 2 * (Y[..., 1] - pr[0]) / (pr[1] - pr[0]) - 1], -1)
    yn = np.concatenate([yn.transpose(1, 0, 2), np.stack([2 * A - 1, np.zeros_like(A)], -1)[None]], 0)  # (K+1, n, 2)
    mask = np.concatenate([np.repeat(M[None], K, 0), np.ones((1, len(M)), bool)], 0)               # (K+1, n)
    val = np.zeros(len(X), bool)
    val[rng.choice(len(X), max(1, int(val_fraction * len(X))), replace=False)] = True

    n_net = K + 1
    tx = torch.tensor(xn, dtype=torch.float32)
    ty = torch.tensor(yn, dtype=torch.float32)
    tm = torch.tensor(mask, dtype=torch.float32)
    tv = torch.tensor(val)

    def init(*shape, fan_in):
        return torch.nn.Parameter(torch.randn(*shape) / np.sqrt(fan_in))

    params = [init(n_net, 3, hidden, fan_in=3), torch.nn.Parameter(torch.zeros(n_net, hidden)),
              init(n_net, hidden, hidden, fan_in=hidden), torch.nn.Parameter(torch.zeros(n_net, hidden)),
              init(n_net, hidden, 2, fan_in=hidden), torch.nn.Parameter(torch.zeros(n_net, 2))]

    def forward(x):
        W1, b1, W2, b2, W3, b3 = params
        a = torch.tanh(torch.einsum("mi,nih->nmh", x, W1) + b1[:, None])
        a = torch.tanh(torch.einsum("nmh,nhk->nmk", a, W2) + b2[:, None])
        return torch.einsum("nmh,nho->nmo", a, W3) + b3[:, None]

    def loss_on(sel):
        err = ((forward(tx) - ty) ** 2).sum(-1) * tm                       # (K+1, n)
        w = tm[:, sel]
        return (err[:, sel].sum(1) / w.sum(1).clamp(min=1)).sum()

    opt = torch.optim.Adam(params, lr=lr)
    # cosine decay over the epoch budget: for a fixed budget it ends lower than a plateau schedule
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max_epochs, eta_min=lr * 1e-3)
    best, best_state, best_epoch = np.inf, None, 0
    bar = tqdm(range(max_epochs), desc="training", unit="epoch", disable=not progress, file=sys.stderr, mininterval=0.5)
    for epoch in bar:
        opt.zero_grad()
        loss = loss_on(~tv)
        loss.backward()
        opt.step()
        sched.step()
        if epoch % 10 == 0:
            with torch.no_grad():
                v = float(loss_on(tv))
            if v < best:
                best, best_epoch = v, epoch
                best_state = [p.detach().clone() for p in params]
            if epoch - best_epoch > patience:
                break
            bar.set_postfix(train=f"{float(loss.detach()):.2e}", val=f"{v:.2e}")
    bar.close()
    with torch.no_grad():
        for p, q in zip(params, best_state):
            p.copy_(q)
        train_loss = float(loss_on(~tv))
    w = Weights(*(p.numpy().astype(np.float32) for p in best_state))
    meta = {"K": K, "hidden": hidden, "aircraft": b.aircraft, "kind": failure_kind(b), "input_lo": lo.tolist(), "input_hi": hi.tolist(),
            "V_range": vr, "psidot_range": pr, "h": b.h.tolist(), "gamma": b.gamma.tolist(),
            "train_degrees_deg": train_deg, "held_out_degrees_deg": held, "db_sha256": b.sha256,
            "envelope": b.envelope, "control_reserve": b.control_reserve,
            "seed": seed, "epochs": int(epoch + 1), "best_epoch": int(best_epoch), "val_loss": float(best),
            "train_loss": train_loss,
            "config": {"hidden": hidden, "lr": lr, "patience": patience, "max_epochs": max_epochs,
                       "val_fraction": val_fraction, "false_safe_bound": false_safe_bound}}
    est = Estimator(w, meta)
    if calibrate:
        # conservative margin by leave-one-degree-out: each interior training degree predicted
        # by a model that never saw it (a gap twice the held-out one: a pessimistic calibration)
        pairs = [(est, X[val])]
        interior = train_deg[1:-1]
        loo = [interior[i] for i in np.unique(np.linspace(0, len(interior) - 1, min(4, len(interior))).round().astype(int))] \
            if interior else []
        for d in loo:
            sub = train(b, tuple(hold_out) + (d,), hidden, seed, max(1000, int(LOO_EPOCHS * max_epochs)), patience, lr,
                        val_fraction, false_safe_bound, progress=False, calibrate=False)
            Xd, _, _, _ = dataset(b, [d])
            pairs.append((sub, Xd))
        raw = calibrate_margin(pairs, b, false_safe_bound)
        # interpolation error grows with the squared distance to the nearest training degree:
        # scale the leave-one-out margin by (held-out distance / left-out distance)^2
        def nearest(d, pool):
            return min(abs(d - x) for x in pool if abs(d - x) > 1e-9)
        scale = 1.0
        if loo and held:
            dh = float(np.median([nearest(d, train_deg) for d in held]))
            dl = float(np.median([nearest(d, [x for x in train_deg if x != d]) for d in loo]))
            scale = min(1.0, (dh / dl) ** 2)
        meta["conservative_margin_loo"] = raw
        meta["conservative_margin"] = raw * scale
        meta["conservative_calibration"] = ("leave-one-degree-out over " + ", ".join(f"{d:g}" for d in loo)
                                            + f", scaled by {scale:g} = (held-out / left-out distance to training)^2")
    meta["training_time_s"] = time.perf_counter() - t0
    return Estimator(w, meta)


def false_safe(est: Estimator, b: store.Boundaries, X: np.ndarray) -> float:
    """Area of the estimate outside the truth over the estimate's area, on slices X (n, 3)."""
    from envelope.evaluate import slice_metrics, slice_pairs

    m = [slice_metrics(t, e) for t, e in slice_pairs(est, b, X)]
    area = sum(s["est_area"] for s in m)
    return sum(s["outside"] for s in m) / area if area else 0.0


def calibrate_margin(models: list[tuple[Estimator, np.ndarray]], b: store.Boundaries, bound: float) -> float:
    """Smallest inward margin (normalised) whose false-safe area is below ``bound`` for every
    (estimator, slices it never saw) pair."""
    for m in np.arange(0.0, 0.2001, 0.0025):
        if all(false_safe(e.conservative(m), b, X) <= bound for e, X in models):
            return float(m)
    return 0.2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m envelope.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mfe-db", "--db", dest="db", required=True, type=Path,
                    help="the MFE database (HDF5, python -m pipelines.database); --db is the old name")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--hold-out", default=",".join(f"{d:g}" for d in DEFAULT_HOLD_OUT),
                    help="comma-separated failure degrees kept out of training (default %(default)s)")
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-epochs", type=int, default=10000)
    ap.add_argument("--patience", type=int, default=1500,
                    help="stop when the validation loss has not improved for this many epochs (default %(default)s)")
    ap.add_argument("--false-safe-bound", type=float, default=0.005)
    ap.add_argument("--envelope", choices=sorted(store.BOUNDARY_PREFIXES), default="plain",
                    help="learn the plain MFE or the reserved one (control reserve kept; default %(default)s)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from models.outputs import OutputError, check_output_file

    try:
        hold = [float(x) for x in args.hold_out.split(",")] if args.hold_out else []
    except ValueError:
        ap.error(f"--hold-out must be comma-separated degrees, got {args.hold_out!r}")
    if args.hidden < 1 or args.max_epochs < 1 or args.patience < 1 or not 0 <= args.false_safe_bound < 1:
        ap.error("--hidden, --max-epochs and --patience must be >= 1, --false-safe-bound in [0, 1)")
    try:
        problems = store.check(args.db)
        if problems:
            raise ValueError(f"{args.db}: {problems[0]}")
        check_output_file(args.out / "weights.npz")          # writable, before the training
    except (ValueError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        est = train(store.read_boundaries(args.db, args.envelope), hold, args.hidden, args.seed, args.max_epochs,
                    patience=args.patience, false_safe_bound=args.false_safe_bound, progress=not args.no_progress)
    except KeyboardInterrupt:
        print("\ninterrupted: nothing was written", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    est.save(args.out)
    m = est.meta
    print(f"trained {m['K'] + 1} networks on degrees {m['train_degrees_deg']} (held out {m['held_out_degrees_deg']}) "
          f"in {m['training_time_s']:.1f} s, {m['epochs']} epochs, val loss {m['val_loss']:.2e}, "
          f"conservative margin {m['conservative_margin']:.3f} -> {args.out}")
    return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
