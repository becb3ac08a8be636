"""The one writer of a :class:`planner.result.PlanResult`, for both commands.

Writes into ``out`` (a directory that :func:`models.outputs.publish_dir` swaps in when complete):

- ``summary.json``: the result's serialisation (:attr:`PlanResult.summary`);
- ``trajectory.csv`` and ``trajectory.h5``: the commanded manoeuvres re-trimmed for the impaired
  aircraft (group ``planned``) and, for a flight, the 6-DoF flight (group ``flown``, with the outer
  loops' corrections and the bank reference in ``flown/outer_loops``), with units;
- ``trajectory.geojson`` and ``trajectory.kml``: the planned (and flown) paths in latitude,
  longitude and altitude about the scenario's origin (:mod:`planner.geo`);
- the figures, and for a flight ``flown_vs_planned.png`` and ``report.html`` (:mod:`planner.report`).

All in the frame of :mod:`planner.frame` (x north, y east). A refusal without a plan writes
``summary.json`` only.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from planner.closedloop import CORRECTION_FIELDS
from planner.frame import DESCRIPTION as FRAME

GEO_SAMPLE_S = 1.0      # the flown path in trajectory.geojson / .kml: one point a second (and the last)
PLANNED_UNITS = {"t": "s", "x": "m", "y": "m", "h": "m", "psi": "rad", "V": "m s-1", "gamma": "rad",
                 "psidot": "rad s-1", "alpha": "rad", "beta": "rad", "phi": "rad", "theta": "rad", "u": "m s-1",
                 "v": "m s-1", "w": "m s-1", "p": "rad s-1", "q": "rad s-1", "r": "rad s-1", "phi_dot": "rad s-1",
                 "theta_dot": "rad s-1", "psi_dot": "rad s-1", "throttle": "1", "elevator": "rad", "aileron": "rad",
                 "rudder": "rad", "status": "1", "in_mfe": "1"}
FLOWN_UNITS = (("t", "s"), ("x", "m"), ("y", "m"), ("h", "m"), ("V", "m s-1"), ("alpha", "rad"), ("beta", "rad"),
               ("phi", "rad"), ("theta", "rad"), ("psi", "rad"), ("tracking_error", "m"))


def write_h5(path: Path, hist, flight=None) -> None:
    """``trajectory.h5``: group ``planned`` (the re-trimmed manoeuvres) and, for a flight, ``flown``."""
    import h5py

    with h5py.File(path, "w") as f:
        f.attrs["frame"] = FRAME
        g = f.create_group("planned")
        g.attrs["description"] = "planned manoeuvres at the nodes, re-trimmed for the impaired aircraft"
        g.attrs["frame"] = FRAME
        for k, u in PLANNED_UNITS.items():
            ds = g.create_dataset(k, data=np.asarray(getattr(hist, k), float if k not in ("status", "in_mfe") else int))
            ds.attrs["units"] = u
        groups = [g]
        if flight is not None:
            fl = f.create_group("flown")
            fl.attrs["description"] = "6-DoF simulation of the plan"
            fl.attrs["frame"] = FRAME
            for k, u in FLOWN_UNITS:
                fl.create_dataset(k, data=getattr(flight, k)).attrs["units"] = u
            c = fl.create_dataset("controls", data=flight.controls)
            c.attrs.update(units="rad, rad, rad, 1", columns="elevator aileron rudder throttle")
            if flight.corrections is not None:
                lp = fl.create_group("outer_loops")
                lp.attrs["description"] = ("what the tracking controller's outer loops asked of the inner loop at "
                                           "each flown sample (planner.closedloop.ClosedLoop.corrections)")
                for k, (u, what) in CORRECTION_FIELDS.items():
                    ds = lp.create_dataset(k, data=getattr(flight.corrections, k)[: len(flight.t)])
                    ds.attrs.update(units=u, description=what)
            groups.append(fl)
        for grp in groups:
            grp["x"].attrs["axis"], grp["y"].attrs["axis"] = "north", "east"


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


def to_threshold(hist, runway) -> np.ndarray:
    """(x, y, h) of everything commanded up to the runway threshold (the approach ends there; the
    schedule continues its last manoeuvre beyond it, below the ground, should the flight run on)."""
    P = np.column_stack([hist.x, hist.y, hist.h])
    below = np.flatnonzero(P[:, 2] <= runway.h + 0.5)
    return P[: below[0] + 1] if below.size else P


def write_plan(out: Path, sc, res) -> None:
    """Everything of ``res`` (a :class:`planner.result.PlanResult` of scenario ``sc``, planned to
    the runway it was flown to) into ``out`` (module docstring)."""
    import pandas as pd

    from planner import figures
    from planner.geo import scenario_sites, write_geographic
    from planner.piecewise import Segment
    from planner.report import write_report

    s = res.summary
    (out / "summary.json").write_text(json.dumps(s, indent=1, default=float))
    hist, flight = res.histories, res.flight
    if hist is None:
        return
    pd.DataFrame(hist.table()).to_csv(out / "trajectory.csv", index=False)
    write_h5(out / "trajectory.h5", hist, flight)
    P = {"planned": to_threshold(hist, sc.runway)}
    geo = {"planned": tuple(P["planned"].T)}
    if flight is not None:
        P["flown"] = np.column_stack([flight.x, flight.y, flight.h])
        dt = float(np.median(np.diff(flight.t))) if len(flight.t) > 1 else GEO_SAMPLE_S
        every = max(int(round(GEO_SAMPLE_S / max(dt, 1e-3))), 1)
        geo["flown"] = tuple(np.vstack([P["flown"][::every], P["flown"][-1:]]).T)
    write_geographic(out, sc.origin, geo, scenario_sites(sc, s), FRAME)
    figures.trajectory_3d(sc.terrain, P, sc.runway, out)
    figures.contour_map(sc.terrain, P, sc.runway, sc.clearance, out)
    figures.time_histories(hist, out)
    figures.trim_points(res.envelope, hist, out)
    if res.segments and isinstance(res.segments[0], Segment):
        figures.segment_times(res.segments, out)
    if flight is not None:
        flown_figure(hist, flight, out)
        write_report(out / "report.html", sc, s, hist, flight, res.envelope)
