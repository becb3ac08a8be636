"""Planning scenarios as TOML files (``scenarios/*.toml``), validated into frozen values.

Positions are in the frame of :mod:`planner.frame`: x north, y east [m], heading clockwise from
north, or in WGS-84 latitude and longitude (:mod:`planner.geo`). Sections: ``[origin]`` lat_deg,
lon_deg (the local frame's geographic origin: default a geographic DEM's centre, else 0 N 0 E);
``[failure]`` kind, degree_deg (a jam), or kind = "damage" and case (NASA's case K = 1..6,
SPEC §11); ``[start]`` x_m, y_m (or lat_deg, lon_deg), h_m, heading_deg,
V_mps; ``[runway]`` x_m, y_m (or lat_deg, lon_deg), h_m (threshold elevation), optional
heading_deg (the landing direction; true heading where the position is geographic), name; or
``[[runways]]``, several candidate runways of the same keys (the main job ranks them,
:mod:`planner.sites`); ``[terrain]`` kind = "gaussians" (peaks:
x_m, y_m, height_m, sx_m, sy_m; base_m) or "dem" (path: .npz/.tif or sample:NAME; outside =
"refuse" (default) or "sea-level"), clearance_m, approach_radius_m; ``[planner]`` mode,
continuation, degree, segment_drop_m, segment_nodes, frozen_envelope, flight_margin, control_reserve
(the envelope whose trims keep that fraction of every working control's travel: 0.15 by default,
0 for the plain MFE; a shipped estimator must have learned it), tracking_buffer_m (the clearance
kept above the required on flown plans for the tracking error: 30 m by default, the GTM's),
resolve_diverged_guides (a guide solve whose multipliers diverge solved again, MUMPS pivoting for
sparsity with the monotone barrier: false by default), design_turbulence (none | light | moderate |
severe, the air the planner assumes: an aircraft whose first hold its tracking loop cannot hold in
it is refused at the failure, :mod:`planner.gust_response`; moderate by default, none turns it off).

Every key is validated once, here: its type (a number is never a boolean or a string, a count
never a float), its range, and unknown keys in any section are errors naming the key.

How it is flown (the in-flight co-simulation, :mod:`planner.inflight`): ``[start]`` gamma_deg,
turn_rate_degps (the steady manoeuvre before the failure, default 0); ``[failure]``
estimate_error_deg (the planner plans for degree + error); ``[wind]`` speed_mps, from_deg,
shear_mps_per_km (known to the planner); ``[turbulence]`` level = none | light | moderate |
severe (Dryden, unknown to the planner), scaling = dynamic | none (Froude-scaled to the 5.5 %
model, or full-scale intensities on the model); ``[dispersion]`` longitudinal, lateral, control (model
error of the flown aircraft, relative); ``[flight]`` planning_latency_s (default: the measured
wall time), hold_s, replan_error_m, seed, max_planning_wall_s (default 480: the time a
flight's planning may take in all; wall time, or with a fixed latency the process's CPU time,
:mod:`planner.allowance`), prebuild (default true: the planner's NLPs are built before the
failure, for the world, :func:`planner.plan.prebuild`; false: when first needed, after it, their
builds charged as planning time).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from models import values as V
from models.aircraft import AIRCRAFT, failure_catalogue
from models.atmosphere import H_RANGE_M
from models.failures import Failure, FailureError
from models.units import DEG
from planner.disturbances import LEVELS, SCALINGS, Dispersion, Turbulence, Wind
from planner.geo import Origin
from planner.ocp import Runway, State
from planner.options import PlannerOptions
from planner.terrain import (APPROACH_RADIUS_M, CLEARANCE_M, OUTSIDE_POLICIES, Clearance, GaussianTerrain,
                             GridTerrain, Peak)

SECTIONS = ("name", "aircraft", "origin", "failure", "start", "runway", "runways", "terrain", "planner", "wind",
            "turbulence", "dispersion", "flight")
RUNWAY_KEYS = ("name", "x_m", "y_m", "lat_deg", "lon_deg", "h_m", "heading_deg")
MAX_RUNWAYS = 8                         # candidates ranked within the first plan's deadline
PEAK_KEYS = ("x_m", "y_m", "height_m", "sx_m", "sy_m")
ALTITUDE_RANGE_M = H_RANGE_M            # the model's atmosphere (SPEC §8: troposphere, clamped above 11 km)
POSITION_LIMIT_M = 2_000_000.0          # the flat-earth local frame is meaningless farther out
V_MAX_MPS = 350.0                       # beyond any airliner's speed; the envelope check follows at planning


class ScenarioError(ValueError):
    """A malformed or contradictory scenario: says which key and why."""


def _failure_degree(kind: str, f: dict) -> float:
    """``[failure]``'s degree: the jam angle ``degree_deg`` [deg], or a damage ``case`` number."""
    E = ScenarioError
    if kind == "damage":
        if "degree_deg" in f or "case" not in f:
            raise E("[failure] kind = \"damage\" takes case = K (NASA's damage case, SPEC §11), not degree_deg")
        return float(V.integer("failure", "case", f["case"], E, 1, 99))
    if "case" in f or "degree_deg" not in f:
        raise E(f"[failure] a {kind} jam takes degree_deg (the jam angle); case is for kind = \"damage\"")
    return V.number("failure", "degree_deg", f["degree_deg"], E)


@dataclass(frozen=True)
class FlightOptions:
    """How the plan is flown after the failure (``[flight]``)."""

    planning_latency_s: float | None = None   # None: charge the measured wall time of every solve
    hold_s: float = 5.0                      # the first plan starts this long after the failure (times the
                                             # number of candidate runways: each is planned)
    replan_error_m: float = 150.0            # a segment is re-planned early past this tracking error
    seed: int = 0                            # turbulence noise
    max_planning_wall_s: float = 480.0       # the time all of a flight's planning may take: past it the
                                             # planner stops and says so (a refusal, never a hang). Wall time;
                                             # with a fixed latency the process's CPU time (planner.allowance)
    prebuild: bool = True                    # the planner's NLPs built before the failure (planner.plan.prebuild)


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
    origin: Origin = field(default_factory=Origin)   # the local frame's geographic origin
    runway_name: str = "runway"
    runways: tuple[tuple[str, Runway], ...] = ()     # every candidate (name, runway); () = just ``runway``
    aircraft: str = "gtm"                            # [aircraft] name (models.aircraft.AIRCRAFT)

    @property
    def candidates(self) -> tuple[tuple[str, Runway], ...]:
        return self.runways or ((self.runway_name, self.runway),)

    def for_runway(self, name: str) -> "Scenario":
        """The scenario planned to candidate ``name``: its runway, and the clearance's approach
        zone about its threshold."""
        rw = dict(self.candidates)[name]
        return replace(self, runway=rw, runway_name=name,
                       clearance=Clearance(self.clearance.h_cl, (rw.x, rw.y), self.clearance.approach_radius))

    @property
    def planned_degree_deg(self) -> float:
        return self.failure_degree_deg + self.estimate_error_deg

    def failure(self, planned: bool = False) -> Failure:
        """The failure the aircraft has (``planned``: the one the planner plans for, degree +
        ``estimate_error_deg``): a jam of ``failure_kind``, or NASA's damage case (its degree is its
        number, :attr:`models.failures.Failure.degree_deg`)."""
        cat = failure_catalogue(self.aircraft)
        if self.failure_kind == "damage":
            return Failure.damage(int(self.failure_degree_deg), cat)
        return Failure.jam(self.failure_kind, self.planned_degree_deg if planned else self.failure_degree_deg, cat)

    @property
    def failure_label(self) -> str:
        return self.failure().label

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
        V.table("", d, SECTIONS, E, required=("failure", "start", "terrain"))
        f = V.table("failure", d["failure"], ("kind", "degree_deg", "case", "estimate_error_deg"), E)
        s = V.table("start", d["start"], ("x_m", "y_m", "lat_deg", "lon_deg", "h_m", "heading_deg", "V_mps",
                                          "gamma_deg", "turn_rate_degps"), E, required=("h_m",))
        wd = V.table("wind", d.get("wind", {}), ("speed_mps", "from_deg", "shear_mps_per_km"), E)
        tb = V.table("turbulence", d.get("turbulence", {}), ("level", "scaling"), E)
        dp = V.table("dispersion", d.get("dispersion", {}), ("longitudinal", "lateral", "control"), E)
        fo = V.table("flight", d.get("flight", {}), FlightOptions.__dataclass_fields__, E)
        ac = V.table("aircraft", d.get("aircraft", {}), ("name",), E)
        aircraft = V.choice("aircraft", "name", ac.get("name", "gtm"), AIRCRAFT, E)
        if ("runway" in d) == ("runways" in d):
            raise E("give the landing site as [runway] or as several [[runways]], one of the two")
        t = V.table("terrain", d["terrain"], ("kind", "peaks", "base_m", "path", "outside", "clearance_m",
                                              "approach_radius_m"), E, required=("kind",))
        p = V.table("planner", d.get("planner", {}), PlannerOptions.__dataclass_fields__, E)
        given_origin = None
        if "origin" in d:
            o = V.table("origin", d["origin"], ("lat_deg", "lon_deg"), E, required=("lat_deg", "lon_deg"))
            given_origin = Origin(V.number("origin", "lat_deg", o["lat_deg"], E, -89.0, 89.0),
                                  V.number("origin", "lon_deg", o["lon_deg"], E, -360.0, 360.0))
        kind = V.choice("terrain", "kind", t["kind"], ("gaussians", "dem"), E)
        only = {"gaussians": ("peaks", "base_m"), "dem": ("path", "outside")}
        wrong = sorted(k for k in only["dem" if kind == "gaussians" else "gaussians"] if k in t)
        if wrong:
            raise E(f"[terrain] key(s) {wrong} do not apply to kind = {kind!r}")
        pos = {"lo": -POSITION_LIMIT_M, "hi": POSITION_LIMIT_M}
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
                terrain = GridTerrain.load(path, given_origin).with_outside(outside)
            except (OSError, ValueError) as exc:
                raise E(f"[terrain] cannot load DEM {path!r}: {exc}") from None
        origin = given_origin or getattr(terrain, "origin", None)

        def place(sec: str, q: dict) -> tuple[float, float, bool]:
            """(x north, y east) [m] of a section's x_m/y_m or lat_deg/lon_deg pair; geographic?"""
            local, geo = [k in q for k in ("x_m", "y_m")], [k in q for k in ("lat_deg", "lon_deg")]
            if any(local) and any(geo):
                raise E(f"[{sec}] give x_m, y_m or lat_deg, lon_deg, not both")
            if any(geo):
                if not all(geo):
                    raise E(f"[{sec}] give both lat_deg and lon_deg")
                if origin is None:
                    raise E(f"[{sec}] is given in latitude/longitude, but the local frame has no geographic "
                            "origin: add [origin] lat_deg, lon_deg (or use a geo-referenced DEM)")
                x, y = origin.to_local(V.number(sec, "lat_deg", q["lat_deg"], E, -89.0, 89.0),
                                       V.number(sec, "lon_deg", q["lon_deg"], E, -360.0, 360.0))
                x, y = float(x), float(y)
                if max(abs(x), abs(y)) > POSITION_LIMIT_M:
                    raise E(f"[{sec}] lies {max(abs(x), abs(y)) / 1e3:.0f} km from the origin: the flat-earth "
                            f"frame stops at {POSITION_LIMIT_M / 1e3:.0f} km")
                return x, y, True
            if not all(local):
                raise E(f"[{sec}] needs its position: x_m and y_m, or lat_deg and lon_deg")
            return V.number(sec, "x_m", q["x_m"], E, **pos), V.number(sec, "y_m", q["y_m"], E, **pos), False

        def heading(sec: str, q: dict, x: float, y: float, geo: bool, default=None):
            hd = q.get("heading_deg", default)
            if hd is None:
                return None
            psi = V.number(sec, "heading_deg", hd, E, -360, 360) * DEG
            if geo:        # a true heading there, in the local frame (meridian convergence)
                psi = origin.heading_to_local(q["lat_deg"], q["lon_deg"], psi)
            return psi

        sx, sy, sgeo = place("start", s)
        start = State(sx, sy, V.number("start", "h_m", s["h_m"], E, *ALTITUDE_RANGE_M),
                      heading("start", s, sx, sy, sgeo, 0.0))
        V0 = V.number("start", "V_mps", s.get("V_mps", 60.0), E, 0.0, V_MAX_MPS, lo_open=True)
        rw_in = [("runway", d["runway"])] if "runway" in d else None
        if rw_in is None:
            if not isinstance(d["runways"], list) or not d["runways"]:
                raise E("[[runways]] must be a non-empty list of runway tables")
            if len(d["runways"]) > MAX_RUNWAYS:
                raise E(f"[[runways]] lists {len(d['runways'])} candidates; at most {MAX_RUNWAYS} are ranked")
            rw_in = [(f"runways[{i}]", q) for i, q in enumerate(d["runways"])]
        candidates = []
        for i, (sec, q) in enumerate(rw_in):
            q = V.table(sec, q, RUNWAY_KEYS, E, required=("h_m",))
            x, y, geo = place(sec, q)
            name = V.text(sec, "name", q.get("name", "runway" if sec == "runway" else f"runway {i + 1}"), E)
            candidates.append((name, Runway(x, y, V.number(sec, "h_m", q["h_m"], E, *ALTITUDE_RANGE_M),
                                            heading(sec, q, x, y, geo))))
        names = [n for n, _ in candidates]
        if len(set(names)) != len(names):
            raise E(f"runway names must differ, got {names}")
        runway_name, runway = candidates[0]
        clearance = Clearance(V.number("terrain", "clearance_m", t.get("clearance_m", CLEARANCE_M), E, 0.0, 5000.0),
                              (runway.x, runway.y),
                              V.number("terrain", "approach_radius_m", t.get("approach_radius_m", APPROACH_RADIUS_M),
                                       E, 0.0, 200_000.0, lo_open=True))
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
                                     E, 0.0, 0.45),
            tracking_buffer_m=V.number("planner", "tracking_buffer_m",
                                       p.get("tracking_buffer_m", dflt.tracking_buffer_m), E, 0.0, 500.0),
            resolve_diverged_guides=V.boolean("planner", "resolve_diverged_guides",
                                              p.get("resolve_diverged_guides", dflt.resolve_diverged_guides), E),
            design_turbulence=V.choice("planner", "design_turbulence",
                                       p.get("design_turbulence", dflt.design_turbulence), LEVELS, E),
            estimate_uncertainty_deg=V.number("planner", "estimate_uncertainty_deg",
                                              p.get("estimate_uncertainty_deg", dflt.estimate_uncertainty_deg),
                                              E, 0.0, 10.0))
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
                               V.integer("flight", "seed", fo.get("seed", 0), E, 0, 2**32 - 1),
                               V.number("flight", "max_planning_wall_s", fo.get("max_planning_wall_s", 480.0), E,
                                        1e-3, 86400.0),
                               V.boolean("flight", "prebuild", fo.get("prebuild", True), E))
        turb = Turbulence(turb.level, flight.seed, turb.scaling)
        kind = V.text("failure", "kind", f.get("kind", "rudder"), E)
        sc = cls(name, kind, _failure_degree(kind, f), start, V0, runway, terrain, clearance, opts,
                 V.number("start", "gamma_deg", s.get("gamma_deg", 0.0), E, -10.0, 10.0) * DEG,
                 V.number("start", "turn_rate_degps", s.get("turn_rate_degps", 0.0), E, -10.0, 10.0) * DEG,
                 V.number("failure", "estimate_error_deg", f.get("estimate_error_deg", 0.0), E, -10.0, 10.0),
                 wind, turb, disp, flight, origin or Origin(), runway_name,
                 tuple(candidates) if "runways" in d else (), aircraft)
        sc.validate()
        return sc

    def validate(self) -> None:
        if self.failure_kind == "damage" and self.estimate_error_deg:
            raise ScenarioError("[failure] estimate_error_deg is a jam angle's error; a damage case is planned as "
                                "it is (drop the key, or plan another case)")
        try:
            self.failure()
            self.failure(planned=True)
        except FailureError as exc:
            raise ScenarioError(f"[failure] {exc}") from None
        if isinstance(self.terrain, GridTerrain) and self.terrain.outside == "refuse":
            for what, pt in (("[start]", self.start),) + tuple((self._label(n), r) for n, r in self.candidates):
                if not self.terrain.covers(pt.x, pt.y):
                    x0, x1, y0, y1 = self.terrain.extent
                    raise ScenarioError(f"{what} (x_m = {pt.x:.0f}, y_m = {pt.y:.0f}) lies outside the DEM "
                                        f"(x_m north {x0:.0f} .. {x1:.0f}, y_m east {y0:.0f} .. {y1:.0f}), where "
                                        "the terrain is unknown; move it inside, or set [terrain] outside = "
                                        "\"sea-level\"")
        for name, rw in self.candidates:
            rw_ground = float(self.terrain.elevation(rw.x, rw.y))
            if rw.h < rw_ground - 1.0:
                raise ScenarioError(f"{self._label(name)} the threshold (h = {rw.h:.0f} m) lies inside the terrain "
                                    f"({rw_ground:.0f} m there); put it on the ground")
            if self.start.h <= rw.h:
                raise ScenarioError("[start] the aircraft must start above the runway"
                                    + (f" ({name!r})" if self.runways else ""))

    def _label(self, name: str) -> str:
        """How a message names a candidate runway's section."""
        return "[runway]" if not self.runways else f"[[runways]] {name!r}"
