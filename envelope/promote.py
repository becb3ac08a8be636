"""Promote a trained estimator to a shipped one: the explicit step after ``make estimator``.

    python -m envelope.promote data/estimators/reserved --as reserved

``make estimator`` trains and evaluates into ``data/estimators/<name>/`` (the held-out metrics
printed by ``python -m envelope.evaluate``) and changes nothing shipped. This command checks the
new directory (it loads: its weights and metadata agree, see
:meth:`envelope.estimator.Estimator.load`), prints what it learned beside the estimator it
replaces, and only then swaps it in as
``envelope/estimator_data/<name>/`` (a new directory, or the shipped one of that name: the
previous version stays in git). A directory that does not load is refused and nothing shipped
changes. Exit codes as every command (:mod:`models.exit_codes`).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from models.exit_codes import ExitCode

LAYOUTS = (("weights.npz", "meta.json"), ("slices.npz", "meta.json"))   # an estimator directory: networks,
                                                                         # or a slice table (envelope.slices)


def _layout(path: Path) -> tuple[str, ...] | None:
    """The files of the estimator directory ``path``, None if it is not one."""
    return next((lay for lay in LAYOUTS if all((path / f).is_file() for f in lay)), None)


def is_estimator_dir(path: Path) -> bool:
    """Empty, or holding exactly one estimator's files and nothing else: the only directories a
    command of this project replaces (a lone meta.json may be the user's own, and is kept)."""
    names = {p.name for p in path.iterdir()}
    return not names or any(names == set(lay) for lay in LAYOUTS)


def _described(path: Path) -> str:
    m = json.loads((path / "meta.json").read_text(encoding="utf-8"))
    what = (f"{m.get('aircraft', 'gtm')} {m.get('kind', 'rudder')} failures, control reserve "
            f"{float(m.get('control_reserve', 0.0)):g}, conservative margin {float(m.get('conservative_margin', 0.0)):.4f}")
    if m.get("type") == "slices":
        h = m.get("held_out_metrics", {})
        return (f"{what}, a slice table of cases {m.get('train_degrees_deg')}; held-out slices: median IoU "
                f"{float(h.get('median_iou', 'nan')):.4f}, false-safe {float(h.get('false_safe_area', 'nan')):.4f}")
    return (f"{what}, validation loss {float(m.get('val_loss', 'nan')):.3g}, held out {m.get('held_out_degrees_deg')} "
            "deg (their metrics: python -m envelope.evaluate)")


def promote(source: Path, name: str, root: Path) -> Path:
    """Check ``source`` and swap it in as ``root/name`` (module docstring); the new path."""
    from envelope.estimator import Estimator, EstimatorError
    from models.outputs import swap_in

    source = Path(source)
    if not name or "/" in name or name.startswith("."):
        raise EstimatorError(f"--as {name!r}: give a plain directory name such as 'reserved'")
    files = _layout(source)
    if files is None:
        raise EstimatorError(f"{source} is not an estimator directory (it needs meta.json and weights.npz, or "
                             "slices.npz): train one with `make estimator` or `python -m envelope.train`")
    Estimator.load(source)                        # refuses weights and metadata that disagree
    target = root / name
    if target.resolve() == source.resolve():
        raise EstimatorError(f"{source} is already the shipped estimator {name!r}")
    if target.exists() and (not target.is_dir() or not is_estimator_dir(target)):
        # only an estimator directory (meta.json and weights.npz or slices.npz, nothing else) is ever replaced
        raise EstimatorError(f"{target} exists and is not an estimator directory (it holds more than meta.json "
                             "and weights.npz or slices.npz): nothing there is deleted; choose another --as name")
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.new.", dir=root))
    try:
        for f in files:
            shutil.copy2(source / f, tmp / f)
        Estimator.load(tmp)                       # the copy, as it will be shipped
        swap_in(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


def main(argv: list[str] | None = None) -> int:
    from envelope.estimator import EstimatorError, default_path

    ap = argparse.ArgumentParser(prog="python -m envelope.promote", description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="a trained estimator directory (weights.npz, meta.json)")
    ap.add_argument("--as", dest="name", required=True, help="the shipped name: plain, reserved, aileron-reserved, "
                    "f16-plain, or a new one")
    ap.add_argument("--root", type=Path, default=default_path().parent, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    try:
        before = _described(args.root / args.name) if (args.root / args.name / "meta.json").is_file() else None
        target = promote(args.source, args.name, args.root)
    except (EstimatorError, OSError, ValueError) as exc:
        print(f"error: {exc}; nothing shipped was changed", file=sys.stderr)
        return ExitCode.BAD_INPUT
    print(f"promoted {args.source} -> {target}\n  now:    {_described(target)}"
          + (f"\n  before: {before}" if before else "\n  (a new shipped estimator)"))
    return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
