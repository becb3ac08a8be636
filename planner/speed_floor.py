"""A stall margin for planning: the slowest airspeed whose trim keeps its angle of attack
``margin`` below the verdict's limit.

The minimum-effort optimum (cost on V^2) rides the envelope's slow edge, where the trim angle of
attack is 9-10 deg against the 10.5 deg limit of the flight's verdict (the aircraft's trim
limit on alpha, :attr:`models.aircraft.Aircraft.trim_limits`): any gust or model error then
carries the aircraft past it (the Monte Carlo campaign's most common unsafe outcome). The floor is computed at the failure from the
impaired aircraft's own level-flight trims on the estimator's altitude grid (a level trim needs
more alpha than a descending one at the same speed: the floor is conservative), and raises
the planner's lower airspeed bound at each segment's starting altitude.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True, eq=False)
class SpeedFloor:
    h: np.ndarray                 # [m]
    V: np.ndarray                 # [m/s] slowest airspeed with trim alpha <= the alpha limit - margin
    margin: float                 # [rad]

    def at(self, h: float) -> float:
        return float(np.interp(h, self.h, self.V))

    @classmethod
    def compute(cls, trimmer, h_grid, V_range: tuple[float, float], margin: float) -> "SpeedFloor":
        from envelope.trim import NOT_CONVERGED

        h_grid = np.asarray(h_grid, float)
        Vs = np.arange(np.floor(V_range[0]), np.ceil(V_range[1]) + 0.5, 1.0)
        H, VV = (a.ravel() for a in np.meshgrid(h_grid, Vs, indexing="ij"))
        b = trimmer.trim_points(H, VV, np.zeros_like(H), np.zeros_like(H))
        alpha_max = trimmer.aircraft.trim_limits["alpha"][1]     # the verdict's limit (10.5 deg for the GTM)
        ok = (b.status != NOT_CONVERGED) & (b.x8[:, 1] <= alpha_max - margin)
        ok = ok.reshape(len(h_grid), len(Vs))
        floor = np.array([Vs[np.flatnonzero(r)[0]] if r.any() else Vs[-1] for r in ok])
        return cls(h_grid, floor, margin)
