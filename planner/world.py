"""The world's numbers as NLP parameters (issue 12, item 1: solvers independent of the world).

An NLP of :mod:`planner.ocp` builds its clearance rows, and its dynamics' wind, from a *symbolic
twin* of the problem's world: a :class:`planner.terrain.GaussianTerrain` whose peaks' centres,
heights and widths and whose base are CasADi symbols, a :class:`planner.terrain.Clearance` whose
clearance, approach zone and runway position are symbols, a wind whose speed, shear and direction
are symbols, and the flown roles' clearance buffer (``[planner] tracking_buffer_m``). A DEM
(:class:`planner.terrain.GridTerrain`) on evenly spaced axes, in an NLP whose envelope is parametric
too, has its spline's origin, spacings and coefficients as parameters (:mod:`planner.dem_spline`):
its twin is a :class:`GridTwin`, whose clearance rows take the spline's elevation and slope at each
point as stand-ins that :mod:`planner.ocp` fills, so the NLPs of every DEM of one grid shape are
one. Any other DEM keeps its spline baked in: its twin is the DEM itself, and its NLPs key by the
DEM's identity. Either way its clearance, wind and buffer are parameters as a Gaussian world's are
(the candidate runways of one DEM share their NLPs). The twin's
rows are the very formulas of those classes (``clearance_exprs``, ``required_expr``,
:meth:`planner.disturbances.Wind.expr`), evaluated on symbols instead of numbers, so a world's plan
on an NLP built for another world is the plan on one built for it (``tests/test_world.py``).

What stays structure, and so keys the NLP (:func:`key`): the number of peaks (one clearance row per
peak and one for the base), or a parametric DEM's grid shape and outside policy, or a baked DEM;
whether a clearance is required at all (h_cl > 0: the buffer's taper divides by it); and whether
the wind is calm, steady or sheared (a calm wind adds no term; a steady one no dependence on
altitude: the Jacobian's sparsity is the baked one's).

The parameter vector (:func:`values`), in order: for a Gaussian world the base [m] and, per peak,
its north, east [m], height [m] and widths sx, sy [m] (a DEM: none); the clearance h_cl [m], its
runway north, east [m] and approach radius [m]; the wind's speed [m/s], shear [m/s per km] and the
unit vector it blows toward (north, east); the tracking buffer [m]. A parametric DEM's spline data
(:meth:`planner.dem_spline.GridSpline.data`: x_0, dx, y_0, dy [m], the coefficients [m]) are the NLP's
last parameters, after the envelope's (:meth:`planner.ocp.OCP.parameter_vector`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner import dem_spline
from planner.dem_spline import GridSpline
from planner.terrain import Clearance, GaussianTerrain, GridTerrain, Peak, dem_rows

PEAK_FIELDS = ("x", "y", "height", "sx", "sy")
WIND_FIELDS = ("speed_mps", "shear_mps_per_km", "toward_north", "toward_east")


def wind_form(wind) -> str:
    """The wind's structure: "calm" (no term), "steady" (no change with altitude) or "sheared"."""
    if wind is None or wind.calm:
        return "calm"
    return "steady" if wind.shear_mps_per_km == 0.0 else "sheared"


@dataclass(frozen=True)
class SymbolicWind:
    """A wind whose numbers are symbols: :meth:`planner.disturbances.Wind.expr`'s formula, the
    direction as the unit vector the air moves toward (-cos, -sin of where it blows from)."""

    speed_mps: object
    shear_mps_per_km: object
    toward_north: object
    toward_east: object
    sheared: bool

    calm = False

    def expr(self, h):
        s = ca.fmax(self.speed_mps + self.shear_mps_per_km * h / 1000.0 if self.sheared else self.speed_mps, 0.0)
        return s * self.toward_north, s * self.toward_east


@dataclass(frozen=True)
class GridTwin:
    """A DEM whose spline is parameters (:mod:`planner.dem_spline`): its clearance rows are
    :func:`planner.terrain.dem_rows` of the stand-ins ``standins`` (the spline's elevation [m] and
    slope at the point), which the NLP fills from the spline at every clearance point."""

    spline: GridSpline
    outside: str
    standins: object          # ca.SX (2): z, slope

    def clearance_exprs(self, x, y, h, clearance: Clearance, lateral_m=0.0) -> list:
        z, slope = ca.vertsplit(self.standins)
        return dem_rows(h, z, slope, clearance.required_expr(x, y), lateral_m, self.outside)


@dataclass(frozen=True)
class ParametricWorld:
    """A problem's world as symbols (see the module docstring): ``key`` its structure,
    ``symbols`` the NLP's world parameters, and the twins the NLP's rows are built from. A
    parametric DEM's data (:meth:`planner.dem_spline.GridSpline.data`) are not among ``symbols``:
    only :mod:`planner.ocp`'s gathers read them, from the NLP's parameter vector's end, never a row
    (each row's Function would copy them)."""

    key: tuple
    symbols: object            # ca.SX column
    terrain: object            # a GaussianTerrain of symbols, a GridTwin, or the DEM itself
    clearance: Clearance
    wind: object               # SymbolicWind, or None (calm)
    tracking_buffer_m: object

    @property
    def grid(self) -> GridSpline | None:
        """A parametric DEM's spline structure, or None."""
        return self.terrain.spline if isinstance(self.terrain, GridTwin) else None


def supports(problem) -> bool:
    """Whether ``problem``'s world can be parameters: a Max-Set-of-Gaussians terrain's numbers
    and clearance, or a DEM's clearance (and its spline, where :func:`grid` holds)."""
    return isinstance(problem.terrain, (GaussianTerrain, GridTerrain))


def grid(problem, parametric_envelope: bool) -> bool:
    """Whether ``problem``'s DEM spline is parameters in an NLP whose envelope is parametric or not:
    an evenly spaced DEM, in a parametric envelope's NLP (whose derivatives :mod:`planner.ocp`
    assembles, the DEM's with them)."""
    return parametric_envelope and dem_spline.supports(problem.terrain)


def gaussian(problem) -> bool:
    """Whether ``problem``'s terrain is a Max-Set-of-Gaussians (its numbers parameters too)."""
    return isinstance(problem.terrain, GaussianTerrain)


def key(problem, grid_spline: bool = False) -> tuple:
    """The structure an NLP built on ``problem``'s world has (see the module docstring), its DEM's
    spline parameters where ``grid_spline`` (:func:`grid`); a baked DEM by its identity (the NLP
    keeps it alive, :class:`planner.ocp.OCP`)."""
    ter = problem.terrain
    if gaussian(problem):
        terrain = ("gaussian", len(ter.peaks))
    elif grid_spline:
        terrain = ("grid", GridSpline.of(ter), ter.outside)
    else:
        terrain = ("dem", id(ter))
    return (*terrain, problem.clearance.h_cl > 0, wind_form(problem.wind))


def symbolic(problem, grid_spline: bool = False) -> ParametricWorld:
    """The symbolic twin of ``problem``'s world (:func:`supports` must hold), its DEM's spline
    parameters where ``grid_spline`` (:func:`grid`)."""
    k = key(problem, grid_spline)
    form = k[-1]
    n_peaks = k[1] if gaussian(problem) else 0
    spline = GridSpline.of(problem.terrain) if grid_spline else None
    size = (1 + len(PEAK_FIELDS) * n_peaks if gaussian(problem) else 0) + 4 + len(WIND_FIELDS) + 1
    w = ca.SX.sym("world", size)
    parts = iter(ca.vertsplit(w))
    if gaussian(problem):
        base = next(parts)
        peaks = tuple(Peak(*(next(parts) for _ in PEAK_FIELDS)) for _ in range(n_peaks))
        terrain = GaussianTerrain(peaks, base, problem.terrain.bounds)
    elif spline is not None:
        terrain = GridTwin(spline, problem.terrain.outside, ca.SX.sym("dem_at_point", 2))
    else:
        terrain = problem.terrain
    h_cl, rx, ry, radius = (next(parts) for _ in range(4))
    wind = [next(parts) for _ in WIND_FIELDS]
    buffer = next(parts)
    clearance = Clearance(h_cl, (rx, ry), radius)
    return ParametricWorld(k, w, terrain, clearance,
                           None if form == "calm" else SymbolicWind(*wind, sheared=form == "sheared"), buffer)


def values(problem) -> np.ndarray:
    """``problem``'s world parameters, in :func:`symbolic`'s order (a parametric DEM's data apart:
    :meth:`planner.dem_spline.GridSpline.data`)."""
    ter, cl, wind = problem.terrain, problem.clearance, problem.wind
    shape = [ter.base, *(getattr(p, f) for p in ter.peaks for f in PEAK_FIELDS)] if gaussian(problem) else []
    if wind is None:
        air = [0.0, 0.0, 0.0, 0.0]
    else:
        a = math.radians(wind.from_deg)
        air = [wind.speed_mps, wind.shear_mps_per_km, -math.cos(a), -math.sin(a)]
    return np.array([*shape, cl.h_cl, *cl.runway_xy, cl.approach_radius, *air, problem.tracking_buffer_m], float)
