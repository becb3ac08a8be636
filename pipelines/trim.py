"""Trim steady manoeuvres from the command line (:class:`envelope.trim.Trimmer`): one
manoeuvre, or every row of a CSV, of the GTM or the F-16, with or without a failure.

    python -m pipelines.trim --h-m 6000 --v-mps 50 --gamma-deg -2.5 --psidot-degps -5 \
        --failure rudder-jam:10 --json
    python -m pipelines.trim --csv points.csv --out trims.csv
    python -m pipelines.trim --aircraft f16 --h-m 0 --v-mps 153 --json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from envelope.trim import Structure, TrimBatch, TrimInputError, Trimmer, check_manoeuvres
from models.aircraft import AIRCRAFT, Aircraft
from models.aircraft import load as load_aircraft
from models.exit_codes import ExitCode
from models.failures import Failure, FailureError
from models.units import DEG


def _cli_rows(batch: TrimBatch) -> list[dict]:
    return [batch.result(i).to_json_dict() for i in range(len(batch))]


def _print_human(d: dict) -> None:
    print(f"{d['failure']}: h {d['h_m']:.1f} m, V {d['V_mps']:.2f} m/s, gamma {d['gamma_deg']:.2f} deg, "
          f"psidot {d['psidot_degps']:.2f} deg/s -> {d['status']} (residual {d['residual']:.1e})")
    for k in ("alpha_deg", "beta_deg", "phi_deg", "theta_deg", "p_degps", "q_degps", "r_degps", "throttle",
              "elevator_deg", "aileron_deg", "rudder_deg"):
        print(f"  {k:<14}{d[k]:>12.5f}")
    print(f"  violations    {', '.join(d['violations']) or 'none'}")
    print(f"  stable {d['stable']} (marginal {d['marginal']}), controllable {d['controllable']} "
          f"(rank {d['controllability_rank']})")
    print("  eigenvalues   " + ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in d["eigenvalues"]))


CSV_COLUMNS = ("h_m", "V_mps", "gamma_deg", "psidot_degps", "failure")


def _read_csv(src: str):
    """The rows of a trim CSV as text (nothing converted yet), or one clear error."""
    import pandas as pd

    try:
        df = pd.read_csv(src, dtype=str, keep_default_na=False, encoding="utf-8")
    except FileNotFoundError:
        raise TrimInputError(f"{src} not found") from None
    except IsADirectoryError:
        raise TrimInputError(f"{src} is a directory; give a CSV file") from None
    except pd.errors.EmptyDataError:
        raise TrimInputError(f"{src} is empty; it needs a header row {','.join(CSV_COLUMNS)} and one row per "
                             "trim") from None
    except (UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise TrimInputError(f"{src} is not a readable UTF-8 CSV file ({type(exc).__name__})") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in CSV_COLUMNS if c not in df.columns]
    if missing:
        raise TrimInputError(f"{src} lacks columns {missing}; it needs {list(CSV_COLUMNS)}")
    return df


def _parse_row(row, catalogue=None) -> tuple[tuple[float, float, float, float], Failure]:
    """One CSV row to SI values and its failure; TrimInputError or FailureError names the cell."""
    vals = []
    for c in CSV_COLUMNS[:4]:
        try:
            vals.append(float(row[c]))
        except (TypeError, ValueError):
            raise TrimInputError(f"{c} = {row[c]!r} is not a number") from None
    h, V, g, p = vals[0], vals[1], vals[2] * DEG, vals[3] * DEG
    check_manoeuvres(h, V, g, p)
    return (h, V, g, p), Failure.parse(str(row["failure"]).strip(), catalogue)


def _trim_csv(aircraft: Aircraft, src: str, out: str) -> int:
    """Trim every good row of ``src``; a bad row is kept in the output as ``rejected`` with its
    reason, named on stderr with its line number, and the exit code is 1."""
    import pandas as pd

    df = _read_csv(src)
    rows: list[dict | None] = [None] * len(df)
    good: dict[str, list[tuple[int, tuple]]] = {}
    failures: dict[str, Failure] = {}
    bad = []
    for i, row in enumerate(df.to_dict("records")):
        try:
            vals, f = _parse_row(row, aircraft.failures)
        except (TrimInputError, FailureError) as exc:
            line = i + 2                                   # the header is line 1
            bad.append(f"line {line}: {exc}")
            rows[i] = {**{c: row[c] for c in CSV_COLUMNS}, "status": "rejected", "error": str(exc)}
            continue
        failures[f.label] = f
        good.setdefault(f.label, []).append((i, vals))
    trimmers: dict = {}
    for label, items in good.items():
        f = failures[label]
        s = Structure.of(f, aircraft.layout)
        base = trimmers.get(s.key)
        tr = base.with_failure(f) if base is not None else Trimmer(aircraft, f)
        trimmers.setdefault(s.key, tr)
        h, V, g, p = (np.array(x) for x in zip(*(v for _, v in items)))
        b = tr.trim_points(h, V, g, p)
        for (i, _), d in zip(items, _cli_rows(b)):
            rows[i] = {**d, "error": ""}
    table = pd.DataFrame([{k: (json.dumps(v) if isinstance(v, list) else v) for k, v in d.items()} for d in rows])
    table.to_csv(out, index=False)
    n_conv = int((~table.status.isin(["not converged", "rejected"])).sum()) if len(table) else 0
    print(f"trimmed {len(rows) - len(bad)} rows ({n_conv} converged), rejected {len(bad)} -> {out}")
    for msg in bad:
        print(f"error: {src} {msg}", file=sys.stderr)
    return ExitCode.BAD_INPUT if bad else ExitCode.OK


def main(argv: list[str] | None = None) -> int:
    """``python -m pipelines.trim``: one trim (``--json`` for machines) or a CSV of trims."""
    from models.aircraft import AircraftDataError

    ap = argparse.ArgumentParser(prog="python -m pipelines.trim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--h-m", type=float, help="altitude [m]")
    ap.add_argument("--v-mps", type=float, help="true airspeed [m/s]")
    ap.add_argument("--gamma-deg", type=float, default=0.0, help="flight-path angle [deg] (default 0)")
    ap.add_argument("--psidot-degps", type=float, default=0.0, help="turn rate [deg/s], > 0 right (default 0)")
    ap.add_argument("--failure", default="none", help="none | rudder-jam:DEG | aileron-jam:DEG | "
                    "elevator-jam:DEG | damage:K | ... (models.failures)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--csv", metavar="IN", help="trim every row of IN (h_m, V_mps, gamma_deg, psidot_degps, failure)")
    ap.add_argument("--out", metavar="OUT", help="CSV written by --csv")
    ap.add_argument("--aircraft", default="gtm", choices=AIRCRAFT, help="the aircraft (default gtm)")
    ap.add_argument("--aero-db", help="the GTM's NASA aero database (default: $GTM_AERO_DB, else data/)")
    args = ap.parse_args(argv)
    from models.outputs import OutputError, check_output_file

    try:
        if args.csv:
            if not args.out:
                ap.error("--csv needs --out")
            _read_csv(args.csv)                     # the input and the output checked before any work
            check_output_file(Path(args.out))
            return _trim_csv(load_aircraft(args.aircraft, args.aero_db), args.csv, args.out)
        if args.h_m is None or args.v_mps is None:
            ap.error("give --h-m and --v-mps (or --csv IN --out OUT)")
        aircraft = load_aircraft(args.aircraft, args.aero_db)
        failure = Failure.parse(args.failure, aircraft.failures)
        check_manoeuvres(args.h_m, args.v_mps, args.gamma_deg * DEG, args.psidot_degps * DEG)
        tr = Trimmer(aircraft, failure)
        d = tr.trim(args.h_m, args.v_mps, args.gamma_deg * DEG, args.psidot_degps * DEG).to_json_dict()
    except (TrimInputError, FailureError, AircraftDataError, OutputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if args.json:
        print(json.dumps(d))
    else:
        _print_human(d)
    return ExitCode.OK if d["status"] != "not converged" else ExitCode.NO_SAFE_TRAJECTORY


if __name__ == "__main__":
    raise SystemExit(main())
