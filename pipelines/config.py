"""The envelope-database configuration: a validated TOML file as a frozen dataclass.

    [failure]
    kind = "rudder"                      # jammed surface (models.failures: rudder, aileron-left, ...)
    degrees_deg = {start = 0, stop = 25, step = 2.5}    # or a list
    unimpaired = true                    # also the unimpaired aircraft ("none")

    [failure]                            # or: NASA's damage cases (SPEC §11), a discrete axis
    kind = "damage"
    cases = [1, 2, 3, 4, 5, 6]           # the failure degree of case K is K (models.failures)

    [grid]                               # each axis: a list, or {start, stop, step} (stop included)
    h_m = [0, 1000, 3048]
    gamma_deg = {start = -5, stop = 5, step = 1}
    psidot_degps = {start = -12, stop = 12, step = 0.5}
    V_mps = {start = 26, stop = 100, step = 1}

    [boundary]
    K = 64                               # boundary points per slice
    refine_steps = 6                     # bisection halvings along crossing edges
    control_reserve = 0.15               # reserved MFE: fraction of flown travel each working
                                         # control keeps (models.limits; 0 = reserved = plain)

    [solver]
    jit = true                           # compile the trim Functions to C
    retry_limits = false                 # the repair retries a root outside the trim limits from
                                         # neighbours within them (envelope.trim.Trimmer.trim_grid)
    mirror_seeds = false                 # ... and from each point's mirror image (psidot, beta,
                                         # phi, aileron, rudder negated): for a left-right symmetric failure

    [aircraft]
    name = "gtm"                         # models.aircraft.AIRCRAFT: gtm (default) or f16
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from models import values as V
from models.aircraft import AIRCRAFT, failure_catalogue
from models.atmosphere import H_RANGE_M
from models.failures import Failure, FailureError
from models.limits import CONTROL_RESERVE
from models.units import DEG

SECTIONS = {"failure": {"kind", "degrees_deg", "cases", "unimpaired"},
            "grid": {"h_m", "gamma_deg", "psidot_degps", "V_mps"},
            "boundary": {"K", "refine_steps", "control_reserve"}, "solver": {"jit", "retry_limits", "mirror_seeds"}, "aircraft": {"name"}}


class ConfigError(ValueError):
    """A configuration that cannot be built: says which key and why."""


MAX_AXIS = 100_000          # points on one axis: a larger grid is a typo, not a database


def _axis(spec, name: str) -> tuple[float, ...]:
    sec, key = name.split(".")
    if isinstance(spec, dict):
        if set(spec) != {"start", "stop", "step"}:
            raise ConfigError(f"{name}: give a list or {{start, stop, step}}, got keys {sorted(spec)}")
        start, stop, step = (V.number(sec, f"{key}.{k}", spec[k], ConfigError) for k in ("start", "stop", "step"))
        if not step > 0 or stop < start:
            raise ConfigError(f"{name}: need step > 0 and stop >= start, got {spec}")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_AXIS:
            raise ConfigError(f"{name}: {n} points on one axis (more than {MAX_AXIS}); check start, stop and step")
        values = start + step * np.arange(n)
    elif isinstance(spec, list) and spec:
        if len(spec) > MAX_AXIS:
            raise ConfigError(f"{name}: more than {MAX_AXIS} values")
        values = np.array([V.number(sec, f"{key}[{i}]", v, ConfigError) for i, v in enumerate(spec)], dtype=float)
    else:
        raise ConfigError(f"{name}: give a non-empty list or {{start, stop, step}}")
    if not np.all(np.isfinite(values)):
        raise ConfigError(f"{name}: values must be finite numbers")
    if values.size > 1 and not np.all(np.diff(values) > 0):
        raise ConfigError(f"{name}: values must be strictly increasing")
    return tuple(float(np.round(v, 10)) for v in values)


def _degrees(kind: str, f: dict) -> tuple[float, ...]:
    """The failure axis: jam angles (``degrees_deg``), or NASA's damage cases (``cases``, whole
    numbers; a damage case's failure degree is its number, :attr:`models.failures.Failure.degree_deg`)."""
    if kind == "damage":
        if "degrees_deg" in f:
            raise ConfigError("[failure] kind = \"damage\" takes cases = [1, ...] (NASA's case numbers), not degrees_deg")
        cases = f.get("cases", [])
        if not isinstance(cases, list) or not all(isinstance(c, int) and not isinstance(c, bool) for c in cases):
            raise ConfigError(f"failure.cases: give a list of whole case numbers, got {cases!r}")
        if len(set(cases)) != len(cases):
            raise ConfigError(f"failure.cases: each case once, got {cases}")
        return tuple(float(c) for c in sorted(cases))
    if "cases" in f:
        raise ConfigError(f"failure.cases is for kind = \"damage\"; a {kind} jam takes degrees_deg")
    return _axis(f["degrees_deg"], "failure.degrees_deg") if f.get("degrees_deg") else ()


@dataclass(frozen=True)
class DatabaseConfig:
    """Resolved grid (inputs' units: m, deg, deg/s, m/s) and options."""

    kind: str
    degrees_deg: tuple[float, ...]      # jam angles; for kind "damage", the case numbers
    unimpaired: bool
    h_m: tuple[float, ...]
    gamma_deg: tuple[float, ...]
    psidot_degps: tuple[float, ...]
    V_mps: tuple[float, ...]
    K: int = 64
    refine_steps: int = 6
    jit: bool = True
    control_reserve: float = CONTROL_RESERVE
    aircraft: str = "gtm"
    retry_limits: bool = False
    mirror_seeds: bool = False

    @classmethod
    def from_dict(cls, d: dict) -> "DatabaseConfig":
        E = ConfigError
        for sec in d:
            if sec not in SECTIONS:
                raise E(f"unknown section [{sec}]; sections are {sorted(SECTIONS)}")
        f = V.table("failure", d.get("failure", {}), SECTIONS["failure"], E)
        g = V.table("grid", d.get("grid", {}), SECTIONS["grid"], E, required=("h_m", "gamma_deg", "psidot_degps",
                                                                               "V_mps"))
        b = V.table("boundary", d.get("boundary", {}), SECTIONS["boundary"], E)
        s = V.table("solver", d.get("solver", {}), SECTIONS["solver"], E)
        a = V.table("aircraft", d.get("aircraft", {}), SECTIONS["aircraft"], E)
        name = V.text("aircraft", "name", a.get("name", "gtm"), E)
        if name not in AIRCRAFT:
            raise E(f"[aircraft] name = {name!r}: this project models {', '.join(AIRCRAFT)}")
        kind = V.text("failure", "kind", f.get("kind", "rudder"), E)
        cfg = cls(kind=kind, degrees_deg=_degrees(kind, f),
                  unimpaired=V.boolean("failure", "unimpaired", f.get("unimpaired", True), E),
                  h_m=_axis(g["h_m"], "grid.h_m"), gamma_deg=_axis(g["gamma_deg"], "grid.gamma_deg"),
                  psidot_degps=_axis(g["psidot_degps"], "grid.psidot_degps"), V_mps=_axis(g["V_mps"], "grid.V_mps"),
                  K=V.integer("boundary", "K", b.get("K", 64), E, 8, 4096),
                  refine_steps=V.integer("boundary", "refine_steps", b.get("refine_steps", 6), E, 0, 20),
                  jit=V.boolean("solver", "jit", s.get("jit", True), E),
                  control_reserve=V.number("boundary", "control_reserve", b.get("control_reserve", CONTROL_RESERVE),
                                           E, 0.0, 0.45),
                  aircraft=name, retry_limits=V.boolean("solver", "retry_limits", s.get("retry_limits", False), E),
                  mirror_seeds=V.boolean("solver", "mirror_seeds", s.get("mirror_seeds", False), E))
        cfg.validate()
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> "DatabaseConfig":
        path = Path(path)
        try:
            d = tomllib.loads(path.read_bytes().decode("utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found") from None
        except IsADirectoryError:
            raise ConfigError(f"config {path} is a directory; give a .toml file") from None
        except OSError as exc:
            raise ConfigError(f"cannot read config {path}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{path} is not UTF-8 text; a config is a TOML file") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path} is not valid TOML: {exc}") from None
        try:
            return cls.from_dict(d)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None

    def validate(self) -> None:
        if not self.degrees_deg and not self.unimpaired:
            raise ConfigError("no failure to sweep: give [failure] degrees_deg (damage: cases) or unimpaired = true")
        try:
            self.failures  # every label parses, every jam within travel
        except FailureError as exc:
            raise ConfigError(f"[failure]: {exc}") from None
        if min(self.V_mps) <= 0:
            raise ConfigError("grid.V_mps: airspeeds must be > 0")
        if max(abs(g) for g in self.gamma_deg) >= 90:
            raise ConfigError("grid.gamma_deg: |gamma| must be below 90 deg")
        if min(self.h_m) < H_RANGE_M[0] or max(self.h_m) > H_RANGE_M[1]:
            raise ConfigError(f"grid.h_m: altitudes must lie in {H_RANGE_M[0]:.0f} .. {H_RANGE_M[1]:.0f} m (SPEC §8)")
        if len(self.V_mps) < 2 or len(self.psidot_degps) < 2:
            raise ConfigError("grid: V_mps and psidot_degps need at least two values for a boundary")
        if not 8 <= self.K <= 4096:
            raise ConfigError("boundary.K must lie in 8 .. 4096")
        if not 0 <= self.refine_steps <= 20:
            raise ConfigError("boundary.refine_steps must lie in 0 .. 20")

    @property
    def failures(self) -> tuple[str, ...]:
        """Failure labels: 'none' first (when asked for), then each jam degree."""
        cat = failure_catalogue(self.aircraft)
        if self.kind == "damage":
            failed = [Failure.damage(int(d), cat).label for d in self.degrees_deg]
        else:
            failed = [Failure.jam(self.kind, d, cat).label for d in self.degrees_deg]
        labels = (["none"] if self.unimpaired else []) + failed
        return tuple(labels)

    @property
    def gamma(self) -> np.ndarray:
        return np.array(self.gamma_deg) * DEG

    @property
    def psidot(self) -> np.ndarray:
        return np.array(self.psidot_degps) * DEG

    @property
    def n_trims(self) -> int:
        return len(self.failures) * len(self.h_m) * len(self.gamma_deg) * len(self.psidot_degps) * len(self.V_mps)

    def to_json(self) -> str:
        """The resolved config as stored in the database; the default aircraft and the repair's
        options when off are left out, so that databases built before the keys existed still match
        their config (``--resume``)."""
        d = asdict(self)
        if d["aircraft"] == "gtm":
            del d["aircraft"]
        for key in ("retry_limits", "mirror_seeds"):
            if not d[key]:
                del d[key]
        return json.dumps(d, sort_keys=True)
