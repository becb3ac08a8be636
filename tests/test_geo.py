"""Geography (planner.geo): WGS-84 latitude/longitude <-> the local north-east frame, geographic
scenarios, GeoJSON and KML output; checked against geodesic truth (Vincenty's inverse), an
analytic bound and the meridians' convergence, each with a negative control."""
from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.geo import Origin, Site, feature_collection, write_geographic
from planner.scenario import Scenario, ScenarioError

R = 6_371_000.0


@settings(max_examples=60, deadline=None)
@given(lat0=st.floats(-80, 80), lon0=st.floats(-180, 180), dlat=st.floats(-1.5, 1.5), dlon=st.floats(-1.5, 1.5))
def test_round_trip_is_sub_millimetre(lat0, lon0, dlat, dlon):
    o = Origin(lat0, lon0)
    lat = float(np.clip(lat0 + dlat, -85, 85))
    x, y = o.to_local(lat, lon0 + dlon)
    la, lo = o.to_geodetic(x, y)
    x2, y2 = o.to_local(la, lo)
    assert float(np.hypot(x2 - x, y2 - y)) < 1e-3


def test_round_trip_needs_the_depth_below_the_tangent_plane():
    """Negative control: inverting with the point *on* the tangent plane (depth 0, the naive
    inverse) misses by metres at 60 km, far beyond the millimetre the real inverse keeps."""
    import pymap3d

    o = Origin(49.0, -123.0)
    x, y = 40_000.0, 45_000.0
    la, lo, _ = pymap3d.ned2geodetic(x, y, 0.0, o.lat_deg, o.lon_deg, 0.0)
    x2, y2 = o.to_local(la, lo)
    assert float(np.hypot(x2 - x, y2 - y)) > 0.5
    la, lo = o.to_geodetic(x, y)
    x3, y3 = o.to_local(la, lo)
    assert float(np.hypot(x3 - x, y3 - y)) < 1e-3


@pytest.mark.parametrize("bearing_deg", [0.0, 37.0, 90.0, 200.0, 315.0])
@pytest.mark.parametrize("s_km", [10.0, 50.0, 100.0])
def test_local_distance_and_bearing_match_the_geodesic(bearing_deg, s_km):
    """A point s along the geodesic on bearing b from the origin (Vincenty's direct problem) lies
    in the local frame at distance s within the tangent plane's analytic error s^3 / (6 R^2)
    (plus 0.1 m) and on bearing b within 0.01 deg (x north, y east, clockwise from north)."""
    from pymap3d.vincenty import vreckon

    o = Origin(49.0, -123.0)
    lat, lon = vreckon(o.lat_deg, o.lon_deg, s_km * 1e3, bearing_deg)
    x, y = o.to_local(lat, lon)
    s = s_km * 1e3
    assert abs(float(np.hypot(x, y)) - s) < s**3 / (6 * R**2) * 1.5 + 0.1
    b = math.degrees(math.atan2(float(y), float(x))) % 360.0
    assert min(abs(b - bearing_deg), 360 - abs(b - bearing_deg)) < 0.01


def test_swapped_axes_are_caught():
    """Negative control of the bearing check: reading (x, y) as (east, north) puts a point due
    north-north-east on the wrong side of the diagonal."""
    from pymap3d.vincenty import vreckon

    o = Origin(49.0, -123.0)
    x, y = o.to_local(*vreckon(o.lat_deg, o.lon_deg, 20e3, 20.0))
    assert abs(math.degrees(math.atan2(float(y), float(x))) - 20.0) < 0.01
    assert abs(math.degrees(math.atan2(float(x), float(y))) - 20.0) > 10.0


def test_true_heading_turns_by_the_meridians_convergence():
    """At the origin a true heading is the local one; 100 km east of it at 49 deg N true north
    is turned west by the meridians' convergence, dlon sin(lat) ~ 1.04 deg."""
    o = Origin(49.0, -123.0)
    assert o.heading_to_local(49.0, -123.0, 0.7) == pytest.approx(0.7, abs=1e-6)
    lat, lon = o.to_geodetic(0.0, 100_000.0)
    psi = o.heading_to_local(float(lat), float(lon), 0.0)
    dlon = math.radians(float(lon) - o.lon_deg)
    assert math.degrees(psi) == pytest.approx(-math.degrees(dlon * math.sin(math.radians(49.0))), abs=0.03)
    assert abs(math.degrees(psi)) > 0.9                    # negative control: no conversion would be 0
    assert o.heading_to_true(0.0, 100_000.0, psi) == pytest.approx(0.0, abs=1e-5)


def _geo_scenario(tmp_path, extra: str = "", runways: str | None = None, start: str | None = None):
    start = start or "lat_deg = 49.20\nlon_deg = -124.60"
    runways = runways or textwrap.dedent("""
        [[runways]]
        name = "CYQQ Comox"
        lat_deg = 49.7108
        lon_deg = -124.8867
        h_m = 26.0
        heading_deg = 120.0

        [[runways]]
        name = "CYVR Vancouver"
        lat_deg = 49.1939
        lon_deg = -123.1844
        h_m = 4.0
        """)
    text = textwrap.dedent(f"""
        [failure]
        degree_deg = 10.0
        [start]
        {{start}}
        h_m = 6000.0
        heading_deg = 90.0
        {{runways}}
        [terrain]
        kind = "dem"
        path = "sample:topobathy.npz"
        {extra}
        """).replace("{start}", start).replace("{runways}", runways)
    p = tmp_path / "geo.toml"
    p.write_text(text)
    return p


def test_geographic_scenario_places_the_runways(tmp_path):
    sc = Scenario.load(_geo_scenario(tmp_path))
    assert [n for n, _ in sc.candidates] == ["CYQQ Comox", "CYVR Vancouver"]
    (name, rw), = [c for c in sc.candidates if c[0] == "CYQQ Comox"]
    lat, lon = sc.origin.to_geodetic(rw.x, rw.y)
    assert (float(lat), float(lon)) == pytest.approx((49.7108, -124.8867), abs=1e-7)
    assert rw.heading is not None and abs(math.degrees(rw.heading) - 120.0) > 0.3   # convergence applied
    other = sc.for_runway("CYVR Vancouver")
    assert other.runway is dict(sc.candidates)["CYVR Vancouver"]
    assert other.clearance.runway_xy == (other.runway.x, other.runway.y)


@pytest.mark.parametrize("change, message", [
    ({"start": "x_m = 0.0\ny_m = 0.0\nlat_deg = 49.2\nlon_deg = -124.6"}, "not both"),
    ({"start": "lat_deg = 49.2"}, "both lat_deg and lon_deg"),
    ({"runways": "[[runways]]\nname = \"A\"\nx_m = 0.0\ny_m = 0.0\nh_m = 100.0\n[[runways]]\nname = \"A\"\n"
                 "x_m = 1000.0\ny_m = 0.0\nh_m = 100.0"}, "names must differ"),
    ({"runways": "[runway]\nx_m = 0.0\ny_m = 0.0\nh_m = 500.0\n[[runways]]\nx_m = 0.0\ny_m = 0.0\nh_m = 500.0"},
     "one of the two"),
    ({"runways": "[[runways]]\nname = \"Nanaimo\"\nlat_deg = 49.0522\nlon_deg = -123.8700\nh_m = 28.0"},
     "inside the terrain"),
])
def test_bad_geographic_input_is_refused_with_the_key(tmp_path, change, message):
    with pytest.raises(ScenarioError, match=message):
        Scenario.load(_geo_scenario(tmp_path, **change))


def test_lat_lon_needs_an_origin_on_gaussian_terrain(tmp_path):
    p = tmp_path / "g.toml"
    base = textwrap.dedent("""
        [failure]
        degree_deg = 10.0
        [start]
        lat_deg = 1.0
        lon_deg = 1.0
        h_m = 6000.0
        [runway]
        x_m = 16000.0
        y_m = 19000.0
        h_m = 0.0
        [terrain]
        kind = "gaussians"
        """)
    p.write_text(base)
    with pytest.raises(ScenarioError, match=r"add \[origin\]"):
        Scenario.load(p)
    p.write_text(base + "[origin]\nlat_deg = 1.0\nlon_deg = 1.0\n")
    sc = Scenario.load(p)
    assert (sc.start.x, sc.start.y) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_geojson_and_kml_land_on_the_runway(tmp_path):
    """A path ending at a runway's threshold, written at a geographic origin, ends in the GeoJSON
    on the runway's latitude and longitude within 10 m (read back with json and geojson); its
    coordinates are [longitude, latitude, altitude]. The KML holds both paths."""
    import geojson
    from pymap3d.vincenty import vdist

    o = Origin(49.00668, -124.0)
    rw_lat, rw_lon = 49.7108, -124.8867
    xr, yr = o.to_local(rw_lat, rw_lon)
    t = np.linspace(0.0, 1.0, 50)
    path = (float(xr) * t, float(yr) * t, 6000.0 * (1 - t) + 26.0 * t)
    write_geographic(tmp_path, o, {"planned": path, "flown": path}, [Site("CYQQ", float(xr), float(yr), 26.0)],
                     "frame")
    d = json.loads((tmp_path / "trajectory.geojson").read_text())
    fc = geojson.loads(json.dumps(d))
    assert fc.is_valid
    lines = {f["properties"]["name"]: f["geometry"]["coordinates"] for f in d["features"]
             if f["geometry"]["type"] == "LineString"}
    lon, lat, alt = lines["planned"][-1]
    assert vdist(lat, lon, rw_lat, rw_lon)[0] < 10.0
    assert alt == pytest.approx(26.0)
    assert lon == pytest.approx(rw_lon, abs=1e-3) and lat == pytest.approx(rw_lat, abs=1e-3)   # [lon, lat]
    assert abs(lon - rw_lat) > 100.0                       # negative control: [lat, lon] order would fail it
    kml = (tmp_path / "trajectory.kml").read_text()
    assert kml.count("<LineString") == 2 and "absolute" in kml and "-124.8867" in kml


def test_feature_collection_skips_non_finite_samples():
    fc = feature_collection(Origin(), {"flown": (np.array([0.0, np.nan, 10.0]), np.zeros(3), np.ones(3))}, [], "f")
    assert len(fc["features"][0]["geometry"]["coordinates"]) == 2
