"""The gust check at every case's first hold of a flown campaign, against the verdicts its flights got.

    python benchmarks/bench_gust_response.py --campaign OUT [--level moderate] [--cases N]

For each row of ``OUT/cases.csv`` (a campaign of ``python -m pipelines.montecarlo``), the case's scenario
(``OUT/scenarios/case-NNNNN.toml``) gives the hold the main job flies first
(:func:`planner.inflight.first_command`), and :func:`planner.gust_response.gust_response` its tracking
loop's answer to ``--level`` turbulence, as the main job's check computes it (docs/failures.md: the damage
campaign's 200 and the default campaign's 121 holds). It prints, by failure and flown verdict, how many
holds the check would refuse and the spread of the bank's standard deviation and of the limit-crossing
rate, and the check's cost against the hold's own choice, timed in the same process. A campaign flown
before the check (cause ``turbulence``) shows what it would have refused; one flown after, that its
refusals are the ones predicted. The last line is:
holds=<n> refused=<n> refused_unsafe=<n> passed_unsafe=<n> check_ms_median=<ms> check_over_hold=<ratio>
"""
from __future__ import annotations

import argparse
import csv
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envelope.trim import Trimmer
from models.aircraft import load as load_aircraft
from planner.closedloop import ClosedLoop, Schedule
from planner.disturbances import LEVELS, Turbulence
from planner.gust_response import gust_response
from planner.hold import NoHold
from planner.inflight import _helix_histories, first_command, first_plan_lead_s
from planner.plan import load_estimator, planning_estimator
from planner.scenario import Scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--campaign", required=True, type=Path, help="a campaign's output folder (cases.csv, scenarios/)")
    ap.add_argument("--level", default="moderate", choices=[lv for lv in LEVELS if lv != "none"])
    ap.add_argument("--cases", type=int, default=None, help="the first N rows only")
    args = ap.parse_args(argv)
    rows_path = args.campaign / "cases.csv"
    if not rows_path.is_file():
        ap.error(f"{rows_path} not found: --campaign takes the folder python -m pipelines.montecarlo wrote")
    rows = sorted(csv.DictReader(rows_path.open()), key=lambda r: r["case"])[: args.cases]
    groups: dict[tuple, list] = defaultdict(list)
    check_s, hold_s, no_hold = [], [], 0
    aircraft = {}
    for r in tqdm(rows, unit="case"):
        sc = Scenario.load(args.campaign / "scenarios" / f"{r['case']}.toml")
        ac = aircraft.setdefault(sc.aircraft, load_aircraft(sc.aircraft))
        trimmer = Trimmer(ac, sc.failure(planned=True), jit=False)
        t0 = time.perf_counter()
        try:
            hold = first_command(sc, planning_estimator(sc, load_estimator(sc)), trimmer, first_plan_lead_s(sc)[1])
        except NoHold:
            no_hold += 1
            continue
        t1 = time.perf_counter()
        sched = Schedule.from_histories(trimmer, _helix_histories(trimmer, hold, sc.start, 0.0, 60.0, sc.wind))
        loop = ClosedLoop(ac, sc.failure(planned=True), sc.wind, terrain=sc.terrain)
        t2 = time.perf_counter()
        g = gust_response(loop, sched, hold.u, Turbulence(args.level, scaling=sc.turbulence.scaling))
        t3 = time.perf_counter()
        hold_s.append(t1 - t0)
        check_s.append(t3 - t2)
        failure = r["kind"] if r["kind"] != "damage" else f"damage {r['degree_deg']}"
        groups[(failure, r["verdict_class"], "refused" if not g.acceptable else "passed")].append(g)
    print(f"{args.campaign}: {len(rows)} cases, {no_hold} with no hold; the check in {args.level} turbulence")
    print(f"  {'failure':<12} {'flown verdict':<20} {'check':<8} {'n':>4}  bank sigma [deg]  crossing rate [1/s]")
    for (failure, verdict, check), gs in sorted(groups.items()):
        s = [x.sigma_phi_deg for x in gs]
        rate = [x.exceedance_rate_per_s for x in gs]
        print(f"  {failure:<12} {verdict:<20} {check:<8} {len(gs):>4}  {min(s):6.2f} - {max(s):6.2f}   "
              f"{min(rate):.2g} - {max(rate):.2g}")
    n = sum(len(v) for v in groups.values())
    refused = sum(len(v) for k, v in groups.items() if k[2] == "refused")
    refused_unsafe = sum(len(v) for k, v in groups.items() if k[2] == "refused" and k[1] == "unsafe")
    passed_unsafe = sum(len(v) for k, v in groups.items() if k[2] == "passed" and k[1] == "unsafe")
    ratio = float(np.median(check_s) / np.median(hold_s)) if check_s else float("nan")
    check_ms = 1e3 * float(np.median(check_s)) if check_s else float("nan")
    print(f"holds={n} refused={refused} refused_unsafe={refused_unsafe} passed_unsafe={passed_unsafe} "
          f"check_ms_median={check_ms:.1f} check_over_hold={ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
