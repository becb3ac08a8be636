"""Failures of the aircraft as frozen values (SPEC §11): jammed surfaces and NASA damage cases.

A failure is data handed to the model and the trim, never a global switch. The text form
is the one every command line takes (``--failure``)::

    none                        unimpaired: rudder free, trimmed with beta = 0
    rudder-jam:DEG              both rudder segments jammed at DEG (TE left positive); beta free
    rudder-upper-jam:DEG        one segment jammed, the other still free (also -lower-)
    aileron-jam:DEG             aileron pair jammed at grouped command DEG (AILR=+DEG, AILL=-DEG)
    aileron-left-jam:DEG        one aileron jammed (TE down positive; also -right-)
    elevator-jam:DEG            all four elevator segments jammed (also -left-, -right-: two each)
    damage:K                    NASA damage case K = 1..6 (rudder off, vertical tail off, ...)

``rudder-jam:0`` is not ``none``: the jammed rudder at 0 deg is no control, so beta is free.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from models.gtm.damage import DAMAGE_CASES
from models.limits import TRIM_LIMITS
from models.units import DEG

# the bound on a jam: the surface's trimmed travel (SPEC §10 limits) [deg]
TRAVEL_DEG = {k: round(max(-lo, hi) / DEG, 9) for k, (lo, hi) in TRIM_LIMITS.items() if k in ("rudder", "aileron", "elevator")}
JAM_SEGMENTS = {
    "rudder": (("RUDU", 1), ("RUDL", 1)), "rudder-upper": (("RUDU", 1),), "rudder-lower": (("RUDL", 1),),
    "aileron": (("AILR", 1), ("AILL", -1)), "aileron-left": (("AILL", 1),), "aileron-right": (("AILR", 1),),
    "elevator": (("ELLOB", 1), ("ELLIB", 1), ("ELRIB", 1), ("ELROB", 1)),
    "elevator-left": (("ELLOB", 1), ("ELLIB", 1)), "elevator-right": (("ELRIB", 1), ("ELROB", 1)),
}
_PATTERN = re.compile(r"^(?P<kind>[a-z-]+?)-jam:(?P<deg>[-+0-9.eE]+)$")


class FailureError(ValueError):
    """A failure that does not exist or that the model cannot represent."""


@dataclass(frozen=True)
class Failure:
    """jams: (segment, deflection [rad]) pairs; damage_case: 0 or NASA case 1..6."""

    jams: tuple[tuple[str, float], ...] = ()
    damage_case: int = 0
    label: str = "none"

    @property
    def degree_deg(self) -> float:
        """The failure degree used to index envelopes: the jam angle [deg], NaN for none."""
        if not self.jams:
            return math.nan if self.damage_case == 0 else float(self.damage_case)
        return round(self.jams[0][1] / DEG, 9)

    @property
    def jammed(self) -> dict[str, float]:
        return dict(self.jams)

    @property
    def zero_gain(self) -> tuple[str, ...]:
        return DAMAGE_CASES[self.damage_case].zero_gain if self.damage_case else ()

    @classmethod
    def none(cls) -> "Failure":
        return cls()

    @classmethod
    def jam(cls, kind: str, deg: float) -> "Failure":
        """Jam surface group ``kind`` (a key of JAM_SEGMENTS) at ``deg`` degrees."""
        if kind not in JAM_SEGMENTS:
            raise FailureError(f"unknown jammed surface {kind!r}; use one of {sorted(JAM_SEGMENTS)}")
        if not math.isfinite(deg):
            raise FailureError(f"jam angle must be a finite number of degrees, got {deg}")
        travel = TRAVEL_DEG[kind.split("-")[0]]
        if abs(deg) > travel:
            raise FailureError(f"{kind} jam at {deg} deg is beyond the surface's travel of ±{travel} deg")
        label = f"{kind}-jam:{deg:g}"
        return cls(tuple((seg, sign * deg * DEG) for seg, sign in JAM_SEGMENTS[kind]), 0, label)

    @classmethod
    def damage(cls, case: int) -> "Failure":
        if case not in DAMAGE_CASES:
            raise FailureError(f"unknown NASA damage case {case}; cases are 1..6: "
                               + ", ".join(f"{k} {d.name}" for k, d in DAMAGE_CASES.items()))
        return cls((), case, f"damage:{case}")

    @classmethod
    def parse(cls, text: str) -> "Failure":
        """Parse the ``--failure`` syntax (module docstring)."""
        t = str(text).strip().lower()
        if t in ("none", "unimpaired", ""):
            return cls.none()
        if t.startswith("damage:"):
            try:
                return cls.damage(int(t.split(":", 1)[1]))
            except ValueError:
                raise FailureError(f"damage case must be an integer 1..6, got {text!r}") from None
        m = _PATTERN.match(t)
        if not m:
            raise FailureError(f"cannot read failure {text!r}; expected 'none', 'rudder-jam:DEG', "
                               f"'aileron-jam:DEG', 'elevator-jam:DEG' (or -left-/-right-/-upper-/-lower- "
                               f"variants) or 'damage:K'")
        try:
            deg = float(m["deg"])
        except ValueError:
            raise FailureError(f"jam angle in {text!r} is not a number") from None
        return cls.jam(m["kind"], deg)
