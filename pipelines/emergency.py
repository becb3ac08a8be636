"""The main job: from a failure to a flyable, verified emergency plan (``make plan``).

    python -m pipelines.emergency --scenario scenarios/paper.toml --out out/paper [--one-piece]

Stages (each timed and printed): envelope estimate (the shipped estimator, conservative
mode by default: the planner keeps to the envelope shrunk by the margin calibrated for
failure degrees never trained on), plan (piecewise real-time by default), re-trim of every
manoeuvre, dense verification, flight in the nonlinear 6-DoF GTM with the failure under an
LQR tracking controller (``planner.simulate``), and the verdict *of that simulation*.

Writes ``OUT/``: trajectory.h5 (planned, re-trimmed and flown histories, with units),
trajectory.csv, summary.json, the figures and report.html, in the frame of
:mod:`planner.frame` (x north, y east). OUT must be new, empty or an earlier output of ours
(checked before any work; nothing else is ever deleted); it is written under a temporary name
and swapped in when complete: a failed or interrupted run leaves the old output as it was.
Exit codes (:mod:`models.exit_codes`): 0 flyable; 1 bad input (scenario, estimator, output
directory, NASA's database); 2 no safe trajectory; 3 planned but the simulation's verdict is
not "flyable"; 130 interrupted.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from models.exit_codes import ExitCode
from planner.frame import DESCRIPTION as FRAME


def _stage(name: str, t0: float, stages: dict) -> None:
    stages[name] = time.perf_counter() - t0
    print(f"  {name:<12}{stages[name]:8.3f} s", flush=True)


def write_h5(path: Path, hist, flight) -> None:
    import h5py

    units = {"t": "s", "x": "m", "y": "m", "h": "m", "psi": "rad", "V": "m s-1", "gamma": "rad", "psidot": "rad s-1",
             "alpha": "rad", "beta": "rad", "phi": "rad", "theta": "rad", "u": "m s-1", "v": "m s-1", "w": "m s-1",
             "p": "rad s-1", "q": "rad s-1", "r": "rad s-1", "phi_dot": "rad s-1", "theta_dot": "rad s-1",
             "psi_dot": "rad s-1", "throttle": "1", "elevator": "rad", "aileron": "rad", "rudder": "rad",
             "status": "1", "in_mfe": "1"}
    from planner.frame import DESCRIPTION

    with h5py.File(path, "w") as f:
        f.attrs["frame"] = DESCRIPTION
        g = f.create_group("planned")
        g.attrs["description"] = "planned manoeuvres at the nodes, re-trimmed for the impaired aircraft"
        g.attrs["frame"] = DESCRIPTION
        for k, u in units.items():
            ds = g.create_dataset(k, data=np.asarray(getattr(hist, k), float if k not in ("status", "in_mfe") else int))
            ds.attrs["units"] = u
        fl = f.create_group("flown")
        fl.attrs["description"] = "6-DoF simulation of the plan"
        fl.attrs["frame"] = DESCRIPTION
        for k, u in (("t", "s"), ("x", "m"), ("y", "m"), ("h", "m"), ("V", "m s-1"), ("alpha", "rad"),
                     ("beta", "rad"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad"), ("tracking_error", "m")):
            fl.create_dataset(k, data=getattr(flight, k)).attrs["units"] = u
        for grp in (g, fl):
            grp["x"].attrs["axis"], grp["y"].attrs["axis"] = "north", "east"
        c = fl.create_dataset("controls", data=flight.controls)
        c.attrs.update(units="rad, rad, rad, 1", columns="elevator aileron rudder throttle")


def flown_figure(hist, flight, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    axes[0, 0].plot(hist.y / 1e3, hist.x / 1e3, "r-", label="planned")
    axes[0, 0].plot(flight.y / 1e3, flight.x / 1e3, "b--", label="flown")
    axes[0, 0].set(xlabel="east [km]", ylabel="north [km]", aspect="equal")
    axes[0, 0].legend()
    axes[0, 1].plot(hist.t, hist.h, "r-", flight.t, flight.h, "b--")
    axes[0, 1].set(xlabel="t [s]", ylabel="h [m]")
    axes[1, 0].plot(flight.t, flight.tracking_error)
    axes[1, 0].set(xlabel="t [s]", ylabel="tracking error [m]", yscale="log")
    axes[1, 1].plot(hist.t, np.rad2deg(hist.alpha), "r-", flight.t, np.rad2deg(flight.alpha), "b--")
    axes[1, 1].plot(hist.t, np.rad2deg(hist.phi), "m-", flight.t, np.rad2deg(flight.phi), "c--")
    axes[1, 1].set(xlabel="t [s]", ylabel="α (red/blue), φ (magenta/cyan) [deg]")
    path = out / "flown_vs_planned.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_outputs(tmp: Path, sc, res, s: dict, flight) -> None:
    import pandas as pd

    from planner import figures
    from pipelines.report import write_report

    pd.DataFrame(res.histories.table()).to_csv(tmp / "trajectory.csv", index=False)
    write_h5(tmp / "trajectory.h5", res.histories, flight)
    P = {"planned": np.column_stack([res.histories.x, res.histories.y, res.histories.h]),
         "flown": np.column_stack([flight.x, flight.y, flight.h])}
    figures.trajectory_3d(sc.terrain, P, sc.runway, tmp)
    figures.contour_map(sc.terrain, P, sc.runway, sc.clearance, tmp)
    figures.time_histories(res.histories, tmp)
    figures.trim_points(res.envelope, res.histories, tmp)
    if res.segments:
        figures.segment_times(res.segments, tmp)
    flown_figure(res.histories, flight, tmp)
    write_report(tmp / "report.html", sc, s, res.histories, flight, res.envelope)
    (tmp / "summary.json").write_text(json.dumps(s, indent=1, default=float))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.emergency", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--out", type=Path, help="output directory (default out/<scenario name>); a new or empty "
                    "directory, or an earlier output of this program")
    ap.add_argument("--one-piece", action="store_true", help="the reference optimum instead of the real-time plan")
    ap.add_argument("--estimator", help="estimator directory (default: the shipped one)")
    ap.add_argument("--plain-envelope", action="store_true", help="plan in the estimated envelope without the "
                    "conservative margin")
    args = ap.parse_args(argv)
    from models.outputs import sigterm_as_interrupt

    try:
        with sigterm_as_interrupt():
            return _run(args)
    except KeyboardInterrupt:
        print("\ninterrupted: nothing was written (an earlier output, if any, is unchanged)", file=sys.stderr)
        return ExitCode.INTERRUPTED


def _run(args) -> int:
    from envelope.estimator import Estimator, EstimatorError
    from envelope.trim import Trimmer
    from models.gtm.aerodb import AeroDatabaseError
    from models.gtm.tables import AeroTables
    from models.outputs import OutputError, check_output_dir, publish_dir
    from planner.plan import check_scenario, run
    from planner.retrim import retrim
    from planner.scenario import Scenario, ScenarioError
    from planner.simulate import assess, simulate

    stages: dict = {}
    print(f"mfeplan emergency: {args.scenario}", flush=True)
    try:
        t = time.perf_counter()
        sc = Scenario.load(args.scenario)
        out = check_output_dir(args.out or Path("out") / sc.name)
        est = Estimator.load(args.estimator)
        check_scenario(sc, est)
        if not args.plain_envelope:
            est = est.conservative()
        tables = AeroTables.load()
        trimmer = Trimmer(tables, sc.failure_label, jit=False)
        _stage("load", t, stages)
    except (ScenarioError, EstimatorError, AeroDatabaseError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    mode = "one-piece" if args.one_piece else "piecewise"
    t = time.perf_counter()
    res = run(sc, mode, est, trimmer)
    s = res.summary
    for k in ("envelope", "plan", "retrim", "verify"):
        if k in s.get("stage_s", {}):
            stages[k] = s["stage_s"][k]
            print(f"  {k:<12}{stages[k]:8.3f} s", flush=True)
    if not s["feasible"]:
        print(s["reason"], file=sys.stderr)
        return ExitCode.NO_SAFE_TRAJECTORY
    # time to a flyable first segment: envelope + first segment (with the guide) + its re-trim
    if res.segments:
        seg0 = res.segments[0].solution
        U0 = np.vstack([seg0.U, seg0.U[-1:]])
        first_retrim = retrim(trimmer, seg0.t, seg0.X, U0).retrim_s
        s["time_to_first_segment_s"] = s["stage_s"]["envelope"] + res.segments[0].plan_s + first_retrim
    else:
        s["time_to_first_segment_s"] = s["stage_s"]["envelope"] + s["planning_time_s"] + s["stage_s"]["retrim"]
    t = time.perf_counter()
    flight = simulate(tables, sc.failure_label, res.histories)
    _stage("simulate", t, stages)
    s.update(assess(flight, sc.terrain, sc.clearance))
    s["stage_s"] = stages
    s["envelope_mode"] = "plain" if args.plain_envelope else f"conservative (margin {est.margin:.4f})"
    s["frame"] = FRAME
    t = time.perf_counter()
    try:
        publish_dir(out, lambda tmp: write_outputs(tmp, sc, res, s, flight))
    except OutputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    stages["write"] = time.perf_counter() - t
    print(f"  {'write':<12}{stages['write']:8.3f} s")
    print(f"time to first segment {s['time_to_first_segment_s']:.3f} s; {mode}: {s['segments']} segment(s), cost "
          f"{s['cost']:.2f}, traverse {s['traverse_time_s']:.0f} s; flown: min clearance "
          f"{s['sim_min_clearance_m']:.0f} m, max tracking error {s['sim_max_tracking_error_m']:.0f} m, max alpha "
          f"{s['sim_max_alpha_deg']:.1f} deg, max phi {s['sim_max_phi_deg']:.1f} deg")
    print(f"verdict: {s['verdict']} -> {out}")
    return ExitCode.OK if s["verdict"] == "flyable" else ExitCode.NOT_FLYABLE


if __name__ == "__main__":
    raise SystemExit(main())
