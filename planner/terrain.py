"""Terrain for the planner: a protocol with two implementations (paper eq. 48; DEM grids).

Every terrain gives its elevation numerically (numpy, for checks and figures) and its
clearance constraints symbolically (CasADi, for the NLP), each written ``c(x, y, h) >= 0``.

* :class:`GaussianTerrain` -- the Max-Set-of-Gaussians landscape of the paper's eq. 48,
  z(x, y) = max_i A_i exp(-((x - x_i)/sx_i)^2 - ((y - y_i)/sy_i)^2). The clearance is imposed
  against each Gaussian separately: h >= g_i + h_cl for every i is exactly h >= max_i g_i + h_cl,
  and stays smooth.
* :class:`GridTerrain` -- gridded elevation (a DEM with its geo-reference, from ``.npz`` or
  GeoTIFF) through a CasADi B-spline interpolant.

Every position is in the one local frame of :mod:`planner.frame`: x north, y east [m].

Clearance (default 2000 ft = 609.6 m) tapers inside the approach zone, a disc of radius
R_a (default 10 km) around the runway: the required height above terrain is
h_cl * min(1, d / R_a) (a smooth minimum), d the horizontal distance to the threshold, so
that the aircraft can descend to the runway along a path no steeper than h_cl / R_a.

A flown path is kept clear of the highest terrain within a lateral allowance of it too
(``lateral_m``, :data:`planner.roles.LATERAL_BUFFER_M`): the aircraft tracks its plan to metres
sideways, and on the flank of a 7000 m Gaussian 2500 m wide (slope 2.4) each metre sideways is
2.4 m of terrain. To first order that terrain is the elevation plus ``lateral_m`` times the slope
(the second-order term r^2 |H| / 2, |H| <= 2 A / s^2, is 0.2 m at 10 m on the paper's 7000 m, 2.5 km peak).
"""
from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import casadi as ca
import numpy as np

OUTSIDE_POLICIES = ("refuse", "sea-level")
REQUIRED_SMOOTHING = 0.003  # the clearance taper's smoothing (Clearance.required_expr), normalised by R_a
SLOPE_EPS = 1e-12          # smooths |grad| at a summit (squared slope units; 1e-6 of slope)
CLEARANCE_M = 609.6
APPROACH_RADIUS_M = 10_000.0


@dataclass(frozen=True)
class Clearance:
    """Required height above terrain: h_cl outside the approach zone around (x_rw, y_rw),
    tapering linearly to 0 at the threshold."""

    h_cl: float = CLEARANCE_M
    runway_xy: tuple[float, float] = (0.0, 0.0)
    approach_radius: float = APPROACH_RADIUS_M

    def distance(self, x, y):
        return np.hypot(np.asarray(x) - self.runway_xy[0], np.asarray(y) - self.runway_xy[1])

    def required(self, x, y):
        """numpy: h_cl * min(1, d / R_a)."""
        return self.h_cl * np.minimum(1.0, self.distance(x, y) / self.approach_radius)

    def required_expr(self, x, y):
        """CasADi, smooth, and never below :meth:`required`: min(a, b) ~ (a + b - sqrt((a - b)^2 +
        eps^2)) / 2 + eps / 2, which lies between min(a, b) and min(a, b) + eps / 2 (at most
        :data:`REQUIRED_SMOOTHING` / 2 of h_cl, 0.9 m of 2000 ft, above it). Without the eps / 2 it lay
        up to eps / 2 *below* (6 m with eps 0.02, at the approach zone's edge): a plan's nodes and
        repair points met it while the dense check, on the exact clearance, found them 5-6 m short,
        and no repair could close the gap (the F-16's and two Monte Carlo cases' segments "5-6 m
        below the terrain clearance and its buffer after 3 repairs", refused in flight)."""
        d = ca.sqrt((x - self.runway_xy[0]) ** 2 + (y - self.runway_xy[1]) ** 2 + 1.0)
        a, b, eps = 1.0, d / self.approach_radius, REQUIRED_SMOOTHING
        return self.h_cl * ((a + b - ca.sqrt((a - b) ** 2 + eps**2)) / 2 + eps / 2)

    def outside_zone(self, x, y) -> np.ndarray:
        return self.distance(x, y) >= self.approach_radius


class OutsideTerrain(ValueError):
    """A point beyond the terrain data's extent, where the terrain is unknown."""


class Terrain(Protocol):
    def elevation(self, x, y) -> np.ndarray:
        """Terrain elevation [m] at horizontal positions [m] (numpy, vectorised)."""

    def clearance_exprs(self, x, y, h, clearance: Clearance, lateral_m=0.0) -> list:
        """Symbolic constraints, each >= 0, for height h above terrain at (x, y): above the highest
        terrain within ``lateral_m`` horizontally (to first order, :data:`SLOPE_EPS`)."""

    def elevation_within(self, x, y, lateral_m=0.0) -> np.ndarray:
        """The highest terrain within ``lateral_m`` [m] of (x, y), to first order: the elevation
        plus ``lateral_m`` times the slope (per Gaussian peak, for a Max-Set-of-Gaussians)."""

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(north_min, north_max, east_min, east_max) [m] of the data."""


@dataclass(frozen=True)
class Peak:
    """One Gaussian: centre (x, y) [m], height A [m], widths sx, sy [m]."""

    x: float
    y: float
    height: float
    sx: float
    sy: float


@dataclass(frozen=True)
class GaussianTerrain:
    """Max-Set-of-Gaussians landscape (paper eq. 48) over a flat base at ``base`` [m]."""

    peaks: tuple[Peak, ...]
    base: float = 0.0
    bounds: tuple[float, float, float, float] = (-50_000.0, 50_000.0, -50_000.0, 50_000.0)

    def _g(self, p: Peak, x, y, exp=np.exp):
        return p.height * exp(-((x - p.x) / p.sx) ** 2 - ((y - p.y) / p.sy) ** 2)

    def elevation(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = np.full(np.broadcast(x, y).shape, self.base)
        for p in self.peaks:
            z = np.maximum(z, self._g(p, x, y))
        return z

    def _lifted(self, p: Peak, x, y, lateral_m, exp=np.exp, sqrt=np.sqrt):
        """Peak ``p`` at (x, y) plus ``lateral_m`` times its slope, |grad g| =
        2 g sqrt(((x - x_p)/s_x^2)^2 + ((y - y_p)/s_y^2)^2) (smoothed by SLOPE_EPS at the summit)."""
        g = self._g(p, x, y, exp)
        grad = 2 * g * sqrt(((x - p.x) / p.sx**2) ** 2 + ((y - p.y) / p.sy**2) ** 2 + SLOPE_EPS)
        return g + lateral_m * grad

    def elevation_within(self, x, y, lateral_m=0.0) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = np.full(np.broadcast(x, y, lateral_m).shape, self.base)
        for p in self.peaks:
            z = np.maximum(z, self._lifted(p, x, y, lateral_m))
        return z

    def clearance_exprs(self, x, y, h, clearance: Clearance, lateral_m=0.0) -> list:
        req = clearance.required_expr(x, y)
        return [h - self.base - req] + [h - self._lifted(p, x, y, lateral_m, ca.exp, ca.sqrt) - req
                                        for p in self.peaks]

    @property
    def extent(self):
        return self.bounds


def _no_lateral(lateral_m) -> bool:
    return isinstance(lateral_m, (int, float)) and lateral_m == 0


def dem_rows(h, z, slope, required, lateral_m, outside: str) -> list:
    """A DEM's clearance rows at a point (>= 0): h above the spline's elevation ``z`` there, raised by
    ``lateral_m`` times its ``slope`` (None where no lateral allowance is asked), by the required
    clearance; and above sea level too where the DEM's ``outside`` policy is "sea-level"."""
    if not _no_lateral(lateral_m):
        z = z + lateral_m * slope
    return [h - z - required] + ([h - required] if outside == "sea-level" else [])


@dataclass(frozen=True, eq=False)
class GridTerrain:
    """A DEM in the planner's local north-east frame (:mod:`planner.frame`): elevation
    ``z[i, j]`` [m] at north ``x[i]`` and east ``y[j]`` [m] from an origin.

    Outside its extent a DEM knows nothing: :meth:`elevation` refuses points beyond it
    (:class:`OutsideTerrain`) unless ``outside = "sea-level"`` is asked for explicitly, when the
    terrain there is taken as 0 m."""

    x: np.ndarray          # north [m], increasing
    y: np.ndarray          # east [m], increasing
    z: np.ndarray          # elevation [m], shape (len(x), len(y))
    name: str = "dem"
    outside: str = "refuse"
    origin: object = None  # planner.geo.Origin of a geo-referenced DEM (its local frame's origin), else None

    def __post_init__(self):
        if self.z.ndim != 2 or self.z.shape != (len(self.x), len(self.y)):
            raise ValueError(f"DEM elevation shape {self.z.shape} does not match the axes: (north {len(self.x)}, "
                             f"east {len(self.y)}) expected")
        if len(self.x) < 4 or len(self.y) < 4:
            raise ValueError(f"DEM needs at least 4 x 4 points for its cubic spline, got {self.z.shape}")
        if not (np.all(np.diff(self.x) > 0) and np.all(np.diff(self.y) > 0)):
            raise ValueError("DEM axes must be strictly increasing (north and east)")
        if not np.all(np.isfinite(self.z)):
            raise ValueError("DEM holds NaN or infinite elevations; fill the voids first")
        if self.outside not in OUTSIDE_POLICIES:
            raise ValueError(f"outside must be one of {OUTSIDE_POLICIES}, got {self.outside!r}")
        # CasADi's grid order is (x, y) with x running fastest: column-major z[i, j]
        object.__setattr__(self, "_spline", ca.interpolant(self.name, "bspline", [self.x, self.y],
                                                          self.z.ravel(order="F")))
        from scipy.interpolate import RectBivariateSpline
        object.__setattr__(self, "_np", RectBivariateSpline(self.x, self.y, self.z, kx=3, ky=3))
        # the spline's gradient, built once (every node of every NLP's lateral buffer calls it)
        xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
        object.__setattr__(self, "_gradient", ca.Function(f"{self.name}_grad", [xs, ys], [
            ca.jacobian(self._spline(ca.vertcat(xs, ys)), ca.vertcat(xs, ys))]))

    @classmethod
    def from_lonlat(cls, lon: np.ndarray, lat: np.ndarray, z: np.ndarray, name: str = "dem",
                    sea_level_floor: bool = True, origin=None) -> "GridTerrain":
        """A geographic grid (WGS-84 degrees; ``z[i_lat, j_lon]``) resampled onto a regular grid of
        the local frame about ``origin`` (default: the grid's centre) through :mod:`planner.geo`:
        the largest north-east rectangle inside the grid's footprint, with as many points as the
        grid, bilinear in latitude and longitude; water (< 0) floored at sea level where asked."""
        from scipy.interpolate import RegularGridInterpolator

        from planner.geo import Origin

        lon, lat, z = np.asarray(lon, float), np.asarray(lat, float), np.asarray(z, float)
        if z.ndim != 2 or z.shape != (len(lat), len(lon)):
            raise ValueError(f"DEM elevation shape {z.shape} does not match (latitude {len(lat)}, "
                             f"longitude {len(lon)})")
        if lat[0] > lat[-1]:
            lat, z = lat[::-1], z[::-1]
        if lon[0] > lon[-1]:
            lon, z = lon[::-1], z[:, ::-1]
        if not (np.all(np.diff(lat) > 0) and np.all(np.diff(lon) > 0)):
            raise ValueError("DEM latitudes and longitudes must be strictly monotonic")
        if lat[0] <= -90.0 or lat[-1] >= 90.0:
            raise ValueError("DEM latitudes must lie strictly between -90 and 90 deg")
        origin = origin or Origin(float(lat.mean()), float(lon.mean()))
        n_s, _ = origin.to_local(lat[0], lon)           # the footprint's four edges, in the local frame
        n_n, _ = origin.to_local(lat[-1], lon)
        _, e_w = origin.to_local(lat, lon[0])
        _, e_e = origin.to_local(lat, lon[-1])
        north = np.linspace(n_s.max(), n_n.min(), len(lat))
        east = np.linspace(e_w.max(), e_e.min(), len(lon))
        if not (north[0] < north[-1] and east[0] < east[-1]):
            raise ValueError("the DEM's footprint holds no north-east rectangle in the local frame")
        N, E = np.meshgrid(north, east, indexing="ij")
        qlat, qlon = origin.to_geodetic(N, E)
        qlon = qlon + 360.0 * np.round((lon.mean() - qlon) / 360.0)   # the DEM's longitude convention
        zq = RegularGridInterpolator((lat, lon), z, method="linear")(
            np.stack([np.clip(qlat, lat[0], lat[-1]), np.clip(qlon, lon[0], lon[-1])], axis=-1))
        if sea_level_floor:
            zq = np.maximum(zq, 0.0)
        return cls(north, east, zq, name, origin=origin)

    def with_outside(self, outside: str) -> "GridTerrain":
        return GridTerrain(self.x, self.y, self.z, self.name, outside, self.origin)

    @classmethod
    def load(cls, path: str | Path, origin=None) -> "GridTerrain":
        """``.npz`` (matplotlib's sample DEM conventions: ``topo``/``longitude``/``latitude`` or
        ``elevation`` with ``xmin, xmax, ymin, ymax``; or ``x``, ``y``, ``z`` in metres) or
        GeoTIFF (needs ``rasterio``). ``sample:NAME`` loads matplotlib's sample data. A geographic
        DEM is resampled into the local frame about ``origin`` (default its centre); a DEM in metres
        is already in it."""
        path = str(path)
        if path.startswith("sample:"):
            import matplotlib.cbook as cbook
            data = cbook.get_sample_data(path.split(":", 1)[1])
            return cls._from_npz(data, path, origin)
        if path.lower().endswith((".tif", ".tiff")):
            try:
                import rasterio
            except ImportError:
                raise ValueError(f"{path}: reading GeoTIFF needs rasterio (pip install rasterio), "
                                 "or convert the DEM to .npz with north_m, east_m, elevation_m arrays") from None
            with rasterio.open(path) as src:
                z = src.read(1).astype(float)
                t = src.transform
                lon = t.c + t.a * (np.arange(src.width) + 0.5)
                lat = t.f + t.e * (np.arange(src.height) + 0.5)
            return cls.from_lonlat(lon, lat, z, Path(path).stem, origin=origin)
        try:
            with np.load(path) as data:
                return cls._from_npz(data, path, origin)
        except (EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as exc:
            raise ValueError(f"{path} is not a readable .npz file ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _from_npz(cls, d, name, origin=None):
        keys = set(d.files)
        if {"north_m", "east_m", "elevation_m"} <= keys:
            return cls(np.asarray(d["north_m"], float), np.asarray(d["east_m"], float),
                       np.asarray(d["elevation_m"], float), "dem")
        if {"x", "y", "z"} <= keys:
            raise ValueError(f"{name}: arrays x, y, z do not say which axis is north; name them north_m, east_m "
                             "and elevation_m[i_north, j_east] (metres, the planner's north-east frame)")
        if {"topo", "longitude", "latitude"} <= keys:
            return cls.from_lonlat(d["longitude"], d["latitude"], d["topo"], "dem", origin=origin)
        if {"elevation", "xmin", "xmax", "ymin", "ymax"} <= keys:
            z = np.asarray(d["elevation"], float)
            lon = np.linspace(float(d["xmin"]), float(d["xmax"]), z.shape[1])
            lat = np.linspace(float(d["ymin"]), float(d["ymax"]), z.shape[0])
            return cls.from_lonlat(lon, lat, z, "dem", origin=origin)
        raise ValueError(f"{name}: unknown DEM layout {sorted(keys)}; give north_m, east_m and "
                         "elevation_m[i_north, j_east] arrays in metres")

    def spline_coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The interpolating spline's knots north and east [m] and coefficients [m] (FITPACK's, the
        spline :meth:`elevation` evaluates; :mod:`planner.dem_spline` gives them to the NLP)."""
        tx, ty, c = self._np.tck
        return np.asarray(tx), np.asarray(ty), np.asarray(c)

    def covers(self, x, y) -> np.ndarray:
        """Whether the points (north x, east y) [m] lie inside the DEM's extent."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return (x >= self.x[0]) & (x <= self.x[-1]) & (y >= self.y[0]) & (y <= self.y[-1])

    def elevation(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        inside = self.covers(x, y)
        if self.outside == "refuse" and not np.all(inside):
            k = int((~inside).sum())
            i = int(np.flatnonzero(~inside.ravel())[0])
            raise OutsideTerrain(f"{k} point(s) lie outside the DEM {self.name!r} (north {self.x[0]:.0f} .. "
                                 f"{self.x[-1]:.0f} m, east {self.y[0]:.0f} .. {self.y[-1]:.0f} m), e.g. north "
                                 f"{x.ravel()[i]:.0f} m, east {y.ravel()[i]:.0f} m; keep the start, runway and "
                                 "path inside it, or set [terrain] outside = \"sea-level\"")
        xc = np.clip(x, self.x[0], self.x[-1])
        yc = np.clip(y, self.y[0], self.y[-1])
        z = self._np.ev(xc.ravel(), yc.ravel()).reshape(x.shape)
        return np.where(inside, z, 0.0)

    def elevation_within(self, x, y, lateral_m=0.0) -> np.ndarray:
        z = self.elevation(x, y)
        if np.all(np.asarray(lateral_m) == 0):
            return z
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        xc, yc = np.clip(x, self.x[0], self.x[-1]).ravel(), np.clip(y, self.y[0], self.y[-1]).ravel()
        slope = np.hypot(self._np.ev(xc, yc, dx=1), self._np.ev(xc, yc, dy=1)).reshape(x.shape)
        return z + np.asarray(lateral_m) * np.where(self.covers(x, y), slope, 0.0)

    def clearance_exprs(self, x, y, h, clearance: Clearance, lateral_m=0.0) -> list:
        # the NLP sees the DEM clamped at its edge (smooth inside); points that leave the DEM are
        # caught by the dense verification (refused) or, with outside = "sea-level", constrained
        # against sea level as well
        xc = ca.fmin(ca.fmax(x, float(self.x[0])), float(self.x[-1]))
        yc = ca.fmin(ca.fmax(y, float(self.y[0])), float(self.y[-1]))
        z = self._spline(ca.vertcat(xc, yc))
        slope = (None if _no_lateral(lateral_m) else ca.sqrt(ca.sumsqr(self._gradient(xc, yc)) + SLOPE_EPS))
        return dem_rows(h, z, slope, clearance.required_expr(x, y), lateral_m, self.outside)

    @property
    def extent(self):
        return (float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1]))
