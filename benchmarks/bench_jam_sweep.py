"""The jam sweep of a scenario, flown from the failure: every rudder jam from -25 to 25 deg in
2.5-deg steps, each answered "flown safely", "no safe trajectory" (with its reason) or "unsafe"
(with its reason). A fixed planning latency makes the sweep reproducible.

    python benchmarks/bench_jam_sweep.py [--scenario scenarios/paper.toml] [--latency-s 3] [--workers 2]

Prints a Markdown table; the last line is: flown_safely=<n> no_safe_trajectory=<n> unsafe=<n> errors=<n>
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def fly(args: tuple) -> dict:
    path, degree, latency = args
    from envelope.estimator import EstimatorError
    from models.aircraft import load as load_aircraft
    from planner.inflight import fly_from_failure
    from planner.plan import load_estimator, planning_estimator
    from planner.scenario import Scenario

    t = time.perf_counter()
    sc = Scenario.load(path)
    sc = dataclasses.replace(sc, failure_degree_deg=degree, flight=dataclasses.replace(sc.flight,
                                                                                     planning_latency_s=latency))
    try:
        est = load_estimator(sc)
    except EstimatorError as exc:
        return {"degree": degree, "class": "no safe trajectory", "reason": f"not covered: {exc}", "s": 0.0}
    try:
        res = fly_from_failure(sc, planning_estimator(sc, est), load_aircraft("gtm"))
    except Exception as exc:  # noqa: BLE001 -- a program error is reported as such, never hidden
        return {"degree": degree, "class": "error", "reason": f"{type(exc).__name__}: {exc}", "s": 0.0}
    s = res.summary
    return {"degree": degree, "class": res.verdict, "reason": "" if res.verdict == "flown safely"
            else res.reason, "clearance": s.get("sim_min_clearance_m"), "tracking": s.get("sim_max_tracking_error_m"),
            "replans": s.get("replans"), "recoveries": s.get("recoveries"), "s": time.perf_counter() - t}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--latency-s", type=float, default=3.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--step-deg", type=float, default=2.5)
    args = ap.parse_args(argv)
    degrees = np.round(np.arange(-25.0, 25.0 + 1e-9, args.step_deg), 6)
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(fly, [(args.scenario, float(d), args.latency_s) for d in degrees]))
    print("| jam | verdict | min clearance | max tracking error | replans | why |\n|---|---|---|---|---|---|")
    for r in rows:
        cl = f"{r['clearance']:.0f} m" if r.get("clearance") is not None and np.isfinite(r["clearance"]) else ""
        tr = f"{r['tracking']:.0f} m" if r.get("tracking") is not None and np.isfinite(r["tracking"]) else ""
        print(f"| {r['degree']:g}° | {r['class']} | {cl} | {tr} | {r.get('replans', '')} | {r['reason']} |")
    n = {k: sum(r["class"] == k for r in rows) for k in ("flown safely", "no safe trajectory", "unsafe", "error")}
    print(f"flown_safely={n['flown safely']} no_safe_trajectory={n['no safe trajectory']} unsafe={n['unsafe']} "
          f"errors={n['error']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
