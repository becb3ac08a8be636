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

from models.units import DEG

_PATTERN = re.compile(r"^(?P<kind>[a-z-]+?)-jam:(?P<deg>[-+0-9.eE]+)$")


class FailureError(ValueError):
    """A failure that does not exist or that the model cannot represent."""


@dataclass(frozen=True)
class FailureCatalogue:
    """The failures one aircraft has (:attr:`models.aircraft.Aircraft.failures`).

    jam_segments: kind -> ((entry of u, sign), ...) jammed together (``rudder``, ``aileron-left``...);
    travel_deg: surface group -> its travel [deg], the bound on a jam angle;
    damage_cases: case number -> an object with ``name`` and ``zero_gain`` (entries of u lost).
    """

    jam_segments: dict
    travel_deg: dict
    damage_cases: dict


def default_catalogue() -> FailureCatalogue:
    """The reference aircraft's failures (the GTM T2's, SPEC §11)."""
    from models.aircraft import failure_catalogue

    return failure_catalogue("gtm")


@dataclass(frozen=True)
class Failure:
    """jams: (segment, deflection [rad]) pairs; damage_case: 0 or NASA case 1..6."""

    jams: tuple[tuple[str, float], ...] = ()
    damage_case: int = 0
    label: str = "none"
    zero_gain: tuple[str, ...] = ()      # entries of u a damage case has lost

    @property
    def degree_deg(self) -> float:
        """The failure degree used to index envelopes: the jam angle [deg], NaN for none."""
        if not self.jams:
            return math.nan if self.damage_case == 0 else float(self.damage_case)
        return round(self.jams[0][1] / DEG, 9)

    @property
    def jammed(self) -> dict[str, float]:
        return dict(self.jams)

    @classmethod
    def none(cls) -> "Failure":
        return cls()

    @classmethod
    def jam(cls, kind: str, deg: float, catalogue: FailureCatalogue | None = None) -> "Failure":
        """Jam surface group ``kind`` (a key of the catalogue's jam_segments) at ``deg`` degrees."""
        cat = catalogue or default_catalogue()
        if kind not in cat.jam_segments:
            raise FailureError(f"unknown jammed surface {kind!r}; use one of {sorted(cat.jam_segments)}")
        if not math.isfinite(deg):
            raise FailureError(f"jam angle must be a finite number of degrees, got {deg}")
        travel = cat.travel_deg[kind.split("-")[0]]
        if abs(deg) > travel:
            raise FailureError(f"{kind} jam at {deg} deg is beyond the surface's travel of ±{travel} deg")
        label = f"{kind}-jam:{deg:g}"
        return cls(tuple((seg, sign * deg * DEG) for seg, sign in cat.jam_segments[kind]), 0, label)

    @classmethod
    def damage(cls, case: int, catalogue: FailureCatalogue | None = None) -> "Failure":
        cases = (catalogue or default_catalogue()).damage_cases
        if case not in cases:
            if not cases:
                raise FailureError(f"damage case {case}: this aircraft has no damage cases")
            raise FailureError(f"unknown damage case {case}; cases are {min(cases)}..{max(cases)}: "
                               + ", ".join(f"{k} {d.name}" for k, d in cases.items()))
        return cls((), case, f"damage:{case}", tuple(cases[case].zero_gain))

    @classmethod
    def parse(cls, text: str, catalogue: FailureCatalogue | None = None) -> "Failure":
        """Parse the ``--failure`` syntax (module docstring) against an aircraft's catalogue
        (default: the reference aircraft's)."""
        t = str(text).strip().lower()
        if t in ("none", "unimpaired", ""):
            return cls.none()
        if t.startswith("damage:"):
            try:
                case = int(t.split(":", 1)[1])
            except ValueError:
                raise FailureError(f"damage case must be an integer, got {text!r}") from None
            return cls.damage(case, catalogue)
        m = _PATTERN.match(t)
        if not m:
            raise FailureError(f"cannot read failure {text!r}; expected 'none', 'rudder-jam:DEG', "
                               f"'aileron-jam:DEG', 'elevator-jam:DEG' (or -left-/-right-/-upper-/-lower- "
                               f"variants) or 'damage:K'")
        try:
            deg = float(m["deg"])
        except ValueError:
            raise FailureError(f"jam angle in {text!r} is not a number") from None
        return cls.jam(m["kind"], deg, catalogue)
