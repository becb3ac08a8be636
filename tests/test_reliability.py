"""No silent wrong answers, no lost files (issue 10): one regression test per defect found with
hostile input, each with the truth it checks named. The property-based tests that generate
whole files live in ``tests/test_properties.py``."""
from __future__ import annotations

import json
import math
import os
import signal
import stat
import subprocess
import textwrap
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from envelope.estimator import Estimator, EstimatorError
from models.exit_codes import ExitCode
from models.outputs import MARKER, OutputError, check_output_dir, check_output_file, publish_dir
from planner.scenario import Scenario, ScenarioError
from planner.terrain import GridTerrain, OutsideTerrain

R_EARTH = 6_371_000.0     # mean Earth radius: the test DEM is laid out on a sphere, independently of planner.geo
from tests.test_planner import MINI, _toml

ROOT = Path(__file__).resolve().parents[1]


def _py(*args, timeout=300, cwd=None):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd or ROOT)


def _one_line_error(p) -> str:
    """stderr holds one ``error:`` line and no traceback."""
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert lines, p.stderr
    return lines[0]


# ------------------------------------------------------------------ one frame: north-east-down
def _lonlat_dem(lat0=45.0, lon0=-120.0, hill_north_m=8660.0, hill_east_m=5000.0):
    """A geographic DEM (z[i_lat, j_lon]) with one 3000 m landmark at a known bearing."""
    lat = lat0 + np.linspace(-0.5, 0.5, 201)
    lon = lon0 + np.linspace(-0.7, 0.7, 281)
    dlat = np.rad2deg(hill_north_m / R_EARTH)
    dlon = np.rad2deg(hill_east_m / (R_EARTH * np.cos(np.deg2rad(lat0))))
    LA, LO = np.meshgrid(lat, lon, indexing="ij")
    d2 = ((LA - lat0 - dlat) / 0.02) ** 2 + ((LO - lon0 - dlon) / 0.03) ** 2
    return lon, lat, 3000.0 * np.exp(-d2)


def test_dem_landmark_lies_where_the_plan_heading_points():
    """A landmark 10 km from the centre on bearing 30 deg (north-north-east) is under the point
    the planner's kinematics reach flying heading 30 deg for 10 km: x north, y east, heading
    clockwise from north. (The old DEM frame, x east, put it at bearing 60 deg.)"""
    from planner.ocp import dynamics

    lon, lat, z = _lonlat_dem()
    ter = GridTerrain.from_lonlat(lon, lat, z)
    X = np.array([0.0, 0.0, 5000.0, np.deg2rad(30.0)])
    xdot = np.array(dynamics(X, np.array([100.0, 0.0, 0.0])), float).ravel()
    north, east = 100.0 * xdot[0], 100.0 * xdot[1]          # 100 s at 100 m/s
    assert (north, east) == pytest.approx((8660.3, 5000.0), abs=1.0)
    assert float(ter.elevation(north, east)) > 2900.0
    assert float(ter.elevation(east, north)) < 100.0        # negative control: the mirrored point


def test_real_dem_ocean_is_west():
    """matplotlib's topobathy sample (48-50 N, 126-122 W: Vancouver Island and the Strait of
    Georgia) has open water in the west and south, the Coast Mountains in the east and north;
    sampled through elevation(north, east)."""
    ter = GridTerrain.load("sample:topobathy.npz")
    x0, x1, y0, y1 = ter.extent
    n = np.linspace(x0, x1, 60)

    def water(N, E):
        return float(np.mean(ter.elevation(N, E) < 5.0))     # water floored at 0 m (spline ripple)

    N, E = np.meshgrid(n, np.linspace(y0, y0 + (y1 - y0) / 8, 10), indexing="ij")
    west = water(N, E)
    N, E = np.meshgrid(n, np.linspace(y1 - (y1 - y0) / 8, y1, 10), indexing="ij")
    east = water(N, E)
    e = np.linspace(y0, y1, 60)
    N, E = np.meshgrid(np.linspace(x0, x0 + (x1 - x0) / 4, 10), e, indexing="ij")
    south = water(N, E)
    N, E = np.meshgrid(np.linspace(x1 - (x1 - x0) / 4, x1, 10), e, indexing="ij")
    north = water(N, E)
    assert west > 0.5 and east < 0.15 and south > 0.6 and north < 0.3, (west, east, south, north)


def test_right_turn_is_clockwise_on_the_map(trimmer):
    """psidot > 0 is a right turn: the trim banks right wing down (phi > 0, SPEC §9 NED), and the
    planner's path turns clockwise seen from above with north up and east right."""
    from planner.ocp import dynamics

    r = trimmer("none").trim(3000.0, 70.0, 0.0, np.deg2rad(3.0))
    assert r.phi > 0
    X = np.array([0.0, 0.0, 3000.0, 0.0])
    pts = [X[:2].copy()]
    for _ in range(60):                          # 60 s of a 3 deg/s turn, Euler steps of 1 s
        X = X + np.array(dynamics(X, np.array([70.0, 0.0, np.deg2rad(3.0)])), float).ravel()
        pts.append(X[:2].copy())
    P = np.array(pts)
    e, n = P[:, 1], P[:, 0]                      # map coordinates: east right, north up
    signed_area = 0.5 * np.sum(e * np.roll(n, -1) - np.roll(e, -1) * n)
    assert signed_area < 0                       # clockwise
    assert e[5] > 0                              # from heading north, a right turn goes east


def test_old_xyz_dem_layout_is_refused(tmp_path):
    """x, y, z arrays do not say which axis is north: refused, never guessed."""
    p = tmp_path / "dem.npz"
    np.savez(p, x=np.arange(5.0), y=np.arange(6.0), z=np.zeros((6, 5)))
    with pytest.raises(ValueError, match="north_m"):
        GridTerrain.load(p)
    q = tmp_path / "ok.npz"
    np.savez(q, north_m=np.arange(5.0) * 1e3, east_m=np.arange(6.0) * 1e3, elevation_m=np.arange(30.0).reshape(5, 6))
    t = GridTerrain.load(q)
    assert float(t.elevation(2e3, 3e3)) == pytest.approx(15.0, abs=1e-6)      # z[i_north=2, j_east=3]


# ------------------------------------------------------------------ failure kind and coverage
def test_failure_kind_the_estimator_does_not_cover_is_refused():
    from planner.plan import check_scenario

    est = Estimator.load()
    sc = Scenario.from_dict({**MINI, "failure": {"kind": "aileron", "degree_deg": 10.0}})
    with pytest.raises(EstimatorError, match=r"does not cover aileron failures.*rudder jams of -25 \.\. 25"):
        check_scenario(sc, est)
    check_scenario(Scenario.from_dict(MINI), est)            # control: the rudder is covered


def test_failure_kind_refused_by_the_main_job(tmp_path):
    """The F-16's ailerons jammed, which no shipped estimator covers (the F-16's is of its rudder): one
    line naming what is shipped for it. (Every failure kind of the GTM has a shipped table now.)"""
    scen = tmp_path / "f16-aileron.toml"
    scen.write_text(_toml({**MINI, "aircraft": {"name": "f16"}, "failure": {"kind": "aileron", "degree_deg": 2.5}}))
    p = _py("pipelines.emergency", "--scenario", str(scen), "--out", str(tmp_path / "out"), timeout=120)
    line = _one_line_error(p)
    assert p.returncode == ExitCode.BAD_INPUT and "aileron failures of the f16" in line and "rudder jams" in line
    assert "for the f16" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("start,match", [({"h_m": 9000.0}, "start altitude"), ({"V_mps": 200.0}, "start airspeed")])
def test_start_outside_the_estimator_is_refused(start, match):
    from planner.plan import check_scenario

    sc = Scenario.from_dict({**MINI, "start": {**MINI["start"], **start}})
    with pytest.raises(EstimatorError, match=match):
        check_scenario(sc, Estimator.load())


# ------------------------------------------------------------------ feasible means every check
def test_trim_check_failures_make_a_plan_infeasible(gtm, monkeypatch):
    """A plan whose dense points the impaired aircraft cannot trim is not feasible."""
    import planner.plan as plan
    from envelope.trim import Trimmer

    real = plan.verify

    def with_trim_failures(*a, **k):
        import dataclasses

        return dataclasses.replace(real(*a, **k), trim_envelope_violations=7)

    sc = Scenario.from_dict(MINI)
    est = Estimator.load()
    tr = Trimmer(gtm, sc.failure_label, jit=False)
    good = plan.run(sc, "piecewise", est, tr)
    assert good.summary["feasible"], good.summary.get("reason")          # control
    monkeypatch.setattr(plan, "verify", with_trim_failures)
    bad = plan.run(sc, "piecewise", est, tr)
    assert not bad.summary["feasible"] and "7 that the impaired aircraft cannot trim" in bad.summary["reason"]


# ------------------------------------------------------------------ terrain beyond the DEM
def test_terrain_beyond_the_dem_is_refused_not_invented():
    ter = GridTerrain.load("sample:topobathy.npz")
    x0, x1, y0, y1 = ter.extent
    with pytest.raises(OutsideTerrain, match="outside the DEM"):
        ter.elevation(x1 + 400_000.0, 0.0)
    assert float(ter.with_outside("sea-level").elevation(x1 + 400_000.0, 0.0)) == 0.0
    assert float(ter.elevation(0.0, 0.0)) == pytest.approx(float(ter.with_outside("sea-level").elevation(0.0, 0.0)))


def test_runway_beyond_the_dem_is_refused():
    d = {**MINI, "terrain": {"kind": "dem", "path": "sample:topobathy.npz"},
         "runway": {"x_m": 400_000.0, "y_m": 0.0, "h_m": 0.0}}
    with pytest.raises(ScenarioError, match=r"\[runway\].*outside the DEM"):
        Scenario.from_dict(d)
    d["terrain"]["outside"] = "sea-level"
    assert Scenario.from_dict(d).terrain.outside == "sea-level"


# ------------------------------------------------------------------ every scenario key validated
@pytest.mark.parametrize("patch,match", [
    ({"terrain": {**MINI["terrain"], "clearence_m": 300.0}}, r"unknown key.*clearence_m.*\[terrain\]"),
    ({"start": {**MINI["start"], "speed": 50.0}}, r"unknown key.*speed.*\[start\]"),
    ({"runway": {**MINI["runway"], "elev": 3.0}}, r"unknown key.*elev.*\[runway\]"),
    ({"failure": {**MINI["failure"], "degres": 3.0}}, r"unknown key.*degres.*\[failure\]"),
    ({"terrain": {**MINI["terrain"], "peaks": [{**MINI["terrain"]["peaks"][0], "h": 1.0}]}}, r"peaks\[0\]"),
    ({"start": {**MINI["start"], "V_mps": True}}, r"\[start\] V_mps must be a number"),
    ({"start": {**MINI["start"], "h_m": "high"}}, r"\[start\] h_m must be a number"),
    ({"terrain": {**MINI["terrain"], "clearance_m": -100.0}}, r"\[terrain\] clearance_m"),
    ({"terrain": {**MINI["terrain"], "approach_radius_m": 0.0}}, r"\[terrain\] approach_radius_m"),
    ({"start": {**MINI["start"], "h_m": 20000.0}}, r"\[start\] h_m"),
    ({"start": {**MINI["start"], "V_mps": 0.0}}, r"\[start\] V_mps"),
    ({"planner": {**MINI["planner"], "segment_nodes": 0}}, r"\[planner\] segment_nodes"),
    ({"planner": {**MINI["planner"], "degree": 0}}, r"\[planner\] degree"),
    ({"planner": {**MINI["planner"], "segment_drop_m": -200.0}}, r"\[planner\] segment_drop_m"),
    ({"planner": {**MINI["planner"], "degree": 4.5}}, r"\[planner\] degree must be a whole number"),
    ({"planner": {**MINI["planner"], "frozen_envelope": "no"}}, r"\[planner\] frozen_envelope must be true"),
    ({"planner": {**MINI["planner"], "resolve_diverged_guides": 1}},
     r"\[planner\] resolve_diverged_guides must be true"),
    ({"planner": {**MINI["planner"], "continuation": [100, 20]}}, r"\[planner\] continuation must increase"),
    ({"terrain": {**MINI["terrain"], "path": "x.npz"}}, r"do not apply to kind = 'gaussians'"),
    ({"terrain": {"kind": "dem", "path": "sample:topobathy.npz", "outside": "clamp"}}, r"\[terrain\] outside"),
])
def test_every_scenario_key_is_validated(patch, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict({**MINI, **patch})


def test_scenario_files_that_are_not_toml_text(tmp_path):
    b = tmp_path / "bin.toml"
    b.write_bytes(bytes(range(256)))
    with pytest.raises(ScenarioError, match="not UTF-8"):
        Scenario.load(b)
    t = tmp_path / "dem.npz"
    np.savez(t, north_m=np.arange(5.0), east_m=np.arange(5.0), elevation_m=np.zeros((5, 5)))
    t.write_bytes(t.read_bytes()[:100])                            # truncated
    with pytest.raises(ScenarioError, match="not a readable .npz"):
        Scenario.from_dict({**MINI, "terrain": {"kind": "dem", "path": str(t)}})


# ------------------------------------------------------------------ estimator files cross-checked
def _copy_estimator(tmp_path) -> Path:
    from envelope.estimator import default_path

    d = tmp_path / "est"
    d.mkdir()
    for f in ("weights.npz", "meta.json"):
        (d / f).write_bytes((default_path() / f).read_bytes())
    return d


@pytest.mark.parametrize("edit,match", [
    (lambda m: m.update(K=32), r"K = 32 .*holds 65 networks"),
    (lambda m: m.pop("input_lo"), r"lacks key\(s\) \['input_lo'\]"),
    (lambda m: m.update(hidden=16), "hidden = 16"),
    (lambda m: m.update(V_range=[100, 26]), "ranges are malformed"),
])
def test_estimator_metadata_must_match_the_weights(tmp_path, edit, match):
    d = _copy_estimator(tmp_path)
    Estimator.load(d)                                              # control: the copy loads
    meta = json.loads((d / "meta.json").read_text())
    edit(meta)
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(EstimatorError, match=match):
        Estimator.load(d)


def test_truncated_estimator_weights(tmp_path):
    d = _copy_estimator(tmp_path)
    w = d / "weights.npz"
    w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])
    with pytest.raises(EstimatorError, match="cannot load an estimator"):
        Estimator.load(d)


def test_evaluate_checks_the_database(smoke_db, tmp_path):
    """A damaged database is refused; one the estimator was not trained on is said so; an
    estimator with another number of boundary points is refused."""
    import h5py

    from envelope import store
    from envelope.train import train

    est = tmp_path / "tiny"
    train(store.read_boundaries(smoke_db), hold_out=(10.0,), hidden=4, max_epochs=20, patience=10,
          progress=False, calibrate=False).save(est)
    meta = json.loads((est / "meta.json").read_text())
    meta["db_sha256"] = "0" * 64                                     # as if trained on another database
    (est / "meta.json").write_text(json.dumps(meta))
    k = _py("envelope.evaluate", "--mfe-db", str(smoke_db), "--degrees", "10")      # the shipped estimator: K = 64
    assert k.returncode == ExitCode.BAD_INPUT and "boundary points" in _one_line_error(k)

    bad = tmp_path / "bad.h5"
    bad.write_bytes(smoke_db.read_bytes())
    with h5py.File(bad, "r+") as f:
        f["boundary_V"][0, 0, 0, 0] = 1.0                              # content no longer matches its digest
    p = _py("envelope.evaluate", "--db", str(bad), "--estimator", str(est), "--degrees", "10")
    assert p.returncode == ExitCode.BAD_INPUT and "digest" in _one_line_error(p)
    q = _py("envelope.evaluate", "--db", str(smoke_db), "--estimator", str(est), "--degrees", "abc")
    assert q.returncode == ExitCode.BAD_INPUT and "--degrees" in _one_line_error(q)
    r = _py("envelope.evaluate", "--db", str(smoke_db), "--estimator", str(est), "--degrees", "10", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["same_database_as_training"] is False and "not the database" in r.stderr


# ------------------------------------------------------------------ never delete what is not ours
def test_output_dir_of_the_user_is_never_emptied(tmp_path):
    notes = tmp_path / "mine" / "notes.txt"
    notes.parent.mkdir()
    notes.write_text("my notes")
    with pytest.raises(OutputError, match="not an output of mfeplan"):
        check_output_dir(notes.parent)
    with pytest.raises(OutputError, match="not an output of mfeplan"):
        check_output_dir(notes.parent / "sub" / "..")              # resolves to mine/
    with pytest.raises(OutputError):
        check_output_dir(Path("."))
    with pytest.raises(OutputError, match="existing file"):
        check_output_dir(notes)
    with pytest.raises(OutputError, match="not an output of mfeplan"):
        publish_dir(notes.parent, lambda d: (d / "x").write_text("x"))
    assert notes.read_text() == "my notes" and sorted(p.name for p in notes.parent.iterdir()) == ["notes.txt"]


def test_an_output_written_before_the_marker_is_recognised(tmp_path):
    old = tmp_path / "paper"
    old.mkdir()
    for n in ("summary.json", "trajectory.csv", "report.html", "contour_map.png"):
        (old / n).write_text("x")
    assert check_output_dir(old) == old
    (old / "notes.txt").write_text("mine")                       # control: anything else makes it the user's
    with pytest.raises(OutputError, match="not an output of mfeplan"):
        check_output_dir(old)


def test_output_dir_replaces_only_its_own_output(tmp_path):
    out = tmp_path / "run"
    publish_dir(out, lambda d: (d / "a.txt").write_text("1"))
    assert (out / MARKER).is_file() and (out / "a.txt").read_text() == "1"
    mode = stat.S_IMODE(out.stat().st_mode)
    assert mode == 0o777 & ~_umask() and mode != 0o700
    publish_dir(out, lambda d: (d / "b.txt").write_text("2"))             # an earlier output is replaced
    assert not (out / "a.txt").exists() and (out / "b.txt").read_text() == "2"

    def fails(d):
        (d / "c.txt").write_text("3")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        publish_dir(out, fails)
    assert (out / "b.txt").read_text() == "2"                              # the old output stands
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]           # no hidden leftovers


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_output_file_checks(tmp_path):
    with pytest.raises(OutputError, match="is a directory"):
        check_output_file(tmp_path)
    f = tmp_path / "blocker"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a directory"):
        check_output_file(f / "mfe.h5")
    assert check_output_file(tmp_path / "new" / "mfe.h5").parent.is_dir()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_output_is_refused_first(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="cannot write"):
            check_output_dir(ro / "out")
    finally:
        ro.chmod(0o700)


def test_main_job_refuses_a_user_directory_before_any_work(tmp_path):
    scen = tmp_path / "mini.toml"
    scen.write_text(_toml(MINI))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    for cmd in (("pipelines.emergency", "--scenario", str(scen), "--out", str(mine)),
                ("planner", "--scenario", str(scen), "--out", str(mine))):
        t = time.perf_counter()
        p = _py(*cmd, timeout=120)
        assert p.returncode == ExitCode.BAD_INPUT and "not an output of mfeplan" in _one_line_error(p)
        assert time.perf_counter() - t < 60                            # refused at once, not after planning
        assert (mine / "notes.txt").read_text() == "keep"


def test_database_out_is_checked_before_the_build(tmp_path):
    cfg = ROOT / "configs" / "smoke.toml"
    p = _py("pipelines.database", "--config", str(cfg), "--out", str(tmp_path), "--no-progress", timeout=60)
    assert p.returncode == ExitCode.BAD_INPUT and "is a directory" in _one_line_error(p)
    assert sorted(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ database CLI messages
@pytest.mark.parametrize("text,match", [
    ("[failure]\ndegrees_deg={start=0, stop=10, step=\"two\"}\n[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\n"
     "V_mps=[40,50]\n", r"degrees_deg.step must be a number"),
    ("[boundary]\nK=\"many\"\n[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,50]\n",
     r"\[boundary\] K must be a whole number"),
    ("grid = 5\n", r"\[grid\] must be a table"),
    ("[failure]\nunimpaired=\"no\"\n[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,50]\n",
     r"unimpaired must be true or false"),
    ("[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,\"fast\"]\n", r"V_mps\[1\] must be a number"),
    ("[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps={start=26, stop=100, step=1e-7}\n",
     r"points on one axis"),
])
def test_database_config_values(tmp_path, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    t = time.perf_counter()
    q = _py("pipelines.database", "--config", str(p), "--dry-run", timeout=60)
    assert time.perf_counter() - t < 30                                 # at once, never a hang
    assert q.returncode == ExitCode.BAD_INPUT
    assert re_search(match, _one_line_error(q))


def re_search(pattern, text) -> bool:
    import re

    assert re.search(pattern, text), text
    return True


def test_database_check_and_report_on_bad_files(tmp_path):
    missing = tmp_path / "none.h5"
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all" * 100)
    for flag in ("--check", "--report"):
        for f in (missing, junk):
            p = _py("pipelines.database", flag, str(f), timeout=60)
            assert p.returncode == ExitCode.BAD_INPUT, (flag, f, p.stderr)
            _one_line_error(p)


def test_corrupted_chunk_under_check(smoke_db, tmp_path):
    """A flipped byte inside a compressed chunk is reported, not raised."""
    import h5py

    bad = tmp_path / "flip.h5"
    data = bytearray(smoke_db.read_bytes())
    with h5py.File(smoke_db) as f:
        off = f["alpha"].id.get_chunk_info(0).byte_offset
    data[off + 20] ^= 0xFF
    bad.write_bytes(bytes(data))
    p = _py("pipelines.database", "--check", str(bad), timeout=60)
    assert p.returncode == ExitCode.BAD_INPUT and "Traceback" not in p.stderr


def _children(pid: int) -> set[int]:
    import psutil

    try:
        return {c.pid for c in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


@pytest.fixture(scope="module")
def longer_cfg(tmp_path_factory):
    d = tmp_path_factory.mktemp("longer2")
    cfg = d / "longer.toml"
    cfg.write_text((ROOT / "configs" / "smoke.toml").read_text().replace(
        "h_m = [0, 3048]", "h_m = [0, 1000, 2000, 3048, 4000, 5000, 6000]"))
    return cfg


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_two_worker_build_interrupts_cleanly(gtm, longer_cfg, tmp_path, sig):
    """With a pool of two workers, SIGTERM or Ctrl-C prints the documented message, exits 130,
    and leaves no worker behind."""
    import psutil

    out = tmp_path / "mfe.h5"
    parts = tmp_path / "mfe.h5.parts"
    # Ctrl-C as a terminal delivers it: to a build that has SIGINT's default action, whatever the
    # test runner inherited (a shell's background job has SIGINT ignored, and so would its child:
    # the build then finished and exited 0, in a CI run started in the background)
    p = subprocess.Popen([sys.executable, "-m", "pipelines.database", "--config", str(longer_cfg), "--out", str(out),
                          "--workers", "2", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=ROOT, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 180
    while time.time() < deadline and not list(parts.glob("slab-*.npz")):
        time.sleep(0.05)
    kids = _children(p.pid)
    assert kids, "the pool started"
    os.kill(p.pid, sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err and "--resume" in err, err
    assert "Traceback" not in err, err
    time.sleep(1.0)
    alive = [k for k in kids if psutil.pid_exists(k) and psutil.Process(k).status() != psutil.STATUS_ZOMBIE]
    assert not alive


def test_kill_9_leaves_no_orphan_workers(gtm, longer_cfg, tmp_path):
    import psutil

    out = tmp_path / "mfe.h5"
    p = subprocess.Popen([sys.executable, "-m", "pipelines.database", "--config", str(longer_cfg), "--out", str(out),
                          "--workers", "2", "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         cwd=ROOT)
    deadline = time.time() + 120
    kids: set[int] = set()
    while time.time() < deadline and len(kids) < 3:                   # two workers and the resource tracker
        kids = _children(p.pid)
        time.sleep(0.1)
    assert len(kids) >= 2
    time.sleep(1.0)                                                   # the workers have run their initializer
    p.kill()
    p.wait(timeout=30)
    deadline = time.time() + 20
    alive = list(kids)
    while time.time() < deadline and alive:
        alive = [k for k in kids if psutil.pid_exists(k) and psutil.Process(k).status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.2)
    assert not alive, f"orphans: {alive}"


# ------------------------------------------------------------------ the trim CLI keeps good rows
def test_trim_csv_keeps_good_rows_and_names_the_bad_one(gtm, tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("h_m,V_mps,gamma_deg,psidot_degps,failure\n"
                   "1000,60,0,0,none\n"
                   "1000,fast,0,0,none\n"
                   "1000,60,0,0,rudder-jam:99\n"
                   "2000,65,-2,1,rudder-jam:5\n")
    out = tmp_path / "out.csv"
    p = _py("pipelines.trim", "--csv", str(src), "--out", str(out), timeout=300)
    assert p.returncode == ExitCode.BAD_INPUT
    assert "line 3: V_mps = 'fast' is not a number" in p.stderr and "line 4:" in p.stderr and "Traceback" not in p.stderr
    import pandas as pd

    df = pd.read_csv(out)
    assert list(df.status) [0] == "converged" and list(df.status)[3] == "converged"
    assert list(df.status)[1:3] == ["rejected", "rejected"]


@pytest.mark.parametrize("content,match", [(b"", "is empty"), (bytes(range(256)) * 4, "not a readable UTF-8 CSV"),
                                           (b"a,b\n1,2\n", "lacks columns")])
def test_trim_csv_unreadable(tmp_path, content, match):
    src = tmp_path / "in.csv"
    src.write_bytes(content)
    p = _py("pipelines.trim", "--csv", str(src), "--out", str(tmp_path / "o.csv"), timeout=120)
    assert p.returncode == ExitCode.BAD_INPUT and match in _one_line_error(p)
    assert not (tmp_path / "o.csv").exists()


# ------------------------------------------------------------------ one exit-code table
def test_exit_codes_are_one_table():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 130]
    table = (ROOT / "docs" / "guarantees.md").read_text()
    for c in ExitCode:
        assert f"| {int(c)} |" in table, c


def test_no_safe_trajectory_is_said_once(tmp_path):
    blocked = {**MINI, "terrain": {**MINI["terrain"], "peaks": [
        {"x_m": 12000.0 + 4500 * math.cos(a), "y_m": 6000.0 + 4500 * math.sin(a), "height_m": 6000.0,
         "sx_m": 1500.0, "sy_m": 1500.0} for a in np.linspace(0, 2 * math.pi, 13)[:-1]]}}
    scen = tmp_path / "blocked.toml"
    scen.write_text(_toml(blocked))
    p = _py("planner", "--scenario", str(scen), "--out", str(tmp_path / "o"), "--no-trim-check", timeout=300)
    assert p.returncode == ExitCode.NO_SAFE_TRAJECTORY
    assert p.stderr.count("no safe trajectory") == 1, p.stderr


def test_train_and_evaluate_exit_1_on_bad_input(tmp_path):
    for cmd in (("envelope.train", "--db", str(tmp_path / "none.h5"), "--out", str(tmp_path / "e")),
                ("envelope.evaluate", "--db", str(tmp_path / "none.h5"))):
        p = _py(*cmd, timeout=120)
        assert p.returncode == ExitCode.BAD_INPUT
        _one_line_error(p)


def test_sigterm_during_the_main_job_leaves_nothing(tmp_path):
    """SIGTERM mid-run exits 130 and leaves neither a half output nor a hidden temporary."""
    scen = tmp_path / "mini.toml"
    scen.write_text(_toml(MINI))
    p = subprocess.Popen([sys.executable, "-m", "pipelines.emergency", "--scenario", str(scen), "--out",
                          str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    for line in p.stdout:                                   # wait until the work has begun
        if line.strip().startswith("load"):
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == ExitCode.INTERRUPTED and "interrupted" in err and "Traceback" not in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["mini.toml"]


def test_planning_needs_no_torch(tmp_path):
    """Inference is numpy-only: with torch made unimportable, the main job's modules load, the
    shipped estimator answers and a scenario's envelope is built; training says what to install.
    (Negative control: the same guard does stop an import of torch.)"""
    code = textwrap.dedent("""
        import sys
        sys.modules["torch"] = None                      # import torch now raises ImportError
        try:
            import torch  # noqa: F401
            raise SystemExit("the guard failed")
        except ImportError:
            pass
        import pipelines.emergency, pipelines.montecarlo, planner.inflight  # noqa: F401
        from planner.plan import envelope_for, load_estimator
        from planner.scenario import Scenario
        sc = Scenario.load("scenarios/paper.toml")
        env = envelope_for(sc, load_estimator(sc).conservative())
        assert env.exists.any()
        from envelope import train
        try:
            train.train(None)
        except ImportError as exc:
            assert "mfeplan[train]" in str(exc), exc
        else:
            raise SystemExit("training ran without torch")
        print("ok")
        """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), p.stderr


def test_every_planning_margin_is_one_object_and_recorded(gtm):
    """The three margins between the estimate and the plan (planner.margins) come from one object:
    the estimator's calibrated margin, the scenario's flight margin and the constraint's slack;
    the planning envelope uses the first two and the NLP the third."""
    import dataclasses

    from planner.margins import CONSTRAINT_MARGIN, PlanningMargins
    from planner.plan import envelope_for, load_estimator, margins_for, problem_for
    from planner.scenario import Scenario

    sc = Scenario.load(ROOT / "scenarios" / "paper.toml")
    est = load_estimator(sc).conservative()
    m = margins_for(sc, est)
    assert m == PlanningMargins(est.margin, sc.options.flight_margin, CONSTRAINT_MARGIN)
    assert m.total == pytest.approx(est.margin + 0.03 + 0.01)
    assert envelope_for(sc, est).estimator.margin == pytest.approx(m.boundary)
    problem, _, _ = problem_for(sc, est)
    assert problem.envelope.margin == m.constraint
    assert m.as_dict()["total"] == m.total
    no_flight = dataclasses.replace(sc, options=dataclasses.replace(sc.options, flight_margin=0.0))
    assert envelope_for(no_flight, est).estimator.margin == est.margin         # control: the flight margin is 0
    with pytest.raises(ValueError, match="flight must be >= 0"):
        PlanningMargins(0.0, -0.01)
