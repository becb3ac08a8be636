"""Typed reading of TOML values, shared by every configuration file (scenarios, database
configs): each reader names the offending ``[section] key`` and what it should be, and refuses
what TOML would otherwise let through silently (``true`` where a number belongs is 1 in
Python, ``"no"`` is a true boolean, a float where a count belongs is truncated)."""
from __future__ import annotations

import math
from collections.abc import Iterable


def where(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


def table(section: str, value, allowed: Iterable[str], err: type[Exception], required: Iterable[str] = ()) -> dict:
    """A TOML table with only ``allowed`` keys and every ``required`` one."""
    if not isinstance(value, dict):
        raise err(f"[{section}] must be a table of keys, got {type(value).__name__} {value!r}"[:200])
    allowed = set(allowed)
    extra = sorted(set(value) - allowed)
    missing = [k for k in required if k not in value]
    if not section:                       # the file's top level: its keys are sections
        if extra:
            raise err(f"unknown section(s) {extra}; allowed: {sorted(allowed)}")
        if missing:
            raise err(f"missing section [{missing[0]}]")
        return value
    if extra:
        raise err(f"unknown key(s) {extra} in [{section}]; allowed: {sorted(allowed)}")
    if missing:
        raise err(f"[{section}] needs {', '.join(missing)}")
    return value


def number(section: str, key: str, value, err: type[Exception], lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> float:
    """A finite real number (TOML integer or float, never a boolean or a string) within bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise err(f"{where(section, key)} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise err(f"{where(section, key)} must be finite, got {value!r}")
    low = lo is not None and (x <= lo if lo_open else x < lo)
    high = hi is not None and (x >= hi if hi_open else x > hi)
    if low or high:
        a = "" if lo is None else f"{lo:g} {'<' if lo_open else '<='} "
        b = "" if hi is None else f" {'<' if hi_open else '<='} {hi:g}"
        raise err(f"{where(section, key)} must satisfy {a}value{b}, got {x:g}")
    return x


def integer(section: str, key: str, value, err: type[Exception], lo: int | None = None, hi: int | None = None) -> int:
    """A TOML integer (not a float, a boolean or a string) within [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise err(f"{where(section, key)} must be a whole number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"{'-inf' if lo is None else lo} .. {'inf' if hi is None else hi}"
        raise err(f"{where(section, key)} must lie in {rng}, got {value}")
    return int(value)


def boolean(section: str, key: str, value, err: type[Exception]) -> bool:
    if not isinstance(value, bool):
        raise err(f"{where(section, key)} must be true or false, got {value!r}")
    return value


def choice(section: str, key: str, value, options: Iterable[str], err: type[Exception]) -> str:
    options = tuple(options)
    if not isinstance(value, str) or value not in options:
        raise err(f"{where(section, key)} must be one of {', '.join(repr(o) for o in options)}, got {value!r}")
    return value


def text(section: str, key: str, value, err: type[Exception]) -> str:
    if not isinstance(value, str) or not value.strip():
        raise err(f"{where(section, key)} must be a non-empty string, got {value!r}")
    return value
