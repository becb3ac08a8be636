"""Planning scenarios as TOML files (``scenarios/*.toml``), validated into frozen values.

Sections: ``[failure]`` kind, degree_deg; ``[start]`` x_m, y_m, h_m, heading_deg, V_mps;
``[runway]`` x_m, y_m, h_m, optional heading_deg; ``[terrain]`` kind = "gaussians" (peaks:
x_m, y_m, height_m, sx_m, sy_m; base_m) or "dem" (path: .npz/.tif or sample:NAME),
clearance_m, approach_radius_m; ``[planner]`` mode, continuation, degree, segment_drop_m,
segment_nodes, frozen_envelope.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from planner.ocp import Runway, State
from planner.terrain import APPROACH_RADIUS_M, CLEARANCE_M, Clearance, GaussianTerrain, GridTerrain, Peak

DEG = math.pi / 180


class ScenarioError(ValueError):
    """A malformed or contradictory scenario: says which key and why."""


@dataclass(frozen=True)
class PlannerOptions:
    mode: str = "piecewise"
    continuation: tuple[int, ...] = (20, 100, 200, 300, 400)
    degree: int = 4
    segment_drop_m: float = 200.0
    segment_nodes: int = 5
    frozen_envelope: bool = False
    flight_margin: float = 0.03   # inward offset of the planning envelope (normalised by the database's
                                  # V and psidot ranges: 0.03 = 2.2 m/s, 0.84 deg/s): the tracking headroom


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    failure_kind: str
    failure_degree_deg: float
    start: State
    V0: float
    runway: Runway
    terrain: object
    clearance: Clearance
    options: PlannerOptions

    @property
    def failure_label(self) -> str:
        return f"{self.failure_kind}-jam:{self.failure_degree_deg:g}"

    @classmethod
    def load(cls, path: str | Path) -> "Scenario":
        path = Path(path)
        try:
            d = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ScenarioError(f"scenario file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{path} is not valid TOML: {exc}") from None
        try:
            return cls.from_dict(d, path.stem)
        except ScenarioError as exc:
            raise ScenarioError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise ScenarioError(f"{path}: bad or missing value ({exc})") from None

    @classmethod
    def from_dict(cls, d: dict, default_name: str = "scenario") -> "Scenario":
        allowed = {"name", "failure", "start", "runway", "terrain", "planner"}
        extra = set(d) - allowed
        if extra:
            raise ScenarioError(f"unknown section(s) {sorted(extra)}; allowed: {sorted(allowed)}")
        for sec in ("failure", "start", "runway", "terrain"):
            if sec not in d:
                raise ScenarioError(f"missing section [{sec}]")
        f, s, r, t = d["failure"], d["start"], d["runway"], d["terrain"]

        def num(sec, key, v):
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise ScenarioError(f"[{sec}] {key} must be a number, got {v!r}") from None
            if not math.isfinite(x):
                raise ScenarioError(f"[{sec}] {key} must be finite, got {v!r}")
            return x

        start = State(num("start", "x_m", s["x_m"]), num("start", "y_m", s["y_m"]), num("start", "h_m", s["h_m"]),
                      num("start", "heading_deg", s.get("heading_deg", 0.0)) * DEG)
        V0 = num("start", "V_mps", s.get("V_mps", 60.0))
        if V0 <= 0:
            raise ScenarioError("[start] V_mps must be > 0")
        hd = r.get("heading_deg")
        runway = Runway(num("runway", "x_m", r["x_m"]), num("runway", "y_m", r["y_m"]), num("runway", "h_m", r["h_m"]),
                        None if hd is None else num("runway", "heading_deg", hd) * DEG)
        clearance = Clearance(num("terrain", "clearance_m", t.get("clearance_m", CLEARANCE_M)), (runway.x, runway.y),
                              num("terrain", "approach_radius_m", t.get("approach_radius_m", APPROACH_RADIUS_M)))
        kind = t.get("kind")
        if kind == "gaussians":
            peaks = tuple(Peak(num("terrain", "x_m", p["x_m"]), num("terrain", "y_m", p["y_m"]),
                               num("terrain", "height_m", p["height_m"]), num("terrain", "sx_m", p["sx_m"]),
                               num("terrain", "sy_m", p["sy_m"])) for p in t.get("peaks", []))
            if any(p.sx <= 0 or p.sy <= 0 for p in peaks):
                raise ScenarioError("[terrain] peak widths sx_m, sy_m must be > 0")
            terrain = GaussianTerrain(peaks, num("terrain", "base_m", t.get("base_m", 0.0)))
        elif kind == "dem":
            try:
                terrain = GridTerrain.load(t["path"])
            except (OSError, ValueError) as exc:
                raise ScenarioError(f"[terrain] cannot load DEM {t.get('path')!r}: {exc}") from None
        else:
            raise ScenarioError(f"[terrain] kind must be 'gaussians' or 'dem', got {kind!r}")
        p = d.get("planner", {})
        opts = PlannerOptions(str(p.get("mode", "piecewise")), tuple(int(n) for n in p.get("continuation",
                              (20, 100, 200, 300, 400))), int(p.get("degree", 4)),
                              float(p.get("segment_drop_m", 200.0)), int(p.get("segment_nodes", 5)),
                              bool(p.get("frozen_envelope", False)),
                              num("planner", "flight_margin", p.get("flight_margin", PlannerOptions.flight_margin)))
        extra = set(p) - set(PlannerOptions.__dataclass_fields__)
        if extra:
            raise ScenarioError(f"[planner] unknown key(s) {sorted(extra)}; allowed: "
                                f"{sorted(PlannerOptions.__dataclass_fields__)}")
        if not 0.0 <= opts.flight_margin < 0.2:
            raise ScenarioError(f"[planner] flight_margin must be in [0, 0.2), got {opts.flight_margin:g}")
        if opts.mode not in ("piecewise", "one-piece"):
            raise ScenarioError(f"[planner] mode must be 'piecewise' or 'one-piece', got {opts.mode!r}")
        sc = cls(str(d.get("name", default_name)), str(f.get("kind", "rudder")),
                 num("failure", "degree_deg", f["degree_deg"]), start, V0, runway, terrain, clearance, opts)
        sc.validate()
        return sc

    def validate(self) -> None:
        from models.failures import Failure, FailureError

        try:
            Failure.jam(self.failure_kind, self.failure_degree_deg)
        except FailureError as exc:
            raise ScenarioError(f"[failure] {exc}") from None
        rw_ground = float(self.terrain.elevation(self.runway.x, self.runway.y))
        if self.runway.h < rw_ground - 1.0:
            raise ScenarioError(f"[runway] the threshold (h = {self.runway.h:.0f} m) lies inside the terrain "
                                f"({rw_ground:.0f} m there); put it on the ground")
        if self.start.h <= self.runway.h:
            raise ScenarioError("[start] the aircraft must start above the runway")
