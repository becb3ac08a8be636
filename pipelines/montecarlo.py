"""How often is it safe? A seeded Monte Carlo campaign of emergencies flown from the failure.

    python -m pipelines.montecarlo --config configs/montecarlo.toml --out out/montecarlo   # make montecarlo
    python -m pipelines.montecarlo --config C --out D --cases 4 --seed 7 --workers 2
    python -m pipelines.montecarlo --config C --out D --scheduler tcp://host:8786           # Dask cluster

Each case is drawn from the config's distributions with its own seed (the campaign seed and
the case index): a Max-Set-of-Gaussians world built to be plainly feasible (no peak within
``min_peak_distance_to_runway_m`` of the runway, the start at least
``min_height_above_ground_m`` above the ground beneath it), or with ``[world] kind = "dem"`` a
place on a real DEM (``dem``: the runway on land where the terrain within
``min_peak_distance_to_runway_m`` rises at most ``max_relief_near_runway_m`` above the threshold,
it and the start at least ``edge_margin_m`` inside the DEM), the start state, the runway and its
heading, the jam degree and its sign, the wind, the turbulence level, the aerodynamic
dispersion and the error of the failure estimate. ``[campaign] planning_latency_s`` charges every
solve that fixed time instead of its measured wall time: a campaign whose verdicts do not depend
on the machine's load (each case then flies the same way run after run);
``[campaign] resolve_diverged_guides`` (or ``--resolve-diverged-guides``) flies every case with
``[planner] resolve_diverged_guides = true``. A case is flown by
:func:`planner.inflight.fly_from_failure` in a case worker, a process that flies cases one
after another (what one case built, the next of the same structure uses), bounded by
``timeout_s``: a case past it is killed with its worker.
Every case ends in one of three classes -- *flown safely*, *no safe trajectory* (the reason),
*unsafe* (the reason) -- or is counted as a program error or a timeout, which are bugs.

Writes every case's scenario first, ``OUT/scenarios/case-NNNNN.toml``, a scenario file like
any other: one case is flown alone, with all of the main job's outputs (``trajectory.h5``,
``report.html``, the figures), by ``python -m pipelines.emergency --scenario
OUT/scenarios/case-NNNNN.toml``. Then ``OUT/cases/case-NNNNN.json`` as each case finishes (an
interrupted campaign resumed with the same command redoes none of them), then ``OUT/cases.csv`` (one row per case: inputs,
class, reason, timings, flown clearance, tracking error, limits, touchdown errors),
``OUT/summary.json`` (``cases``, ``flown_safely``, ``no_safe_trajectory``, ``unsafe``,
``errors``, ``timeouts``, ``success_rate`` = flown safely over all cases, its Wilson 95 %
interval ``success_rate_ci``) and figures. Exit codes as every command (``models.exit_codes``).
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from models import values as V
from models.exit_codes import ExitCode
from planner.disturbances import LEVELS
from planner.result import BEFORE_PLANNING, REFUSAL_CAUSES

CLASSES = ("flown safely", "no safe trajectory", "unsafe")


class CampaignError(ValueError):
    """A campaign configuration that cannot be run: says which key and why."""


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi)) if self.hi > self.lo else self.lo


@functools.lru_cache(maxsize=None)
def trained_limit_deg(kind: str) -> float:
    """The largest jam [deg] the shipped estimator of ``kind`` answers (of either sign): a case's
    planned degree (its jam plus the estimate error) is kept within it, as a real estimate would
    be kept within what the planner knows (the rudder's: 25 deg)."""
    from envelope.estimator import EstimatorError, load_shipped
    from planner.options import PlannerOptions

    try:
        lo, hi = load_shipped(PlannerOptions().control_reserve, kind).degree_range
    except EstimatorError:             # none shipped: every case is refused as not covered, with the list
        return math.inf
    return max(abs(lo), abs(hi))


@dataclass(frozen=True)
class Campaign:
    """The distributions of a campaign (``configs/montecarlo.toml``), validated."""

    cases: int = 200
    seed: int = 0
    timeout_s: float = 900.0
    peaks: tuple[int, int] = (3, 8)
    peak_height_m: Range = Range(1000.0, 5000.0)
    peak_width_m: Range = Range(1500.0, 4000.0)
    min_peak_distance_to_runway_m: float = 9000.0
    start_distance_m: Range = Range(15000.0, 30000.0)
    start_h_m: Range = Range(3000.0, 6000.0)
    min_height_above_ground_m: float = 1500.0
    start_V_mps: Range = Range(50.0, 70.0)
    runway_heading_given: float = 0.5          # probability that the runway's heading is imposed
    terrain: str = "gaussians"                 # [world] kind: "gaussians" or "dem" (a place on a real DEM)
    dem: str | None = None                     # kind = "dem": the DEM (a path or "sample:NAME", GridTerrain.load)
    max_relief_near_runway_m: float = 150.0    # kind = "dem": terrain near the runway at most this above it
    edge_margin_m: float = 35000.0             # kind = "dem": runway and start this far inside the DEM
    kind: str = "rudder"                       # a jammed surface group (models.failures) or "damage"
    degree_deg: Range = Range(0.0, 25.0)       # a jam's (the planner's estimate: within trained_limit_deg)
    both_signs: bool = True
    damage_cases: tuple[int, ...] = (1, 2, 3, 4, 5, 6)   # kind = "damage": NASA's cases drawn (SPEC §11)
    wind_speed_mps: Range = Range(0.0, 10.0)
    turbulence: tuple[str, ...] = ("moderate",)
    dispersion: float = 0.10                   # each of longitudinal, lateral, control within +-
    estimate_error_deg: float = 1.0            # uniform within +-
    estimate_uncertainty_deg: float | None = None   # what every case's planner is told its estimate's error is
                                                    # within ([planner] estimate_uncertainty_deg); None: nothing
    planning_latency_s: float | None = None    # None: every case charges its measured planning time
    resolve_diverged_guides: bool = False      # every case's [planner] resolve_diverged_guides (planner.options)

    @classmethod
    def load(cls, path: Path) -> "Campaign":
        try:
            d = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
        except FileNotFoundError:
            raise CampaignError(f"config file {path} not found") from None
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise CampaignError(f"{path} is not a valid TOML file: {exc}") from None
        try:
            return cls.from_dict(d)
        except CampaignError as exc:
            raise CampaignError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, d: dict) -> "Campaign":
        E = CampaignError
        V.table("", d, ("campaign", "world", "start", "failure", "air"), E)
        c = V.table("campaign", d.get("campaign", {}), ("cases", "seed", "timeout_s", "planning_latency_s",
                                                        "resolve_diverged_guides"), E)
        w = V.table("world", d.get("world", {}), ("kind", "peaks", "peak_height_m", "peak_width_m",
                                                  "min_peak_distance_to_runway_m", "runway_heading_given", "dem",
                                                  "max_relief_near_runway_m", "edge_margin_m"), E)
        dflt = cls()
        terrain = V.choice("world", "kind", w.get("kind", dflt.terrain), ("gaussians", "dem"), E)
        own = {"gaussians": ("peaks", "peak_height_m", "peak_width_m"),
               "dem": ("dem", "max_relief_near_runway_m", "edge_margin_m")}
        wrong = [k for k in own["dem" if terrain == "gaussians" else "gaussians"] if k in w]
        if wrong:
            raise E(f"[world] {', '.join(wrong)}: not a key of kind = {terrain!r}")
        dem = None
        if terrain == "dem":
            dem = V.text("world", "dem", w.get("dem"), E)
            dem = dem if dem.startswith("sample:") else str(Path(dem).resolve())
        s = V.table("start", d.get("start", {}), ("distance_m", "h_m", "min_height_above_ground_m", "V_mps"), E)
        f = V.table("failure", d.get("failure", {}), ("kind", "degree_deg", "both_signs", "estimate_error_deg",
                                                      "estimate_uncertainty_deg", "damage_cases"), E)
        a = V.table("air", d.get("air", {}), ("wind_speed_mps", "turbulence", "dispersion"), E)

        def rng_(sec, key, v, default: Range, lo, hi) -> Range:
            if v is None:
                return default
            if not isinstance(v, list) or len(v) != 2:
                raise E(f"[{sec}] {key} must be [min, max], got {v!r}")
            a_, b_ = (V.number(sec, f"{key}[{i}]", x, E, lo, hi) for i, x in enumerate(v))
            if b_ < a_:
                raise E(f"[{sec}] {key}: max {b_:g} is below min {a_:g}")
            return Range(a_, b_)

        peaks = w.get("peaks", list(dflt.peaks))
        if not isinstance(peaks, list) or len(peaks) != 2:
            raise E(f"[world] peaks must be [min, max] counts, got {peaks!r}")
        pk = tuple(V.integer("world", f"peaks[{i}]", x, E, 0, 30) for i, x in enumerate(peaks))
        if pk[1] < pk[0]:
            raise E("[world] peaks: max below min")
        turb = a.get("turbulence", list(dflt.turbulence))
        if not isinstance(turb, list) or not turb:
            raise E(f"[air] turbulence must be a list of levels, got {turb!r}")
        turb = tuple(V.choice("air", f"turbulence[{i}]", x, LEVELS, E) for i, x in enumerate(turb))
        from models.failures import default_catalogue

        kind = V.choice("failure", "kind", f.get("kind", dflt.kind), ("damage", *sorted(default_catalogue().jam_segments)),
                        E)
        damage = f.get("damage_cases", list(dflt.damage_cases))
        if kind == "damage":
            jam_keys = [k for k in ("degree_deg", "both_signs", "estimate_error_deg", "estimate_uncertainty_deg")
                        if k in f]
            if jam_keys:
                raise E(f"[failure] {', '.join(jam_keys)}: a jam's keys; kind = \"damage\" draws its case from "
                        "damage_cases (planned as it is, without an estimate error)")
            if not isinstance(damage, list) or not damage:
                raise E(f"[failure] damage_cases must be a list of NASA's damage cases (1..6), got {damage!r}")
            damage = [V.integer("failure", f"damage_cases[{i}]", x, E, 1, 6) for i, x in enumerate(damage)]
        elif "damage_cases" in f:
            raise E(f"[failure] damage_cases is for kind = \"damage\", not a {kind} jam")
        camp = cls(
            cases=V.integer("campaign", "cases", c.get("cases", dflt.cases), E, 1, 1_000_000),
            seed=V.integer("campaign", "seed", c.get("seed", dflt.seed), E, 0, 2**32 - 1),
            timeout_s=V.number("campaign", "timeout_s", c.get("timeout_s", dflt.timeout_s), E, 10.0, 86400.0),
            peaks=pk, terrain=terrain, dem=dem,
            max_relief_near_runway_m=V.number("world", "max_relief_near_runway_m", w.get(
                "max_relief_near_runway_m", dflt.max_relief_near_runway_m), E, 0, 9000),
            edge_margin_m=V.number("world", "edge_margin_m", w.get("edge_margin_m", dflt.edge_margin_m), E, 0, 1e6),
            peak_height_m=rng_("world", "peak_height_m", w.get("peak_height_m"), dflt.peak_height_m, 0, 9000),
            peak_width_m=rng_("world", "peak_width_m", w.get("peak_width_m"), dflt.peak_width_m, 100, 50000),
            min_peak_distance_to_runway_m=V.number("world", "min_peak_distance_to_runway_m",
                                                   w.get("min_peak_distance_to_runway_m",
                                                         dflt.min_peak_distance_to_runway_m), E, 0, 100000),
            runway_heading_given=V.number("world", "runway_heading_given",
                                          w.get("runway_heading_given", dflt.runway_heading_given), E, 0, 1),
            start_distance_m=rng_("start", "distance_m", s.get("distance_m"), dflt.start_distance_m, 1000, 200000),
            start_h_m=rng_("start", "h_m", s.get("h_m"), dflt.start_h_m, 0, 11000),
            min_height_above_ground_m=V.number("start", "min_height_above_ground_m",
                                               s.get("min_height_above_ground_m", dflt.min_height_above_ground_m),
                                               E, 0, 10000),
            start_V_mps=rng_("start", "V_mps", s.get("V_mps"), dflt.start_V_mps, 1, 350),
            kind=kind, damage_cases=tuple(damage),
            degree_deg=rng_("failure", "degree_deg", f.get("degree_deg"), dflt.degree_deg, 0, 30),
            both_signs=kind != "damage" and V.boolean("failure", "both_signs", f.get("both_signs", dflt.both_signs), E),
            estimate_error_deg=0.0 if kind == "damage" else V.number(
                "failure", "estimate_error_deg", f.get("estimate_error_deg", dflt.estimate_error_deg), E, 0, 10),
            estimate_uncertainty_deg=None if f.get("estimate_uncertainty_deg") is None else V.number(
                "failure", "estimate_uncertainty_deg", f["estimate_uncertainty_deg"], E, 0, 10),
            wind_speed_mps=rng_("air", "wind_speed_mps", a.get("wind_speed_mps"), dflt.wind_speed_mps, 0, 50),
            turbulence=turb,
            dispersion=V.number("air", "dispersion", a.get("dispersion", dflt.dispersion), E, 0, 0.5),
            planning_latency_s=None if c.get("planning_latency_s") is None else
            V.number("campaign", "planning_latency_s", c["planning_latency_s"], E, 0.0, 600.0),
            resolve_diverged_guides=V.boolean("campaign", "resolve_diverged_guides",
                                              c.get("resolve_diverged_guides", dflt.resolve_diverged_guides), E))
        if camp.terrain == "dem":
            camp._sites()                 # the DEM loads, and holds a runway site
        return camp

    def digest(self) -> str:
        """The campaign's identity for a resume; a measured latency and guides not resolved (the
        defaults) are left out, so that campaigns started before those keys existed resume."""
        d = asdict(self)
        if d["planning_latency_s"] is None:
            del d["planning_latency_s"]
        if not d["resolve_diverged_guides"]:
            del d["resolve_diverged_guides"]
        if d["estimate_uncertainty_deg"] is None:
            del d["estimate_uncertainty_deg"]
        if self.kind != "damage":         # a jam campaign's identity is what it was before damage cases
            del d["damage_cases"]
        if self.terrain == "gaussians":   # and a Gaussian one's what it was before DEM worlds
            for k in ("terrain", "dem", "max_relief_near_runway_m", "edge_margin_m"):
                del d[k]
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    # -- one case
    def scenario(self, index: int) -> dict:
        """The scenario dict of case ``index`` (deterministic in the seed and the index)."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, index]))
        if self.terrain == "dem":
            runway, start, terrain = self._dem_place(rng)
        else:
            runway, start, terrain = self._gaussian_world(rng)
        h = min(max(self.start_h_m.draw(rng), start["ground_m"] + self.min_height_above_ground_m), self.start_h_m.hi)
        if self.kind == "damage":
            failure = {"kind": "damage", "case": int(rng.choice(self.damage_cases))}
        else:
            sign = float(rng.choice([-1.0, 1.0])) if self.both_signs else 1.0
            degree = sign * self.degree_deg.draw(rng)
            err = float(rng.uniform(-self.estimate_error_deg, self.estimate_error_deg))
            lim = trained_limit_deg(self.kind)
            err = float(np.clip(degree + err, -lim, lim) - degree)
            failure = {"kind": self.kind, "degree_deg": round(degree, 3), "estimate_error_deg": round(err, 3)}
        planner = {**({"resolve_diverged_guides": True} if self.resolve_diverged_guides else {}),
                   **({"estimate_uncertainty_deg": self.estimate_uncertainty_deg}
                      if self.estimate_uncertainty_deg is not None else {})}
        disp = {k: float(rng.uniform(-self.dispersion, self.dispersion)) for k in ("longitudinal", "lateral",
                                                                                    "control")}
        return {
            "name": f"case-{index:05d}",
            "failure": failure,
            "start": {"x_m": start["x_m"], "y_m": start["y_m"], "h_m": h, "heading_deg": float(rng.uniform(0, 360)),
                      "V_mps": self.start_V_mps.draw(rng)},
            "runway": runway,
            "terrain": terrain,
            "wind": {"speed_mps": self.wind_speed_mps.draw(rng), "from_deg": float(rng.uniform(0, 360))},
            "turbulence": {"level": str(rng.choice(self.turbulence))},
            "dispersion": disp,
            "flight": {"seed": int(rng.integers(0, 2**31)),
                       **({} if self.planning_latency_s is None else {"planning_latency_s": self.planning_latency_s})},
            **({"planner": planner} if planner else {}),
        }

    def _heading(self, rng, runway: dict) -> dict:
        if rng.uniform() < self.runway_heading_given:
            runway["heading_deg"] = float(rng.uniform(0.0, 360.0))
        return runway

    def _gaussian_world(self, rng) -> tuple[dict, dict, dict]:
        """(runway, start (x, y and the ground beneath it), terrain) of a Max-Set-of-Gaussians world
        built to be plainly feasible (the module docstring), the runway at the origin."""
        runway = self._heading(rng, {"x_m": 0.0, "y_m": 0.0, "h_m": 0.0})
        peaks = []
        for _ in range(int(rng.integers(self.peaks[0], self.peaks[1] + 1))):
            for _try in range(50):
                r = rng.uniform(self.min_peak_distance_to_runway_m, self.start_distance_m.hi + 5000.0)
                a = rng.uniform(0, 2 * math.pi)
                w = self.peak_width_m.draw(rng)
                if r - 2.0 * w >= self.min_peak_distance_to_runway_m * 0.5:   # its flank stays clear too
                    peaks.append({"x_m": r * math.cos(a), "y_m": r * math.sin(a),
                                  "height_m": self.peak_height_m.draw(rng), "sx_m": w,
                                  "sy_m": w * float(rng.uniform(0.7, 1.3))})
                    break
        for _try in range(50):              # a start high enough above the ground beneath it
            dist, bearing = self.start_distance_m.draw(rng), rng.uniform(0, 2 * math.pi)
            sx, sy = dist * math.cos(bearing), dist * math.sin(bearing)
            ground = max([0.0] + [p["height_m"] * math.exp(-((sx - p["x_m"]) / p["sx_m"]) ** 2
                                                           - ((sy - p["y_m"]) / p["sy_m"]) ** 2) for p in peaks])
            if ground + self.min_height_above_ground_m <= self.start_h_m.hi:
                break
        return runway, {"x_m": sx, "y_m": sy, "ground_m": ground}, {"kind": "gaussians", "peaks": peaks}

    def _sites(self) -> np.ndarray:
        return runway_sites(self.dem, self.min_peak_distance_to_runway_m, self.max_relief_near_runway_m,
                            self.edge_margin_m)

    def _dem_place(self, rng) -> tuple[dict, dict, dict]:
        """(runway, start (x, y and the ground beneath it), terrain) of a place on the DEM: a runway
        drawn among :func:`runway_sites`, on the ground there; the start as in a Gaussian world, and
        inside the edge margin too."""
        dem, sites = load_dem(self.dem), self._sites()
        rx, ry = sites[int(rng.integers(len(sites)))]
        rh = float(dem.elevation(rx, ry))
        runway = self._heading(rng, {"x_m": float(rx), "y_m": float(ry), "h_m": rh})
        x0, x1, y0, y1 = dem.extent
        m = self.edge_margin_m
        for _try in range(50):
            dist, bearing = self.start_distance_m.draw(rng), rng.uniform(0, 2 * math.pi)
            sx, sy = rx + dist * math.cos(bearing), ry + dist * math.sin(bearing)
            if not (x0 + m <= sx <= x1 - m and y0 + m <= sy <= y1 - m):
                continue
            ground = float(dem.elevation(sx, sy))
            if ground + self.min_height_above_ground_m <= self.start_h_m.hi:
                break
        else:
            raise CampaignError(f"[start] no start {self.start_distance_m.lo:.0f} .. {self.start_distance_m.hi:.0f} m "
                                f"from the runway at ({rx:.0f}, {ry:.0f}) m lies {m:.0f} m inside the DEM and "
                                f"{self.min_height_above_ground_m:.0f} m above its ground under "
                                f"{self.start_h_m.hi:.0f} m; lower [world] edge_margin_m or [start] distance_m, "
                                "or raise [start] h_m")
        return runway, {"x_m": float(sx), "y_m": float(sy), "ground_m": ground}, {"kind": "dem", "path": self.dem}


@functools.lru_cache(maxsize=4)
def load_dem(path: str):
    """The campaign's DEM (:meth:`planner.terrain.GridTerrain.load`), loaded once per process."""
    from planner.terrain import GridTerrain

    try:
        return GridTerrain.load(path)
    except (OSError, ValueError) as exc:
        raise CampaignError(f"[world] dem: cannot load {path!r}: {exc}") from None


@functools.lru_cache(maxsize=16)
def runway_sites(path: str, radius_m: float, relief_m: float, margin_m: float) -> np.ndarray:
    """The DEM's nodes (north, east [m], k x 2) that can be a campaign's runway: on land (above the
    0 m that sea is floored at), at least ``margin_m`` inside the DEM, with no terrain within
    ``radius_m`` more than ``relief_m`` above them (the nodes' maximum over a disc)."""
    from scipy.ndimage import maximum_filter

    dem = load_dem(path)
    dx, dy = np.diff(dem.x).mean(), np.diff(dem.y).mean()
    ki, kj = int(radius_m // dx), int(radius_m // dy)
    I, J = np.mgrid[-ki: ki + 1, -kj: kj + 1]
    disc = (I * dx) ** 2 + (J * dy) ** 2 <= radius_m ** 2
    highest = maximum_filter(dem.z, footprint=disc, mode="nearest")
    X, Y = np.meshgrid(dem.x, dem.y, indexing="ij")
    x0, x1, y0, y1 = dem.extent
    ok = ((dem.z > 0.0) & (highest - dem.z <= relief_m)
          & (X >= x0 + margin_m) & (X <= x1 - margin_m) & (Y >= y0 + margin_m) & (Y <= y1 - margin_m))
    if not ok.any():
        raise CampaignError(f"[world] no node of the DEM {path!r} is a runway site: none on land {margin_m:.0f} m "
                            f"inside it with the terrain within {radius_m:.0f} m at most {relief_m:.0f} m above it; "
                            "raise max_relief_near_runway_m, or lower edge_margin_m or min_peak_distance_to_runway_m")
    return np.c_[X[ok], Y[ok]]


def run_case(scenario: dict) -> dict:
    """Fly one case; returns its row (never raises: a program error is a row too)."""
    t0 = time.perf_counter()
    f = scenario["failure"]
    row = {"case": scenario["name"], "kind": f["kind"], "degree_deg": f.get("degree_deg", f.get("case")),
           "estimate_error_deg": f.get("estimate_error_deg", 0.0),
           "wind_speed_mps": scenario["wind"]["speed_mps"], "wind_from_deg": scenario["wind"]["from_deg"],
           "turbulence": scenario["turbulence"]["level"], **{f"dispersion_{k}": v for k, v in
                                                             scenario["dispersion"].items()},
           "start_x_m": scenario["start"]["x_m"], "start_y_m": scenario["start"]["y_m"],
           "start_h_m": scenario["start"]["h_m"], "start_V_mps": scenario["start"]["V_mps"],
           "runway_heading_deg": scenario["runway"].get("heading_deg"),
           **{f"runway_{k}": scenario["runway"][k] for k in ("x_m", "y_m", "h_m")},
           "peaks": len(scenario["terrain"]["peaks"]) if "peaks" in scenario["terrain"] else None}
    try:
        from envelope.estimator import EstimatorError
        from models.aircraft import load as load_aircraft
        from planner.inflight import fly_from_failure
        from planner.scenario import Scenario, ScenarioError

        try:
            sc = Scenario.from_dict(scenario)
            from planner.plan import load_estimator, planning_estimator

            est = load_estimator(sc)
        except (ScenarioError, EstimatorError) as exc:
            row.update(verdict_class="no safe trajectory", reason=f"outside what is covered: {exc}", cause="coverage")
            return {**row, "wall_s": time.perf_counter() - t0}
        res = fly_from_failure(sc, planning_estimator(sc, est), load_aircraft(sc.aircraft))
        s = res.summary
        worst = None
        if res.flight is not None and res.verdict == "unsafe":   # where it first went wrong (else where it ended)
            t_event = s.get("sim_first_event_s")
            i = len(res.flight.t) - 1 if t_event is None else int(np.searchsorted(res.flight.t, t_event))
            worst = (float(res.flight.x[i]), float(res.flight.y[i]))
        td = s.get("sim_touchdown_error_m") or {}
        ledger = s.get("solves") or {"by_role": {}, "slowest": None}
        slowest = ledger["slowest"] or {}
        pre = s.get("prebuilt") or {}
        row.update(verdict_class=res.verdict, reason=res.reason, cause=res.cause,
                   prebuild_s=pre.get("seconds"), prebuilt_nlps=pre.get("nlps"),
                   nlps_built_after_failure=s.get("nlps_built_after_failure"),
                   time_to_first_command_ms=s.get("time_to_first_command_ms"),
                   planning_latency_s=s.get("planning_latency_s"), planning_wall_s=s.get("planning_wall_s"),
                   planning_cpu_s=s.get("planning_cpu_s"),
                   solves=sum(r["solves"] for r in ledger["by_role"].values()),
                   solves_failed=sum(r["failed"] for r in ledger["by_role"].values()),
                   slowest_solve_role=slowest.get("role"), slowest_solve_cpu_s=slowest.get("cpu_s"),
                   slowest_solve_status=slowest.get("status"),
                   replans=s.get("replans"),
                   segments=s.get("segments"), sim_min_clearance_m=s.get("sim_min_clearance_m"),
                   sim_max_tracking_error_m=s.get("sim_max_tracking_error_m"),
                   sim_max_alpha_deg=s.get("sim_max_alpha_deg"), sim_max_phi_deg=s.get("sim_max_phi_deg"),
                   sim_max_bank_error_deg=s.get("sim_max_bank_error_deg"),
                   sim_max_bank_error_at_s=s.get("sim_max_bank_error_at_s"),
                   sim_bank_correction_clipped_s=s.get("sim_bank_correction_clipped_s"),
                   sim_limit_exceedances="; ".join(s.get("sim_limit_exceedances", [])),
                   touchdown_along_m=td.get("along"), touchdown_lateral_m=td.get("lateral"),
                   touchdown_speed_mps=s.get("sim_touchdown_speed_mps"),
                   touchdown_sink_mps=s.get("sim_touchdown_sink_mps"),
                   touchdown_bank_deg=s.get("sim_touchdown_bank_deg"),
                   worst_x_m=None if worst is None else worst[0], worst_y_m=None if worst is None else worst[1])
    except Exception as exc:                      # a program error: recorded, never hidden
        import traceback

        row.update(verdict_class="error", reason=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=8))
    return {**row, "wall_s": time.perf_counter() - t0}


def _case_in_process(scenario: dict, path: str) -> None:
    row = run_case(scenario)
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(row, default=float))
    os.replace(tmp, path)


def _serve_cases(conn, fly) -> None:
    """A case worker's loop: for each case sent, say it has started (its timeout counts from
    then, not from the worker's start-up), ``fly`` it (it writes the case's row) and say it is
    done; until told to stop."""
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        i, scenario, path = job
        conn.send(("started", i))
        fly(scenario, path)
        conn.send(("done", i))


class _CaseWorker:
    """A spawned process that flies cases one after another, so that what one case built serves
    the next: the planner's NLPs are shared by structure (planner.ocp; a Gaussian world's numbers
    are parameters, planner.world), and the modules, tables and estimator are loaded once. A case
    is flown exactly as in a fresh process (tests/test_world.py: a plan on NLPs built for another
    world is the plan on its own). A worker past a case's timeout is killed, and another started.
    ``fly(scenario, path)``: what flies a case and writes its row (a module's function).
    A case's timeout counts from the moment the worker takes it up, so that a spawned worker's
    start-up (its imports, longer on a loaded machine) is not charged to the case; a worker that
    has not taken its case up within ``STARTUP_S`` is as hung as one past the case's timeout."""

    STARTUP_S = 120.0

    def __init__(self, ctx, fly):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve_cases, args=(child, fly), daemon=True)
        self.process.start()
        child.close()
        self.case: int | None = None
        self.sent = 0.0
        self.started: float | None = None

    def send(self, i: int, scenario: dict, path: Path) -> None:
        self.conn.send((i, scenario, str(path)))
        self.case, self.sent, self.started = i, time.monotonic(), None

    def done(self) -> bool:
        """Whether the case sent has been answered (its row written); notes when it was taken up."""
        try:
            while self.conn.poll():
                what, _ = self.conn.recv()
                if what == "started":
                    self.started = time.monotonic()
                else:
                    self.case = None
                    return True
        except (EOFError, OSError):
            pass
        return False

    def overdue(self, timeout_s: float) -> bool:
        """Whether the case has run past ``timeout_s`` since it was taken up (or has not been
        taken up within ``STARTUP_S`` of being sent)."""
        now = time.monotonic()
        if self.started is None:
            return now - self.sent > max(self.STARTUP_S, timeout_s)
        return now - self.started > timeout_s

    def kill(self) -> None:
        self.process.kill()
        self.process.join()
        self.conn.close()


def _run_local(camp: Campaign, todo: list[int], cases_dir: Path, workers: int, bar, fly=_case_in_process) -> None:
    """The cases on at most ``workers`` case workers (spawned processes, :class:`_CaseWorker`),
    each case killed with its worker at its timeout (a hang inside a solver cannot be
    interrupted any other way) and a process that dies recorded as a program error."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    pool: list[_CaseWorker] = []
    queue = list(todo)

    def finish(w: _CaseWorker, row: dict | None) -> None:
        if row is not None:
            _write_row(cases_dir, w.case, {"case": f"case-{w.case:05d}", **row})
        w.case = None
        bar.update(1)

    try:
        while queue or any(w.case is not None for w in pool):
            while len(pool) < min(workers, len(pool) + len(queue)):
                pool.append(_CaseWorker(ctx, fly))
            for k, w in enumerate(pool):
                if w.case is None and queue:
                    if not w.process.is_alive():            # gone while idle: another in its place
                        w.kill()
                        pool[k] = w = _CaseWorker(ctx, fly)
                    i = queue.pop(0)
                    w.send(i, camp.scenario(i), _case_path(cases_dir, i))
            time.sleep(0.2)
            for k, w in enumerate(pool):
                if w.case is None:
                    continue
                i = w.case
                if w.done():
                    bar.update(1)
                elif not w.process.is_alive():
                    w.kill()
                    finish(w, None if _case_path(cases_dir, i).is_file() else
                           {"verdict_class": "error", "reason": f"the case process died (exit {w.process.exitcode})"})
                    pool[k] = _CaseWorker(ctx, fly)
                elif w.overdue(camp.timeout_s):
                    w.kill()
                    finish(w, {"verdict_class": "timeout", "reason": f"no answer within {camp.timeout_s:g} s"})
                    pool[k] = _CaseWorker(ctx, fly)
        for w in pool:
            if w.process.is_alive():
                w.conn.send(None)
    finally:
        for w in pool:
            w.kill()


def _run_dask(address: str, camp: Campaign, todo: list[int], cases_dir: Path, bar) -> None:
    from distributed import Client, as_completed
    from distributed import TimeoutError as DaskTimeout

    with Client(address) as client:
        futures = {client.submit(run_case, camp.scenario(i), pure=False, key=f"mc-{camp.seed}-{i}-{os.getpid()}"): i
                   for i in todo}
        t0 = time.monotonic()
        try:
            for fut in as_completed(list(futures), timeout=camp.timeout_s * max(1, len(todo))):
                _write_row(cases_dir, futures[fut], fut.result())
                bar.update(1)
        except DaskTimeout:
            for fut, i in futures.items():
                if not _case_path(cases_dir, i).is_file():
                    fut.cancel()
                    _write_row(cases_dir, i, {"case": f"case-{i:05d}", "verdict_class": "timeout",
                                              "reason": f"no answer after {time.monotonic() - t0:.0f} s"})


def _case_path(d: Path, i: int) -> Path:
    return d / f"case-{i:05d}.json"


def write_scenarios(camp: Campaign, n: int, d: Path, config: Path) -> None:
    """Case ``i``'s scenario as ``d/case-NNNNN.toml`` for each of the first ``n`` cases, where it is
    not there yet (a resumed campaign's are the same: its digest is): what
    ``python -m pipelines.emergency --scenario`` flies as the campaign flew it."""
    import tomli_w

    d.mkdir(exist_ok=True)
    for i in range(n):
        path = d / f"case-{i:05d}.toml"
        if path.is_file():
            continue
        scenario = json.loads(json.dumps(camp.scenario(i), default=float))       # plain types for TOML
        head = (f"# case {i} of the Monte Carlo campaign {config} (digest {camp.digest()[:12]}), as the campaign\n"
                f"# flies it; fly it alone: python -m pipelines.emergency --scenario {path}\n")
        tmp = path.with_suffix(".tmp")
        tmp.write_text(head + tomli_w.dumps(scenario))
        os.replace(tmp, path)


def _write_row(d: Path, i: int, row: dict) -> None:
    tmp = _case_path(d, i).with_suffix(".tmp")
    tmp.write_text(json.dumps(row, default=float))
    os.replace(tmp, _case_path(d, i))


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % by default). It always holds k/n:
    at k = n its upper end is 1 exactly (in floating point it came out 1 - 1e-16, below the rate)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (min(p, max(0.0, mid - half)), max(p, min(1.0, mid + half)))


def summarise(rows: list[dict], camp: Campaign, n_cases: int) -> dict:
    """The campaign's counts. ``success_rate`` is over every case; ``success_rate_with_hold`` over
    the cases not refused before any planning (planner.result.BEFORE_PLANNING: the failure left no
    steady manoeuvre safe to hold, the start is not flyable, or it is not covered), the rate at
    which the planner and the flight deliver where the aircraft could be helped at all."""
    count = {c: sum(r.get("verdict_class") == c for r in rows) for c in (*CLASSES, "error", "timeout")}
    k, n = count["flown safely"], len(rows)
    causes = {c: sum(r.get("verdict_class") == "no safe trajectory" and r.get("cause") == c for r in rows)
              for c in REFUSAL_CAUSES}
    unclassified = count["no safe trajectory"] - sum(causes.values())   # rows from before causes were recorded
    n_hold = n - sum(causes[c] for c in BEFORE_PLANNING)       # an unclassified refusal stays in: conservative
    reasons: dict[str, int] = {}
    for r in rows:
        if r.get("verdict_class") != "flown safely":
            reason = str(r.get("reason"))
            key = reason if reason.startswith(str(r.get("verdict_class"))) else f"{r.get('verdict_class')}: {reason}"
            key = key[:120]
            reasons[key] = reasons.get(key, 0) + 1
    arrived = [r for r in rows if r.get("verdict_class") == "flown safely" and r.get("touchdown_sink_mps") is not None]

    def spread(key: str, f=float) -> list[float] | None:
        v = [f(r[key]) for r in arrived if r.get(key) is not None]
        return [min(v), float(np.median(v)), max(v)] if v else None

    return {"cases": n, "planned_cases": n_cases, "flown_safely": k, "no_safe_trajectory": count["no safe trajectory"],
            "unsafe": count["unsafe"], "errors": count["error"], "timeouts": count["timeout"],
            "success_rate": k / n if n else 0.0, "success_rate_ci": list(wilson(k, n)),
            "refusal_causes": {c: v for c, v in causes.items() if v}, "refusals_without_cause": unclassified,
            "cases_with_hold": n_hold, "success_rate_with_hold": k / n_hold if n_hold else 0.0,
            "success_rate_with_hold_ci": list(wilson(k, n_hold)),
            "reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])), "seed": camp.seed,
            "arrival": {"cases": len(arrived), "sink_mps": spread("touchdown_sink_mps"),
                        "bank_abs_deg": spread("touchdown_bank_deg", lambda b: abs(float(b))),
                        "speed_mps": spread("touchdown_speed_mps"),
                        "note": "min, median, max over the cases flown safely: the state at the runway's elevation; "
                                "no flare or landing is modelled (docs/guarantees.md)"},
            "config": json.loads(json.dumps(asdict(camp), default=str)),
            "criteria": "flown safely: clearance >= the scenario's (609.6 m) outside the approach zone, alpha <= "
                        "10.5 deg, |phi| <= 30 deg, surfaces within travel, touchdown within 50 m of the centreline "
                        "and 150 m of the threshold"}


def figures(df, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"flown safely": "C2", "no safe trajectory": "C1", "unsafe": "C3", "error": "k", "timeout": "C7"}
    paths = []
    # the refusals in two: those before any planning (nothing safe to hold, or not covered) and the rest
    cause = df["cause"] if "cause" in df else df.verdict_class.map(lambda _: None)
    early = (df.verdict_class == "no safe trajectory") & cause.isin(BEFORE_PLANNING)
    bars = {"flown safely": df.verdict_class == "flown safely",
            "no safe trajectory, before planning": early,
            "no safe trajectory, planning": (df.verdict_class == "no safe trajectory") & ~early,
            **{c: df.verdict_class == c for c in ("unsafe", "error", "timeout")}}
    shade = {**colors, "no safe trajectory, before planning": "navajowhite", "no safe trajectory, planning": "C1"}
    damage = "kind" in df and bool((df["kind"] == "damage").all())
    failure_axis = (np.arange(0.5, 7.0), "NASA damage case") if damage else (np.arange(-25, 26, 5), "jam [deg]")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, col, bins, label in ((axes[0], "degree_deg", *failure_axis),
                                 (axes[1], "wind_speed_mps", np.arange(0, 12, 2), "wind [m/s]")):
        bottom = np.zeros(len(bins) - 1)
        for c, sel in bars.items():
            h, _ = np.histogram(df.loc[sel, col].astype(float), bins)
            ax.bar(bins[:-1], h, width=np.diff(bins), bottom=bottom, align="edge", color=shade[c], label=c,
                   edgecolor="white")
            bottom += h
        ax.set(xlabel=label, ylabel="cases")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"verdicts by {'damage case' if damage else 'jam angle'} and by wind")
    p = out / "verdicts.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(figsize=(7, 7))
    # relative to each case's runway (a Gaussian world's is at the origin; rows before the runway's
    # position was a column had it there)
    north = df.runway_x_m.fillna(0.0) if "runway_x_m" in df else 0.0
    east = df.runway_y_m.fillna(0.0) if "runway_y_m" in df else 0.0
    for c, color in colors.items():
        sel = df.verdict_class == c
        ax.scatter((df.start_y_m - east)[sel] / 1e3, (df.start_x_m - north)[sel] / 1e3, s=14, color=color,
                   label=f"start, {c}")
    if "worst_x_m" in df:
        bad = df.worst_x_m.notna()
        ax.scatter((df.worst_y_m - east)[bad] / 1e3, (df.worst_x_m - north)[bad] / 1e3, marker="x", color="C3",
                   label="unsafe: where it first went wrong")
    ax.plot(0, 0, "ks", label="runway")
    ax.set(xlabel="east of the runway [km]", ylabel="north of the runway [km]", aspect="equal",
           title="where the cases started, and where unsafe ones went wrong")
    ax.legend(fontsize=7)
    p = out / "map.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, col, label, lo, hi in ((axes[0], "sim_min_clearance_m", "flown minimum clearance [m]", -1e3, 1e4),
                                   (axes[1], "sim_max_tracking_error_m", "maximum tracking error [m]", 0.0, 1e4)):
        if col in df:
            v = df[col].dropna().astype(float).to_numpy()
            # a diverged flight's figures are not finite or absurd: shown at the edge of the axis
            v = np.clip(v[np.isfinite(v)], lo, hi)
            if len(v):
                ax.hist(v, bins=np.linspace(min(v.min(), hi - 1.0), max(v.max(), v.min() + 1.0), 31), color="C0")
        ax.set(xlabel=label, ylabel="cases")
    axes[0].axvline(609.6, color="C3", ls="--")
    p = out / "distributions.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.montecarlo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cases", type=int, help="run the first N cases of the campaign")
    ap.add_argument("--seed", type=int, help="reseed the campaign")
    ap.add_argument("--planning-latency-s", type=float, metavar="S", help="charge every solve S seconds "
                    "instead of its measured time ([campaign] planning_latency_s): verdicts that do not depend "
                    "on the machine's load")
    ap.add_argument("--resolve-diverged-guides", action="store_true", help="every case with [planner] "
                    "resolve_diverged_guides = true ([campaign] resolve_diverged_guides)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes (default: one per core)")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler to run the cases on")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from models.outputs import MARKER, OutputError, check_output_dir, sigterm_as_interrupt

    if args.cases is not None and args.cases < 1:
        ap.error("--cases must be >= 1")
    if args.workers < 1:
        ap.error("--workers must be >= 1")
    try:
        camp = Campaign.load(args.config)
        if args.seed is not None:
            camp = Campaign(**{**camp.__dict__, "seed": V.integer("", "--seed", args.seed, CampaignError, 0,
                                                                   2**32 - 1)})
        if args.planning_latency_s is not None:
            camp = Campaign(**{**camp.__dict__, "planning_latency_s": V.number(
                "", "--planning-latency-s", args.planning_latency_s, CampaignError, 0.0, 600.0)})
        if args.resolve_diverged_guides:
            camp = Campaign(**{**camp.__dict__, "resolve_diverged_guides": True})
        out = check_output_dir(args.out)
        out.mkdir(parents=True, exist_ok=True)
        stamp = out / "campaign.json"
        if stamp.is_file() and json.loads(stamp.read_text()).get("digest") != camp.digest():
            raise CampaignError(f"{out} holds a campaign of another configuration or seed; choose a new --out")
        (out / MARKER).write_text("written by mfeplan; a later run may replace this directory\n")
        stamp.write_text(json.dumps({"digest": camp.digest(), "config": json.loads(json.dumps(asdict(camp),
                                                                                               default=str))}))
    except (CampaignError, OutputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    from tqdm import tqdm

    n = min(args.cases or camp.cases, camp.cases) if args.cases else camp.cases
    write_scenarios(camp, n, out / "scenarios", args.config)
    cases_dir = out / "cases"
    cases_dir.mkdir(exist_ok=True)
    todo = [i for i in range(n) if not _case_path(cases_dir, i).is_file()]
    bar = tqdm(total=n, initial=n - len(todo), unit="case", disable=args.no_progress, file=sys.stderr)
    try:
        with sigterm_as_interrupt():        # SIGTERM as Ctrl-C: the cases' processes are killed, none left running
            if todo:
                if args.scheduler:
                    _run_dask(args.scheduler, camp, todo, cases_dir, bar)
                else:
                    _run_local(camp, todo, cases_dir, args.workers, bar)
    except KeyboardInterrupt:
        bar.close()
        done = sum(_case_path(cases_dir, i).is_file() for i in range(n))
        print(f"\ninterrupted: {done} of {n} cases are saved in {cases_dir}; run the same command to finish",
              file=sys.stderr)
        return ExitCode.INTERRUPTED
    bar.close()
    import pandas as pd

    rows = [json.loads(_case_path(cases_dir, i).read_text()) for i in range(n)]
    df = pd.DataFrame([{k: v for k, v in r.items() if k != "traceback"} for r in rows])
    df.to_csv(out / "cases.csv", index=False)
    summary = summarise(rows, camp, n)
    summary["figures"] = [p.name for p in figures(df, out)]
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    lo, hi = summary["success_rate_ci"]
    print(f"cases={summary['cases']} flown_safely={summary['flown_safely']} no_safe_trajectory="
          f"{summary['no_safe_trajectory']} unsafe={summary['unsafe']} errors={summary['errors']} "
          f"timeouts={summary['timeouts']} success_rate={summary['success_rate']:.3f} ci=[{lo:.3f}, {hi:.3f}] "
          f"cases_with_hold={summary['cases_with_hold']} success_rate_with_hold="
          f"{summary['success_rate_with_hold']:.3f} -> {out}")
    return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
