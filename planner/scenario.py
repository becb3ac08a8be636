"""Planning scenarios as TOML files (``scenarios/*.toml``), validated into frozen values.

Positions are in the frame of :mod:`planner.frame`: x north, y east [m], heading clockwise from
north. Sections: ``[failure]`` kind, degree_deg; ``[start]`` x_m, y_m, h_m, heading_deg, V_mps;
``[runway]`` x_m, y_m, h_m, optional heading_deg; ``[terrain]`` kind = "gaussians" (peaks:
x_m, y_m, height_m, sx_m, sy_m; base_m) or "dem" (path: .npz/.tif or sample:NAME; outside =
"refuse" (default) or "sea-level"), clearance_m, approach_radius_m; ``[planner]`` mode,
continuation, degree, segment_drop_m, segment_nodes, frozen_envelope, flight_margin, control_reserve
(the envelope whose trims keep that fraction of every working control's travel: 0.15 by default,
0 for the plain MFE; a shipped estimator must have learned it).

Every key is validated once, here: its type (a number is never a boolean or a string, a count
never a float), its range, and unknown keys in any section are errors naming the key.

How it is flown (the in-flight co-simulation, :mod:`planner.inflight`): ``[start]`` gamma_deg,
turn_rate_degps (the steady manoeuvre before the failure, default 0); ``[failure]``
estimate_error_deg (the planner plans for degree + error); ``[wind]`` speed_mps, from_deg,
shear_mps_per_km (known to the planner); ``[turbulence]`` level = none | light | moderate |
severe (Dryden, unknown to the planner), scaling = dynamic | none (Froude-scaled to the 5.5 %
model, or full-scale intensities on the model); ``[dispersion]`` longitudinal, lateral, control (model
error of the flown aircraft, relative); ``[flight]`` planning_latency_s (default: the measured
wall time), hold_s, replan_error_m, seed.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from models import values as V
from models.limits import CONTROL_RESERVE
from planner.disturbances import LEVELS, SCALINGS, Dispersion, Turbulence, Wind
from planner.ocp import Runway, State
from planner.terrain import (APPROACH_RADIUS_M, CLEARANCE_M, OUTSIDE_POLICIES, Clearance, GaussianTerrain,
                             GridTerrain, Peak)

DEG = math.pi / 180
SECTIONS = ("name", "failure", "start", "runway", "terrain", "planner", "wind", "turbulence", "dispersion",
            "flight")
PEAK_KEYS = ("x_m", "y_m", "height_m", "sx_m", "sy_m")
ALTITUDE_RANGE_M = (-500.0, 11_000.0)   # the model's atmosphere (SPEC §8: troposphere, clamped above 11 km)
POSITION_LIMIT_M = 2_000_000.0          # the flat-earth local frame is meaningless farther out
V_MAX_MPS = 350.0                       # beyond any airliner's speed; the envelope check follows at planning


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
    trim_alpha_margin_deg: float = 0.0   # > 0: plan no slower than trim alpha = 10.5 deg (the limit) - this
    flight_margin: float = 0.03   # inward offset of the planning envelope (normalised by the database's
                                  # V and psidot ranges: 0.03 = 2.2 m/s, 0.84 deg/s): the tracking headroom
    control_reserve: float = CONTROL_RESERVE   # plan in the envelope whose trims keep this fraction of every
                                               # working control's travel (models.limits); 0 = the plain MFE


@dataclass(frozen=True)
class FlightOptions:
    """How the plan is flown after the failure (``[flight]``)."""

    planning_latency_s: float | None = None   # None: charge the measured wall time of every solve
    hold_s: float = 5.0                      # the first plan starts this long after the failure
    replan_error_m: float = 150.0            # a segment is re-planned early past this tracking error
    seed: int = 0                            # turbulence noise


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
    gamma0: float = 0.0                      # [rad] the flight-path angle before the failure
    turn_rate0: float = 0.0                  # [rad/s] the turn rate before the failure
    estimate_error_deg: float = 0.0          # the planner plans for degree + this; the aircraft flies degree
    wind: Wind = field(default_factory=Wind)
    turbulence: Turbulence = field(default_factory=Turbulence)
    dispersion: Dispersion = field(default_factory=Dispersion)
    flight: FlightOptions = field(default_factory=FlightOptions)

    @property
    def planned_degree_deg(self) -> float:
        return self.failure_degree_deg + self.estimate_error_deg

    @property
    def failure_label(self) -> str:
        return f"{self.failure_kind}-jam:{self.failure_degree_deg:g}"

    @classmethod
    def load(cls, path: str | Path) -> "Scenario":
        path = Path(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise ScenarioError(f"scenario file {path} not found") from None
        except IsADirectoryError:
            raise ScenarioError(f"scenario {path} is a directory; give a .toml file") from None
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario {path}: {exc.strerror}") from None
        try:
            d = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise ScenarioError(f"{path} is not UTF-8 text; a scenario is a TOML file") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{path} is not valid TOML: {exc}") from None
        try:
            return cls.from_dict(d, path.stem)
        except ScenarioError as exc:
            raise ScenarioError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, d: dict, default_name: str = "scenario") -> "Scenario":
        E = ScenarioError
        V.table("", d, SECTIONS, E, required=("failure", "start", "runway", "terrain"))
        f = V.table("failure", d["failure"], ("kind", "degree_deg", "estimate_error_deg"), E,
                    required=("degree_deg",))
        s = V.table("start", d["start"], ("x_m", "y_m", "h_m", "heading_deg", "V_mps", "gamma_deg",
                                          "turn_rate_degps"), E, required=("x_m", "y_m", "h_m"))
        wd = V.table("wind", d.get("wind", {}), ("speed_mps", "from_deg", "shear_mps_per_km"), E)
        tb = V.table("turbulence", d.get("turbulence", {}), ("level", "scaling"), E)
        dp = V.table("dispersion", d.get("dispersion", {}), ("longitudinal", "lateral", "control"), E)
        fo = V.table("flight", d.get("flight", {}), FlightOptions.__dataclass_fields__, E)
        r = V.table("runway", d["runway"], ("x_m", "y_m", "h_m", "heading_deg"), E, required=("x_m", "y_m", "h_m"))
        t = V.table("terrain", d["terrain"], ("kind", "peaks", "base_m", "path", "outside", "clearance_m",
                                              "approach_radius_m"), E, required=("kind",))
        p = V.table("planner", d.get("planner", {}), PlannerOptions.__dataclass_fields__, E)
        pos = {"lo": -POSITION_LIMIT_M, "hi": POSITION_LIMIT_M}
        start = State(V.number("start", "x_m", s["x_m"], E, **pos), V.number("start", "y_m", s["y_m"], E, **pos),
                      V.number("start", "h_m", s["h_m"], E, *ALTITUDE_RANGE_M),
                      V.number("start", "heading_deg", s.get("heading_deg", 0.0), E, -360, 360) * DEG)
        V0 = V.number("start", "V_mps", s.get("V_mps", 60.0), E, 0.0, V_MAX_MPS, lo_open=True)
        hd = r.get("heading_deg")
        runway = Runway(V.number("runway", "x_m", r["x_m"], E, **pos), V.number("runway", "y_m", r["y_m"], E, **pos),
                        V.number("runway", "h_m", r["h_m"], E, *ALTITUDE_RANGE_M),
                        None if hd is None else V.number("runway", "heading_deg", hd, E, -360, 360) * DEG)
        clearance = Clearance(V.number("terrain", "clearance_m", t.get("clearance_m", CLEARANCE_M), E, 0.0, 5000.0),
                              (runway.x, runway.y),
                              V.number("terrain", "approach_radius_m", t.get("approach_radius_m", APPROACH_RADIUS_M),
                                       E, 0.0, 200_000.0, lo_open=True))
        kind = V.choice("terrain", "kind", t["kind"], ("gaussians", "dem"), E)
        only = {"gaussians": ("peaks", "base_m"), "dem": ("path", "outside")}
        wrong = sorted(k for k in only["dem" if kind == "gaussians" else "gaussians"] if k in t)
        if wrong:
            raise E(f"[terrain] key(s) {wrong} do not apply to kind = {kind!r}")
        if kind == "gaussians":
            peaks_in = t.get("peaks", [])
            if not isinstance(peaks_in, list):
                raise E(f"[terrain] peaks must be a list of tables, got {peaks_in!r}")
            peaks = []
            for i, q in enumerate(peaks_in):
                sec = f"terrain.peaks[{i}]"
                q = V.table(sec, q, PEAK_KEYS, E, required=PEAK_KEYS)
                peaks.append(Peak(V.number(sec, "x_m", q["x_m"], E, **pos), V.number(sec, "y_m", q["y_m"], E, **pos),
                                  V.number(sec, "height_m", q["height_m"], E, 0.0, ALTITUDE_RANGE_M[1]),
                                  V.number(sec, "sx_m", q["sx_m"], E, 0.0, lo_open=True),
                                  V.number(sec, "sy_m", q["sy_m"], E, 0.0, lo_open=True)))
            terrain = GaussianTerrain(tuple(peaks), V.number("terrain", "base_m", t.get("base_m", 0.0), E,
                                                             *ALTITUDE_RANGE_M))
        else:
            path = V.text("terrain", "path", t.get("path"), E)
            outside = V.choice("terrain", "outside", t.get("outside", "refuse"), OUTSIDE_POLICIES, E)
            try:
                terrain = GridTerrain.load(path).with_outside(outside)
            except (OSError, ValueError) as exc:
                raise E(f"[terrain] cannot load DEM {path!r}: {exc}") from None
        cont = p.get("continuation", PlannerOptions.continuation)
        if not isinstance(cont, (list, tuple)) or not cont:
            raise E(f"[planner] continuation must be a non-empty list of node counts, got {cont!r}")
        cont = tuple(V.integer("planner", f"continuation[{i}]", n, E, 2, 2000) for i, n in enumerate(cont))
        if any(b <= a for a, b in zip(cont, cont[1:])):
            raise E(f"[planner] continuation must increase, got {list(cont)}")
        dflt = PlannerOptions()
        opts = PlannerOptions(
            V.choice("planner", "mode", p.get("mode", dflt.mode), ("piecewise", "one-piece"), E), cont,
            V.integer("planner", "degree", p.get("degree", dflt.degree), E, 1, 10),
            V.number("planner", "segment_drop_m", p.get("segment_drop_m", dflt.segment_drop_m), E, 10.0, 5000.0),
            V.integer("planner", "segment_nodes", p.get("segment_nodes", dflt.segment_nodes), E, 2, 50),
            V.boolean("planner", "frozen_envelope", p.get("frozen_envelope", dflt.frozen_envelope), E),
            V.number("planner", "trim_alpha_margin_deg", p.get("trim_alpha_margin_deg", dflt.trim_alpha_margin_deg),
                     E, 0.0, 8.0),
            V.number("planner", "flight_margin", p.get("flight_margin", dflt.flight_margin), E, 0.0, 0.2,
                     hi_open=True),
            control_reserve=V.number("planner", "control_reserve", p.get("control_reserve", dflt.control_reserve),
                                     E, 0.0, 0.45))
        name = V.text("", "name", d.get("name", default_name), E)
        wind = Wind(V.number("wind", "speed_mps", wd.get("speed_mps", 0.0), E, 0.0, 50.0),
                    V.number("wind", "from_deg", wd.get("from_deg", 0.0), E, -360.0, 360.0),
                    V.number("wind", "shear_mps_per_km", wd.get("shear_mps_per_km", 0.0), E, -10.0, 10.0))
        turb = Turbulence(V.choice("turbulence", "level", tb.get("level", "none"), LEVELS, E),
                          scaling=V.choice("turbulence", "scaling", tb.get("scaling", "dynamic"), SCALINGS, E))
        disp = Dispersion(*(V.number("dispersion", k, dp.get(k, 0.0), E, -0.5, 0.5)
                            for k in ("longitudinal", "lateral", "control")))
        lat = fo.get("planning_latency_s")
        flight = FlightOptions(None if lat is None else V.number("flight", "planning_latency_s", lat, E, 0.0, 600.0),
                               V.number("flight", "hold_s", fo.get("hold_s", 5.0), E, 0.5, 120.0),
                               V.number("flight", "replan_error_m", fo.get("replan_error_m", 150.0), E, 10.0,
                                        5000.0),
                               V.integer("flight", "seed", fo.get("seed", 0), E, 0, 2**32 - 1))
        turb = Turbulence(turb.level, flight.seed, turb.scaling)
        sc = cls(name, V.text("failure", "kind", f.get("kind", "rudder"), E),
                 V.number("failure", "degree_deg", f["degree_deg"], E), start, V0, runway, terrain, clearance, opts,
                 V.number("start", "gamma_deg", s.get("gamma_deg", 0.0), E, -10.0, 10.0) * DEG,
                 V.number("start", "turn_rate_degps", s.get("turn_rate_degps", 0.0), E, -10.0, 10.0) * DEG,
                 V.number("failure", "estimate_error_deg", f.get("estimate_error_deg", 0.0), E, -10.0, 10.0),
                 wind, turb, disp, flight)
        sc.validate()
        return sc

    def validate(self) -> None:
        from models.failures import Failure, FailureError

        try:
            Failure.jam(self.failure_kind, self.failure_degree_deg)
        except FailureError as exc:
            raise ScenarioError(f"[failure] {exc}") from None
        if isinstance(self.terrain, GridTerrain) and self.terrain.outside == "refuse":
            for what, pt in (("start", self.start), ("runway", self.runway)):
                if not self.terrain.covers(pt.x, pt.y):
                    x0, x1, y0, y1 = self.terrain.extent
                    raise ScenarioError(f"[{what}] (x_m = {pt.x:.0f}, y_m = {pt.y:.0f}) lies outside the DEM "
                                        f"(x_m north {x0:.0f} .. {x1:.0f}, y_m east {y0:.0f} .. {y1:.0f}), where "
                                        "the terrain is unknown; move it inside, or set [terrain] outside = "
                                        "\"sea-level\"")
        rw_ground = float(self.terrain.elevation(self.runway.x, self.runway.y))
        if self.runway.h < rw_ground - 1.0:
            raise ScenarioError(f"[runway] the threshold (h = {self.runway.h:.0f} m) lies inside the terrain "
                                f"({rw_ground:.0f} m there); put it on the ground")
        if self.start.h <= self.runway.h:
            raise ScenarioError("[start] the aircraft must start above the runway")
