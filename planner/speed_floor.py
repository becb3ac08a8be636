"""A stall margin for planning: no manoeuvre whose trim angle of attack is within ``margin`` of
the verdict's limit, in a turn as in level flight.

The minimum-effort optimum (cost on V^2) rides the envelope's slow edge, where the trim angle of
attack is 9-10 deg against the 10.5 deg limit of the flight's verdict (the aircraft's trim
limit on alpha, :attr:`models.aircraft.Aircraft.trim_limits`): a gust or a model error then
carries the aircraft past it (the damage campaign's left elevator off, docs/failures.md).

At a fixed angle of attack the lift coefficient is fixed, so the lift L = n W = 1/2 rho V^2 S C_L
fixes the equivalent airspeed V_E = V sqrt(rho / rho_SL) over sqrt(n), where n is the load factor
of the steady coordinated turn, n = sqrt(1 + (V psidot / g)^2) (level flight, or a shallow climb or
descent: cos gamma >= 0.996 within the GTM's +-5 deg; the level turn's load factor n = 1 / cos phi,
tan phi = V psidot / g, and the stall speed's sqrt(n): Anderson, *Introduction to Flight*, "Turning
flight and the V-n diagram"). The floor
is one number, the equivalent airspeed V_E* whose level trim of the impaired aircraft has
alpha = limit - margin, found at the failure from the planning model's own trims at three of the
estimator's altitudes (0.2-0.3 s); a manoeuvre keeps the margin where

    V^2 sigma(h) >= V_E*^2 sqrt(1 + (V psidot / g)^2),                 sigma = rho(h) / rho_SL,

the row :meth:`SpeedFloor.row` that every planning NLP carries (planner.ocp), and that the dense
check verifies by trimming every dense point (planner.verify). Measured on the GTM with a 10 deg
rudder jam: the trims at alpha = 8 and 9 deg from sea level to 5 km and at turn rates 0-4 deg/s
have V sqrt(sigma) / sqrt(n) equal to 0.2 %, and the trims on the floor from sea level to 5.5 km
at up to 6 deg/s either way have alpha = limit - margin to 0.1 deg (tests/test_speed_floor.py). (The
floor that preceded this one bounded the airspeed at a segment's starting altitude from level
trims: too low in a turn, where 25 deg of bank asks 4.6 % more speed, about 1 deg of alpha.)
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.atmosphere import atmosphere
from models.units import G0

V_STEP = 0.5        # [m/s] the trims' airspeed grid; the floor is interpolated between its points
V_SLOW = 0.5        # the grid starts at this fraction of the envelope's slowest airspeed


@dataclass(frozen=True, eq=False)
class SpeedFloor:
    eas: float                    # [m/s] V_E*: the equivalent airspeed of a level trim at the limit less the margin
    margin: float                 # [rad]
    h: np.ndarray                 # [m] the altitudes it was found at
    eas_at: np.ndarray            # [m/s] the floor's equivalent airspeed found at each (eas is their largest)

    def at(self, h: float, psidot: float = 0.0) -> float:
        """The slowest true airspeed [m/s] that keeps the margin at altitude h [m] turning at psidot
        [rad/s] (the row solved for V by fixed point: n grows with V)."""
        V = self.eas / float(atmosphere(h).sqrt_sigma)
        base = V
        for _ in range(20):
            V = base * (1.0 + (V * psidot / G0) ** 2) ** 0.25
        return float(V)

    def row(self, h, V, psidot, eas=None):
        """The margin's constraint row (>= 0 where kept), in units of V_E*^2: CasADi or numbers;
        ``eas``: V_E* [m/s] (default this floor's; an NLP's takes a parameter, planner.ocp)."""
        eas = self.eas if eas is None else eas
        sigma = atmosphere(h).sqrt_sigma ** 2
        return (V**2 * sigma - eas**2 * ca.sqrt(1 + (V * psidot / G0) ** 2)) / eas**2

    def as_dict(self, aircraft) -> dict:
        """The summary's ``stall_margin``: the margin, the trim alpha it plans to at most, and the floor."""
        return {"alpha_margin_deg": float(np.rad2deg(self.margin)),
                "max_trim_alpha_deg": float(np.rad2deg(aircraft.trim_limits["alpha"][1] - self.margin)),
                "floor_equivalent_airspeed_mps": self.eas}

    @classmethod
    def compute(cls, trimmer, h_grid, V_range: tuple[float, float], margin: float) -> "SpeedFloor":
        """From the level trims of ``trimmer`` at altitudes ``h_grid`` (at most three of them) and airspeeds in ``V_range``
        every :data:`V_STEP`: at each altitude, the airspeed where the trim alpha falls to the limit
        less ``margin`` [rad] (linear between the two trims about it), as an equivalent airspeed."""
        from envelope.trim import NOT_CONVERGED

        h_grid = np.asarray(h_grid, float)
        if len(h_grid) > 3:      # the floor is one equivalent airspeed: its lowest, middle and highest show it
            h_grid = h_grid[[0, len(h_grid) // 2, -1]]
        # from well below the envelope's slowest airspeed: the floor's equivalent airspeed may lie under it
        # at the lowest altitude (a 10 deg jam's planning envelope starts at 37 m/s, its 8 deg trim at sea
        # level is at 33 m/s), and a floor clipped there would be one too high at every other altitude
        Vs = np.arange(np.floor(V_SLOW * V_range[0]), np.ceil(V_range[1]) + V_STEP / 2, V_STEP)
        H, VV = (a.ravel() for a in np.meshgrid(h_grid, Vs, indexing="ij"))
        b = trimmer.trim_points(H, VV, np.zeros_like(H), np.zeros_like(H))
        target = trimmer.aircraft.trim_limits["alpha"][1] - margin   # the verdict's limit (10.5 deg for the GTM) less the margin
        alpha = np.where(b.status != NOT_CONVERGED, b.x8[:, 1], np.inf).reshape(len(h_grid), len(Vs))
        eas = np.empty(len(h_grid))
        crossed = np.zeros(len(h_grid), bool)       # the trim alpha seen crossing the target between two trims
        for i, (h, a) in enumerate(zip(h_grid, alpha)):
            ok = np.flatnonzero(a <= target)
            if not len(ok):                          # no trim keeps the margin: the fastest (nothing is planned)
                V = Vs[-1]
            elif ok[0] == 0 or not np.isfinite(a[ok[0] - 1]):
                V = Vs[ok[0]]                        # the slowest that keeps it: the floor is no higher
            else:
                j = ok[0]
                V = Vs[j - 1] + (a[j - 1] - target) / (a[j - 1] - a[j]) * (Vs[j] - Vs[j - 1])
                crossed[i] = True
            eas[i] = V * float(atmosphere(h).sqrt_sigma)
        return cls(float(eas[crossed].max() if crossed.any() else eas.max()), float(margin), h_grid, eas)
