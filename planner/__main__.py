"""``python -m planner --scenario S --mode one-piece|piecewise --out DIR``

Writes DIR/summary.json, DIR/trajectory.csv, trajectory.h5, trajectory.geojson/.kml and the
figures, through the one writer of both commands (:mod:`planner.writer`). Exit codes
(:mod:`models.exit_codes`): 0 a feasible plan, 1 bad input, 2 "no safe trajectory" (the reason
in the summary and on stderr), 130 interrupted. DIR must be new, empty or an earlier output
(checked first; nothing else is deleted); it is written under a temporary name and swapped in
when complete.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from models.exit_codes import ExitCode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m planner", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--mode", choices=("one-piece", "piecewise"), default=None,
                    help="default: the scenario's [planner] mode")
    ap.add_argument("--out", required=True, type=Path, help="a new or empty directory, or an earlier output")
    ap.add_argument("--estimator", default=None, help="estimator directory (default: the shipped one)")
    ap.add_argument("--no-trim-check", action="store_true", help="skip the dense trim check")
    ap.add_argument("--plain-envelope", action="store_true", help="plan in the estimated envelope without the "
                    "estimator's calibrated margin (default: the conservative envelope, as the main job)")
    args = ap.parse_args(argv)
    from envelope.estimator import EstimatorError
    from envelope.trim import Trimmer
    from models.aircraft import AircraftDataError
    from models.aircraft import load as load_aircraft
    from models.outputs import OutputError, check_output_dir, publish_dir, sigterm_as_interrupt
    from planner.plan import load_estimator, planning_estimator, run
    from planner.scenario import Scenario, ScenarioError
    from planner.writer import write_plan

    def plan_and_write():
        sc = Scenario.load(args.scenario)
        check_output_dir(args.out)
        est = load_estimator(sc, args.estimator)
        if not args.plain_envelope:
            est = planning_estimator(sc, est)
        trimmer = Trimmer(load_aircraft(sc.aircraft), sc.failure_label, jit=False)
        res = run(sc, args.mode or sc.options.mode, est, trimmer, not args.no_trim_check)
        res = res.adding({"envelope_mode": "plain" if args.plain_envelope else
                          f"conservative (margin {est.margin:.4f})"})
        publish_dir(args.out, lambda tmp: write_plan(tmp, sc, res))
        return res

    try:
        with sigterm_as_interrupt():
            res = plan_and_write()
    except (ScenarioError, EstimatorError, AircraftDataError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print("\ninterrupted: nothing was written", file=sys.stderr)
        return ExitCode.INTERRUPTED
    s = res.summary
    if not res.feasible:
        print(s["reason"], file=sys.stderr)
        return ExitCode.NO_SAFE_TRAJECTORY
    print(f"{s['mode']}: planned in {s['planning_time_s']:.2f} s, {s['segments']} segment(s), {s['nodes']} nodes, "
          f"traverse {s['traverse_time_s']:.0f} s, cost {s['cost']:.2f}, min clearance {s['min_clearance_m']:.0f} m, "
          f"envelope violations {s['envelope_violations']}, re-trim failures {s['retrim_failures']} "
          f"({s['retrim_ms_per_manoeuvre']:.2f} ms each) -> {args.out}")
    return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
