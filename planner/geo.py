"""Geography: WGS-84 latitude/longitude and the planner's local frame, and geographic output.

The planner's frame (:mod:`planner.frame`) is a flat-earth north-east frame about an
:class:`Origin`. Its horizontal coordinates are here defined exactly: a point at latitude
and longitude (lat, lon) has local (x north, y east) equal to the north and east components,
in the tangent plane of the WGS-84 ellipsoid at the origin, of the point *on the ellipsoid*
below it (``pymap3d.geodetic2ned`` at zero ellipsoidal height). The inverse finds that point
again (``pymap3d.ned2geodetic``, with the depth below the tangent plane solved for by fixed-
point iteration to sub-millimetre round trip). Altitude is not converted: h stays the height
above mean sea level of the DEM and the flat-earth model (SPEC §9), and files say so.

A flat-earth frame measures distances along the tangent plane: against the true distance
along the ellipsoid the error is about s^3 / (6 R^2) (0.5 m at 50 km, 4 m at 100 km from the
origin), and a true heading at a point away from the origin differs from its local heading by
the meridians' convergence (about 1 deg at 100 km east of the origin at 49 deg N):
:meth:`Origin.heading_to_local` converts it.

Written beside ``trajectory.h5`` (:func:`write_geographic`): ``trajectory.geojson`` (RFC 7946:
LineStrings of [longitude, latitude, altitude m] for the planned and the flown path, Points for
the start and every candidate runway) and ``trajectory.kml`` (Google Earth; absolute altitude,
i.e. above sea level).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ALTITUDE_REFERENCE = ("altitude above mean sea level [m] (the DEM's and the planner's h; the geoid-ellipsoid "
                      "separation is not applied)")
_ROUND_TRIP_ITERATIONS = 3     # depth below the tangent plane: each iteration gains ~1e-6 (s/R)^2 relative


@dataclass(frozen=True)
class Origin:
    """The geographic origin of the local frame: WGS-84 latitude and longitude [deg]."""

    lat_deg: float = 0.0
    lon_deg: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"origin latitude {self.lat_deg} deg must lie strictly between -90 and 90 deg")
        if not (math.isfinite(self.lon_deg) and -360.0 <= self.lon_deg <= 360.0):
            raise ValueError(f"origin longitude {self.lon_deg} deg must lie within -360 .. 360 deg")

    def to_local(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """(x north, y east) [m] of latitudes and longitudes [deg] (arrays broadcast)."""
        import pymap3d

        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, float), np.asarray(lon_deg, float))
        n, e, _ = pymap3d.geodetic2ned(lat, lon, np.zeros_like(lat), self.lat_deg, self.lon_deg, 0.0)
        return np.asarray(n, float), np.asarray(e, float)

    def to_geodetic(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) [deg] of local (x north, y east) [m], longitude in -180 .. 180."""
        import pymap3d

        n, e = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        d = (n**2 + e**2) / (2 * 6_371_000.0)             # the ellipsoid's drop below the tangent plane
        for _ in range(_ROUND_TRIP_ITERATIONS):
            lat, lon, alt = pymap3d.ned2geodetic(n, e, d, self.lat_deg, self.lon_deg, 0.0)
            d = d + np.asarray(alt, float)
        lon = (np.asarray(lon, float) + 180.0) % 360.0 - 180.0
        return np.asarray(lat, float), lon

    def heading_to_local(self, lat_deg: float, lon_deg: float, true_heading_rad: float) -> float:
        """The local-frame heading [rad] of a true heading (clockwise from true north) at a point."""
        import pymap3d

        la, lo, _ = pymap3d.aer2geodetic(math.degrees(true_heading_rad), 0.0, 100.0, lat_deg, lon_deg, 0.0)
        (x0, x1), (y0, y1) = self.to_local([lat_deg, float(la)], [lon_deg, float(lo)])
        return math.atan2(y1 - y0, x1 - x0)

    def heading_to_true(self, x: float, y: float, local_heading_rad: float) -> float:
        """The true heading [rad] at local (x, y) of a local-frame heading."""
        lat, lon = self.to_geodetic([x, x + 100.0 * math.cos(local_heading_rad)],
                                    [y, y + 100.0 * math.sin(local_heading_rad)])
        import pymap3d

        az, _, _ = pymap3d.geodetic2aer(lat[1], lon[1], 0.0, lat[0], lon[0], 0.0)
        return math.radians(float(az))

    def as_dict(self) -> dict:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg}


@dataclass(frozen=True)
class Site:
    """A named point for the map: local (x north, y east) [m], altitude h [m]."""

    name: str
    x: float
    y: float
    h: float
    properties: tuple[tuple[str, object], ...] = ()


def _coords(origin: Origin, x, y, h) -> list[list[float]]:
    lat, lon = origin.to_geodetic(x, y)
    return [[round(float(a), 7), round(float(b), 7), round(float(c), 1)] for a, b, c in
            zip(lon, lat, np.asarray(h, float))]


def feature_collection(origin: Origin, paths: dict[str, tuple], sites: list[Site], frame: str):
    """The GeoJSON FeatureCollection of ``paths`` (name -> (x, y, h) arrays) and ``sites``."""
    import geojson

    feats = []
    for name, (x, y, h) in paths.items():
        keep = np.isfinite(np.asarray(x, float)) & np.isfinite(np.asarray(y, float)) & np.isfinite(np.asarray(h, float))
        c = _coords(origin, np.asarray(x)[keep], np.asarray(y)[keep], np.asarray(h)[keep])
        feats.append(geojson.Feature(geometry=geojson.LineString(c), properties={"name": name, "kind": "path"}))
    for s in sites:
        c = _coords(origin, [s.x], [s.y], [s.h])[0]
        feats.append(geojson.Feature(geometry=geojson.Point(c), properties={"name": s.name, **dict(s.properties)}))
    fc = geojson.FeatureCollection(feats)
    fc["properties"] = {"origin": origin.as_dict(), "altitude": ALTITUDE_REFERENCE, "local_frame": frame}
    if not fc.is_valid:
        raise ValueError(f"invalid GeoJSON written: {fc.errors()}")
    return fc


def write_geojson(path: Path, origin: Origin, paths: dict[str, tuple], sites: list[Site], frame: str) -> Path:
    fc = feature_collection(origin, paths, sites, frame)
    Path(path).write_text(json.dumps(fc, indent=1))
    return Path(path)


_KML_COLOURS = {"planned": "ff0000ff", "flown": "ffff0000"}     # aabbggrr: red, blue (the figures' colours)


def write_kml(path: Path, origin: Origin, paths: dict[str, tuple], sites: list[Site]) -> Path:
    """KML for Google Earth: each path a LineString at absolute altitude (above sea level)."""
    import simplekml

    kml = simplekml.Kml(name=Path(path).stem)
    for name, (x, y, h) in paths.items():
        keep = np.isfinite(np.asarray(x, float)) & np.isfinite(np.asarray(h, float))
        c = _coords(origin, np.asarray(x)[keep], np.asarray(y)[keep], np.asarray(h)[keep])
        ls = kml.newlinestring(name=name, coords=[tuple(p) for p in c])
        ls.altitudemode = simplekml.AltitudeMode.absolute
        ls.style.linestyle.color = _KML_COLOURS.get(name, "ff00ffff")
        ls.style.linestyle.width = 3
    for s in sites:
        (lon, lat, alt), = _coords(origin, [s.x], [s.y], [s.h])
        p = kml.newpoint(name=s.name, coords=[(lon, lat, alt)])
        p.altitudemode = simplekml.AltitudeMode.absolute
        p.description = ", ".join(f"{k}: {v}" for k, v in s.properties)
    kml.save(str(path))
    return Path(path)


def scenario_sites(sc, summary: dict | None = None) -> list[Site]:
    """The start and every candidate runway of a scenario, with the ranking of ``summary`` if any
    (:mod:`planner.sites`) and which runway was flown."""
    ranked = {r["name"]: r for r in (summary or {}).get("runways", [])}
    chosen = (summary or {}).get("runway")
    out = [Site("start", sc.start.x, sc.start.y, sc.start.h, (("kind", "start"),
                                                              ("heading_true_deg", round(math.degrees(
                                                                  sc.origin.heading_to_true(sc.start.x, sc.start.y,
                                                                                            sc.start.psi)), 2))))]
    for name, rw in sc.candidates:
        props = [("kind", "runway"), ("flown", name == chosen)]
        if rw.heading is not None:
            props.append(("heading_true_deg", round(math.degrees(sc.origin.heading_to_true(rw.x, rw.y, rw.heading))
                                                    % 360.0, 2)))
        if name in ranked:
            props += [("rank", ranked[name]["rank"]), ("verdict", ranked[name]["verdict"])]
        out.append(Site(name, rw.x, rw.y, rw.h, tuple(props)))
    return out


def write_geographic(out: Path, origin: Origin, paths: dict[str, tuple], sites: list[Site], frame: str) -> None:
    """``trajectory.geojson`` and ``trajectory.kml`` in ``out``."""
    write_geojson(Path(out) / "trajectory.geojson", origin, paths, sites, frame)
    write_kml(Path(out) / "trajectory.kml", origin, paths, sites)
