"""The main job: from the moment of the failure to the runway, flown (``make plan``).

    python -m pipelines.emergency --scenario scenarios/paper.toml --out out/paper [--one-piece]

One co-simulation on one clock (:mod:`planner.inflight`): the aircraft is trimmed unimpaired at
the scenario's start; at t = 0 the surface jams; the hold manoeuvre (chosen from the estimated
envelope in milliseconds) is flown while the first plan is computed, and the planning time is
charged to the clock; each later segment is planned from the flown state predicted to its
switch while the current one is flown; the nonlinear 6-DoF GTM with the true failure flies
it all under the tracking controller, in the scenario's wind and Dryden turbulence, with its
aerodynamic dispersion, while the planner knows only its estimate of the failure degree. The
**verdict is the flight's**: one of "flown safely", "no safe trajectory" (with the reason),
"unsafe" (with the reason). ``--one-piece`` plans the reference optimum in one piece and flies
it the same way. Every commanded segment is also checked densely (terrain, estimated envelope,
re-trim): ``commanded_*`` in the summary.

Writes ``OUT/`` through the one writer of both commands (:mod:`planner.writer`): trajectory.h5
(commanded, re-trimmed and flown histories, with units), trajectory.csv, trajectory.geojson and
trajectory.kml, summary.json (the serialisation of the typed result, :mod:`planner.result`),
the figures and report.html, in the frame of :mod:`planner.frame` (x north, y east). OUT must
be new, empty or an earlier output of ours (checked before any work; nothing else is ever
deleted); it is written under a temporary name and swapped in when complete: a failed or
interrupted run leaves the old output as it was.
Exit codes (:mod:`models.exit_codes`): 0 flown safely; 1 bad input (scenario, estimator, output
directory, NASA's database); 2 no safe trajectory; 3 unsafe (planned, but the flight failed a
criterion); 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from models.exit_codes import ExitCode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.emergency", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--out", type=Path, help="output directory (default out/<scenario name>); a new or empty "
                    "directory, or an earlier output of this program")
    ap.add_argument("--one-piece", action="store_true", help="the reference optimum instead of the real-time plan")
    ap.add_argument("--estimator", help="estimator directory (default: the shipped one for the scenario's [planner] control_reserve)")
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
    from envelope.estimator import EstimatorError
    from envelope.trim import Trimmer
    from models.aircraft import AircraftDataError
    from models.aircraft import load as load_aircraft
    from models.outputs import OutputError, check_output_dir, publish_dir
    from planner.inflight import check_commanded, fly_from_failure
    from planner.ocp import running_cost
    from planner.plan import load_estimator, planning_estimator
    from planner.result import FLOWN_SAFELY, NO_SAFE_TRAJECTORY, Stopwatch
    from planner.scenario import Scenario, ScenarioError
    from planner.writer import write_plan

    watch = Stopwatch()

    def said(name: str) -> None:
        print(f"  {name:<12}{watch.get(name):8.3f} s", flush=True)

    print(f"mfeplan emergency: {args.scenario}", flush=True)
    try:
        with watch.stage("load"):
            sc = Scenario.load(args.scenario)
            out = check_output_dir(args.out or Path("out") / sc.name)
            est = load_estimator(sc, args.estimator)
            if not args.plain_envelope:
                est = planning_estimator(sc, est)
            aircraft = load_aircraft(sc.aircraft)
            trimmer = Trimmer(aircraft, sc.failure(planned=True), jit=False)
        said("load")
    except (ScenarioError, EstimatorError, AircraftDataError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    mode = "one-piece" if args.one_piece or sc.options.mode == "one-piece" else "piecewise"
    print(f"  flying from the failure ({mode}, planning in flight) ...", flush=True)
    with watch.stage("flight"):
        res = fly_from_failure(sc, est, aircraft, mode, trimmer)
    said("flight")
    runway = res.figures.get("runway")
    if runway in dict(sc.candidates):       # several candidates: the outputs show the one flown
        sc = sc.for_runway(runway)
    if res.flight is None:
        print(res.reason, file=sys.stderr)
        return ExitCode.NO_SAFE_TRAJECTORY
    with watch.stage("verify"):
        commanded = check_commanded(res, res.problem, trimmer)
    said("verify")
    res = res.adding(figures={**commanded, "cost": float(sum(running_cost(res.problem, sol) for sol in res.solutions)),
                              "traverse_time_s": float(res.flight.t[-1] - res.flight.t[0]),
                              "min_clearance_m": commanded.get("commanded_min_clearance_m"),
                              "envelope_mode": "plain" if args.plain_envelope else
                              f"conservative (margin {est.margin:.4f})"},
                     stages=watch.as_dict())
    try:
        with watch.stage("write"):
            publish_dir(out, lambda tmp: write_plan(tmp, sc, res))
    except OutputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    said("write")
    s = res.summary
    print(f"first command {s.get('time_to_first_command_ms', float('nan')):.0f} ms, first segment "
          f"{s.get('time_to_first_segment_s', float('nan')):.2f} s (altitude lost "
          f"{s.get('altitude_lost_before_plan_m', float('nan')):.0f} m); {s['segments']} segment(s), "
          f"{s['replans']} replan(s); flown: min clearance {s['sim_min_clearance_m'] or float('nan'):.0f} m, max "
          f"tracking error {s['sim_max_tracking_error_m']:.0f} m, max alpha {s['sim_max_alpha_deg']:.1f} deg, max "
          f"phi {s['sim_max_phi_deg']:.1f} deg, touchdown {s['sim_touchdown_error_m']['along']:+.0f} m along, "
          f"{s['sim_touchdown_error_m']['lateral']:+.0f} m across")
    if s.get("sim_touchdown") and s.get("sim_touchdown_sink_mps") is not None:
        print(f"arrival at the runway's elevation (no flare is modelled): {s['sim_touchdown_speed_mps']:.1f} m/s, "
              f"sinking {s['sim_touchdown_sink_mps']:.1f} m/s (gamma {s['sim_touchdown_gamma_deg']:.1f} deg), "
              f"bank {s['sim_touchdown_bank_deg']:+.1f} deg")
    if len(sc.candidates) > 1 and "runways" in s:
        print(f"runways ranked (flown: {s.get('runway')}):")
        for r in s["runways"]:
            print(f"  {r['rank']}. {r['name']:<24} {r['verdict']:<30} cost {r['cost']}, clearance margin "
                  f"{r['min_clearance_margin_m']} m, envelope margin {r['min_envelope_margin']}, "
                  f"{r['planning_s']} s" + (f" ({r['reason']})" if r["reason"] else ""))
    print(f"verdict: {res.verdict}" + (f" [cause: {res.cause}]" if res.cause else "") + f" ({res.reason}) -> {out}")
    if res.verdict == NO_SAFE_TRAJECTORY:
        print(res.reason, file=sys.stderr)
        return ExitCode.NO_SAFE_TRAJECTORY
    return ExitCode.OK if res.verdict == FLOWN_SAFELY else ExitCode.NOT_FLYABLE


if __name__ == "__main__":
    raise SystemExit(main())
