"""Build the manoeuvring-flight-envelope database (paper §II.B): ``make database``.

    python -m pipelines.database --config configs/database.toml --out data/mfe.h5
    python -m pipelines.database --config C --out F --resume          # after an interruption
    python -m pipelines.database --config C --out F --scheduler tcp://host:8786   # Dask cluster
    python -m pipelines.database --config C --out F --dry-run
    python -m pipelines.database --check F

Work is split into slabs (one failure, one altitude: the gamma x psidot x V grid), run in a
local process pool (one per core) or on a Dask distributed cluster. Each finished slab is
saved at once (atomically) beside the output, in ``F.parts/``; an interrupted build (Ctrl-C,
SIGTERM: stops after the slab in progress; SIGKILL) resumed with ``--resume`` recomputes
nothing that was finished. The HDF5 file
is written to a temporary name and renamed only when complete, so it is never left half-written.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import h5py
import numpy as np

from envelope import store
from envelope.sweep import SlabTask, run_slab
from models.exit_codes import ExitCode
from models.outputs import signals_held
from pipelines.config import ConfigError, DatabaseConfig

RATE_PER_CORE = 3000.0     # trims per second per core, grid + boundary refinement (measured, docs/database.md)


def tasks(cfg: DatabaseConfig, threads: int = 1) -> list[SlabTask]:
    """Slabs in (failure, h) order: index i = failure * n_h + h."""
    return [SlabTask(f, h, tuple(cfg.gamma), tuple(cfg.psidot), cfg.V_mps, cfg.K, cfg.refine_steps, cfg.jit, threads,
                     cfg.control_reserve, cfg.aircraft, cfg.retry_limits, cfg.mirror_seeds)
            for f in cfg.failures for h in cfg.h_m]


def _part_path(parts: Path, i: int) -> Path:
    return parts / f"slab-{i:05d}.npz"


def _save_part(parts: Path, i: int, out: dict) -> None:
    tmp = parts / f".slab-{i:05d}.{os.getpid()}.tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, _part_path(parts, i))


def _load_part(parts: Path, i: int) -> dict | None:
    p = _part_path(parts, i)
    if not p.is_file():
        return None
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except Exception:  # a damaged part is recomputed, never trusted
        p.unlink(missing_ok=True)
        return None


def _config_digest(cfg: DatabaseConfig) -> str:
    return hashlib.sha256(cfg.to_json().encode()).hexdigest()


def _prepare_parts(out: Path, cfg: DatabaseConfig, resume: bool) -> Path:
    parts = out.with_name(out.name + ".parts")
    stamp = parts / "config.json"
    if parts.exists():
        if not resume:
            raise ConfigError(f"{parts} holds the slabs of an unfinished build; rerun with --resume to finish "
                              f"it, or delete {parts} to start over")
        old = json.loads(stamp.read_text()).get("digest") if stamp.is_file() else None
        if old != _config_digest(cfg):
            raise ConfigError(f"{parts} was built from another configuration; delete it or resume with the "
                              "same --config")
    parts.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps({"digest": _config_digest(cfg), "config": json.loads(cfg.to_json())}))
    return parts


def up_to_date(out: Path, cfg: DatabaseConfig) -> bool:
    """``out`` exists, passes ``store.check`` and was built from ``cfg`` (no unfinished parts)."""
    if not out.is_file() or out.with_name(out.name + ".parts").exists() or store.check(out):
        return False
    with h5py.File(out, "r") as f:
        return json.loads(f.attrs["config"]) == json.loads(cfg.to_json())


class _Terminated(Exception):
    """SIGTERM: stop at the next slab boundary, with every finished slab saved."""


def build(cfg: DatabaseConfig, out: Path, resume: bool = False, scheduler: str | None = None,
          workers: int | None = None, progress: bool = True) -> dict:
    """Run every slab not yet saved, then write the HDF5 file. Returns a summary dict."""
    from tqdm import tqdm

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if resume and up_to_date(out, cfg):
        print(f"{out} is complete and was built from this configuration: nothing to do", file=sys.stderr)
        with h5py.File(out, "r") as f:
            return {"trims": int(f.attrs["trims"]), "in_mfe": int(f.attrs["in_mfe_count"]),
                    "slabs": len(tasks(cfg)), "refine_trims": int(f.attrs["refine_trims"]),
                    "size_mb": out.stat().st_size / 1e6, "seconds": 0.0}
    parts = _prepare_parts(out, cfg, resume)
    todo_tasks = tasks(cfg)
    done = {i for i in range(len(todo_tasks)) if _part_path(parts, i).is_file()}
    todo = [i for i in range(len(todo_tasks)) if i not in done]
    t0 = time.perf_counter()
    bar = tqdm(total=cfg.n_trims, unit="trim", unit_scale=True, disable=not progress, smoothing=0.1,
               desc="trims", file=sys.stderr)
    bar.update(sum(todo_tasks[i].n_trims for i in done))
    stop = threading.Event()           # set by SIGTERM; the runners stop between slabs
    old = signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    try:
        if todo:
            if scheduler:
                _run_dask(scheduler, todo_tasks, todo, parts, bar, stop)
            else:
                _run_local(todo_tasks, todo, parts, bar, workers or os.cpu_count() or 1, stop)
    except (KeyboardInterrupt, _Terminated):
        bar.close()
        n = sum(_part_path(parts, i).is_file() for i in range(len(todo_tasks)))
        raise KeyboardInterrupt(f"interrupted: {n} of {len(todo_tasks)} slabs are saved in {parts}; "
                                f"finish with --resume") from None
    finally:
        signal.signal(signal.SIGTERM, old)
    bar.close()
    results = []
    for i in range(len(todo_tasks)):
        r = _load_part(parts, i)
        if r is None:  # damaged part: recompute here
            r = run_slab(todo_tasks[i])
            _save_part(parts, i, r)
        results.append(r)
    with signals_held():      # the final file: written whole and renamed, then the parts go
        summary = store.write(out, cfg, results)
        shutil.rmtree(parts, ignore_errors=True)
    summary["seconds"] = time.perf_counter() - t0
    return summary


def _run_local(all_tasks, todo, parts, bar, workers: int, stop: threading.Event) -> None:
    if workers <= 1:
        for i in todo:
            _save_part(parts, i, run_slab(all_tasks[i]))
            bar.update(all_tasks[i].n_trims)
            if stop.is_set():
                raise _Terminated()
        return
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    try:
        futures = {ex.submit(run_slab, all_tasks[i]): i for i in todo}
        procs = list((ex._processes or {}).values())      # the pool's workers, to stop them on interruption
        for fut in as_completed(futures):
            i = futures[fut]
            _save_part(parts, i, fut.result())
            bar.update(all_tasks[i].n_trims)
            if stop.is_set():
                raise _Terminated()
    except BrokenProcessPool:
        if stop.is_set():
            raise _Terminated() from None
        raise
    except BaseException:
        procs = list((getattr(ex, "_processes", None) or {}).values()) or locals().get("procs", [])
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(timeout=5)
        # the pool's manager thread closes its wake-up pipe as it notices the dead workers; exiting
        # before it has (Python 3.11's exit hook then writes to that pipe) printed "OSError: Bad file
        # descriptor" after the interruption message, in one CI run under load
        manager = getattr(ex, "_executor_manager_thread", None)
        if manager is not None:
            manager.join(timeout=10)
        raise
    ex.shutdown()


def _worker_init() -> None:
    """In each pool worker: Ctrl-C is the parent's to handle (it stops the pool), and the worker
    dies with its parent even when the parent is killed (-9), leaving no orphan."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):           # not Linux: interruption still works, kill -9 may orphan
        pass
    if os.getppid() == 1:                        # the parent died before prctl took effect
        os._exit(1)


def _run_dask(address: str, all_tasks, todo, parts, bar, stop: threading.Event) -> None:
    from distributed import Client, as_completed as dask_completed

    with Client(address) as client:
        futures = {client.submit(run_slab, all_tasks[i], pure=False, key=f"slab-{i}-{os.getpid()}"): i for i in todo}
        try:
            for fut in dask_completed(list(futures)):
                i = futures[fut]
                _save_part(parts, i, fut.result())
                bar.update(all_tasks[i].n_trims)
                if stop.is_set():
                    raise _Terminated()
        except BaseException:
            client.cancel(list(futures))
            raise


def report(path: Path) -> dict:
    """Physics sanity of a database (paper Figs. 1 and 3): containment of the 10 deg jam MFE
    in the unimpaired one, area against jam angle at 10 000 ft and gamma = -5 deg, and the
    level-flight (gamma = 0, psidot = 0) speed range in the MFE at sea level and 6000 m; the
    slices suspected of false holes (:meth:`envelope.store.Boundaries.suspect_holes`), plain and
    reserved; and each failure's mirror asymmetry (:func:`mirror_asymmetry`)."""
    import h5py

    b = store.read_boundaries(path)
    out: dict = {}
    with h5py.File(path, "r") as f:
        member = f["in_mfe"][()] == 1
    ig0 = int(np.argmin(np.abs(b.gamma)))
    ip0 = int(np.argmin(np.abs(b.psidot_axis)))
    if "none" in b.failure_label and "rudder-jam:10" in b.failure_label:
        jam, free = member[b.index("rudder-jam:10")], member[b.index("none")]
        out["jam10_points_in_unimpaired_fraction"] = float((jam & free).sum() / max(jam.sum(), 1))
        out["jam10_points_in_unimpaired_by_h"] = {f"{h:g}": float((jam[i] & free[i]).sum() / max(jam[i].sum(), 1))
                                                  for i, h in enumerate(b.h)}
    ih = int(np.argmin(np.abs(b.h - 3048.0)))
    ig = int(np.argmin(np.abs(b.gamma - np.deg2rad(-5))))
    out["area_at_10000ft_gamma_m5"] = {lb: float(b.area[i, ih, ig]) for i, lb in enumerate(b.failure_label)}
    speeds = {}
    for lb in ("none", "rudder-jam:10"):
        if lb not in b.failure_label:
            continue
        for h in (0.0, 6000.0):
            i = int(np.argmin(np.abs(b.h - h)))
            row = member[b.index(lb), i, ig0, ip0]
            V = b.V_axis[row]
            speeds[f"{lb}@{b.h[i]:g}m"] = [float(V.min()), float(V.max())] if V.size else None
    out["level_flight_V_range_mps"] = speeds
    # a broken continuation leaves a slice far smaller than its gamma neighbours (false holes)
    out["suspect_holes"] = {env: store.read_boundaries(path, env).suspect_holes()
                            for env in store.BOUNDARY_PREFIXES}
    out["mirror_asymmetry_fraction"] = mirror_asymmetry(member, b.psidot_axis, b.failure_label)
    return out


def mirror_asymmetry(member: np.ndarray, psidot: np.ndarray, labels) -> dict[str, float]:
    """Per failure, the fraction of MFE points (V, psidot) whose mirror image (V, -psidot) is on the
    grid but not in the MFE. A left-right symmetric failure (the unimpaired aircraft, the elevator jammed)
    must come out near 0 (the GTM is not exactly symmetric: a few per cent where a surface is near its
    limit); a large one means trims the grid continuation missed on one side (docs/trim.md). A jam of
    the rudder or the ailerons is asymmetric by nature. ``member`` (failure, h, gamma, psidot, V)."""
    from envelope.trim import mirror_rows

    rows = mirror_rows(psidot)
    has = rows >= 0
    own, image = member[:, :, :, has], member[:, :, :, rows[has]]
    n, lone = own.sum(axis=(1, 2, 3, 4)), (own & ~image).sum(axis=(1, 2, 3, 4))
    return {str(lb): float(lone[i] / n[i]) if n[i] else 0.0 for i, lb in enumerate(labels)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.database", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="TOML grid (configs/database.toml)")
    ap.add_argument("--out", help="HDF5 file to write")
    ap.add_argument("--resume", action="store_true", help="finish an interrupted build")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler to run the slabs on")
    ap.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    ap.add_argument("--dry-run", action="store_true", help="print the number of trims and an estimated time")
    ap.add_argument("--check", metavar="FILE", help="verify a database's integrity and completeness")
    ap.add_argument("--report", metavar="FILE", help="print the physics sanity figures of a database (JSON)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        ap.error("--workers must be >= 1")
    if args.report is not None or args.check is not None:
        path = Path(args.report if args.report is not None else args.check)
        try:
            problems = store.check(path)
        except Exception as exc:               # a damaged chunk surfaces here as h5py/zlib errors
            problems = [f"{path} cannot be read: {type(exc).__name__}: {exc}"]
        if problems:
            for p in problems:
                print(f"error: {p}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        if args.report is not None:
            print(json.dumps(report(path), indent=1))
        else:
            print(f"ok: {path} is complete and consistent")
        return ExitCode.OK
    if not args.config:
        ap.error("--config is required (or --check FILE)")
    try:
        cfg = DatabaseConfig.load(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    n_cores = args.workers or os.cpu_count() or 1
    if args.dry_run:
        for f in cfg.failures:
            print(f"{f}: {cfg.n_trims // len(cfg.failures)} trims in {len(cfg.h_m)} slabs")
        est = cfg.n_trims / (RATE_PER_CORE * n_cores) + 10.0
        print(f"trims={cfg.n_trims} estimated_s={est:.0f}")
        return 0
    if not args.out:
        ap.error("--out is required")
    from models.aircraft import AircraftDataError
    from models.aircraft import load as load_aircraft
    from models.outputs import OutputError, check_output_file

    try:
        out = check_output_file(Path(args.out))         # before any work
        load_aircraft(cfg.aircraft)                      # its data found and verified (the GTM's NASA tables)
        s = build(cfg, out, args.resume, args.scheduler, args.workers, not args.no_progress)
    except (ConfigError, AircraftDataError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt as exc:
        msg = str(exc) if str(exc).startswith("interrupted") else "interrupted before any slab was saved; rerun " \
            "with --resume"
        print(f"\n{msg}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    print(f"refine_trims={s['refine_trims']} slabs={s['slabs']} size_mb={s['size_mb']:.1f}")
    print(f"trims={s['trims']} in_mfe={s['in_mfe']} seconds={s['seconds']:.1f} file={args.out}")
    return 0


if __name__ == "__main__":
    code = main()
    if code == ExitCode.INTERRUPTED:
        # every finished slab is saved; exit now. A worker terminated while it was sending its result
        # leaves the pool's manager thread blocked reading the half-sent message, and the interpreter's
        # exit joins that thread forever: seen once in CI under load (tests/test_reliability.py's
        # two-worker interruption, the message printed and the process never exiting)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(code))
    raise SystemExit(code)
