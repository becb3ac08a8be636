"""The air a real flight meets, and the model errors it carries (all seeded, all stated).

* :class:`Wind` -- a steady wind, known to the planner: speed and the direction *from which*
  it blows (clockwise from north), with an optional linear change of speed with altitude.
  In the north-east frame of :mod:`planner.frame` the air moves with
  W(h) = -s(h) (cos(from), sin(from)), s(h) = speed + shear * h.
* :class:`Turbulence` -- Dryden turbulence (MIL-F-8785C §3.7.3.2, repeated in MIL-HDBK-1797
  Appendix A): body-axis gust velocities u_g, v_g, w_g and rates p_g, q_g, r_g from shaping
  filters driven by seeded white noise, unknown to the planner. :func:`dryden_parameters`
  gives the scale lengths and intensities: below 1000 ft the low-altitude forms with
  W20 = 15, 30, 45 kt (light, moderate, severe); above 2000 ft L = 1750 ft and sigma read from
  the specification's probability-of-exceedance curves at 1e-2, 1e-3, 1e-5; linear between.
  For the 5.5 % scale GTM they are Froude-scaled by default (:class:`Turbulence`).
* :class:`Dispersion` -- the aircraft flown differs from the model planned with: scale
  factors on the longitudinal (C_X, C_Z, C_m) and lateral-directional (C_Y, C_l, C_n)
  coefficient build-ups and on the control surfaces' increments (our model-error model: the
  GTM database's own uncertainty is not published in SPEC).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FT = 0.3048
KT = 0.514444
LEVELS = ("none", "light", "moderate", "severe")
W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
# MIL-F-8785C Fig. 10 (medium/high altitude), sigma [ft/s] against altitude [ft] at the
# probabilities of exceedance 1e-2 (light), 1e-3 (moderate), 1e-5 (severe)
_HIGH_H_FT = np.array([500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0])
_HIGH_SIGMA_FTPS = {"light": np.array([6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0]),
                    "moderate": np.array([8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2]),
                    "severe": np.array([15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1])}


@dataclass(frozen=True)
class Wind:
    speed_mps: float = 0.0
    from_deg: float = 0.0
    shear_mps_per_km: float = 0.0

    def speed(self, h):
        return np.maximum(self.speed_mps + self.shear_mps_per_km * np.asarray(h, float) / 1000.0, 0.0)

    def ned(self, h) -> np.ndarray:
        """(north, east) air velocity [m/s] at altitude h (the air moves *toward* from + 180 deg)."""
        a = math.radians(self.from_deg)
        s = self.speed(h)
        return np.stack([-s * math.cos(a), -s * math.sin(a)], axis=-1)

    def expr(self, h):
        """The same for CasADi: (north, east) at a symbolic altitude."""
        import casadi as ca

        a = math.radians(self.from_deg)
        s = ca.fmax(self.speed_mps + self.shear_mps_per_km * h / 1000.0, 0.0)
        return -s * math.cos(a), -s * math.sin(a)

    @property
    def calm(self) -> bool:
        return self.speed_mps == 0.0 and self.shear_mps_per_km == 0.0

    def as_dict(self) -> dict:
        return {"speed_mps": self.speed_mps, "from_deg": self.from_deg, "shear_mps_per_km": self.shear_mps_per_km}


SCALINGS = ("dynamic", "none")


@dataclass(frozen=True)
class Turbulence:
    """Dryden turbulence of a severity ``level``. A dynamically scaled aircraft (the GTM T2 is a
    5.5 % model of a transport, SPEC header; :attr:`models.aircraft.Aircraft.dynamic_scale`)
    with ``scaling = "dynamic"`` (default) meets the turbulence an airliner meets, scaled by
    Froude similarity (intensities times sqrt(n), scale lengths times n, n = 0.055 for the T2),
    so that gust angles of attack and sideslip are the full-scale ones; ``"none"`` applies the
    specification's full-scale intensities to the model itself (about four times the gust
    angles). A full-size aircraft (n = 1) meets the specification's turbulence either way."""

    level: str = "none"
    seed: int = 0
    scaling: str = "dynamic"

    def __post_init__(self):
        if self.level not in LEVELS:
            raise ValueError(f"turbulence level must be one of {LEVELS}, got {self.level!r}")
        if self.scaling not in SCALINGS:
            raise ValueError(f"turbulence scaling must be one of {SCALINGS}, got {self.scaling!r}")

    def parameters(self, h: float, n: float) -> tuple[float, ...]:
        """(sigma_u, sigma_v, sigma_w, L_u, L_v, L_w) flown at altitude h [m/s, m] by an aircraft of
        dynamic scale ``n``."""
        p = dryden_parameters(h, self.level)
        if self.scaling == "none":
            return p
        return tuple(v * math.sqrt(n) for v in p[:3]) + tuple(v * n for v in p[3:])

    def as_dict(self) -> dict:
        return {"level": self.level, "seed": self.seed, "scaling": self.scaling, "model": "Dryden, MIL-F-8785C"}


def dryden_parameters(h: float, level: str) -> tuple[float, float, float, float, float, float]:
    """(sigma_u, sigma_v, sigma_w [m/s], L_u, L_v, L_w [m]) at altitude h [m] (MIL-F-8785C)."""
    if level == "none":
        return (0.0, 0.0, 0.0, 1750 * FT, 1750 * FT, 1750 * FT)
    h_ft = max(float(h) / FT, 10.0)

    def low(hf):
        w20 = W20_KT[level] * KT
        sw = 0.1 * w20
        k = 0.177 + 0.000823 * hf
        su = sw / k**0.4
        lu = hf / k**1.2 * FT
        return su, su, sw, lu, lu, hf * FT

    def high(hf):
        s = float(np.interp(hf, _HIGH_H_FT, _HIGH_SIGMA_FTPS[level])) * FT
        L = 1750 * FT
        return s, s, s, L, L, L

    if h_ft <= 1000.0:
        return low(h_ft)
    if h_ft >= 2000.0:
        return high(h_ft)
    a, b = np.array(low(1000.0)), np.array(high(2000.0))
    f = (h_ft - 1000.0) / 1000.0
    return tuple(float(v) for v in (1 - f) * a + f * b)


@dataclass(frozen=True)
class Dispersion:
    longitudinal: float = 0.0      # relative change of C_X, C_Z, C_m (e.g. -0.1: 10 % less)
    lateral: float = 0.0           # relative change of C_Y, C_l, C_n
    control: float = 0.0           # relative change of every control surface's increments

    def coefficient_scale(self) -> np.ndarray:
        lo, la = 1.0 + self.longitudinal, 1.0 + self.lateral
        return np.array([lo, la, lo, la, lo, la])

    @property
    def nominal(self) -> bool:
        return self.longitudinal == 0.0 and self.lateral == 0.0 and self.control == 0.0

    def as_dict(self) -> dict:
        return {"longitudinal": self.longitudinal, "lateral": self.lateral, "control": self.control}
