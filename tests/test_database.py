"""The MFE database pipeline on the smoke grid (configs/smoke.toml): layout, content against
one-by-one trims, integrity checks, resume after a kill, and Dask."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from envelope import store
from envelope.membership import in_mfe
from pipelines import database
from pipelines.config import ConfigError, DatabaseConfig

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"


def _cmd(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "pipelines.database", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_layout_h5py(smoke_db):
    cfg = DatabaseConfig.load(SMOKE)
    with h5py.File(smoke_db, "r") as f:
        assert [f[d].shape[0] for d in store.DIMS5] == [len(cfg.failures), len(cfg.h_m), len(cfg.gamma_deg),
                                                        len(cfg.psidot_degps), len(cfg.V_mps)]
        for name, ds in f.items():
            assert "units" in ds.attrs, name
        assert f["status"].attrs["flag_meanings"] == "converged not_converged limits_violated"
        assert [d.label or d[0].name.strip("/") for d in f["alpha"].dims] == list(store.DIMS5)
        for key in ("config", "mfeplan_version", "git_revision", "aero_db_sha256", "created_utc"):
            assert key in f.attrs
        assert json.loads(f.attrs["config"])["K"] == cfg.K
        labels = [x.decode() if isinstance(x, bytes) else x for x in f["failure_label"][()]]
        assert labels == list(cfg.failures) and np.isnan(f["failure_degree_deg"][0])
        assert f["boundary_V"].shape == (len(cfg.failures), len(cfg.h_m), len(cfg.gamma_deg), cfg.K)
        assert f["in_mfe"][()].sum() > 0


def test_opens_with_xarray(smoke_db):
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(smoke_db, engine="h5netcdf") as ds:
        assert set(store.DIMS5) <= set(ds.dims) and ds.alpha.dims == store.DIMS5
        assert ds.V.attrs["units"] == "m s-1" and ds.alpha.attrs["units"] == "rad"
        assert int(ds.in_mfe.sum()) == int(ds.attrs["in_mfe_count"])


def test_stored_trims_match_one_by_one_trims(smoke_db, trimmer):
    """Sampled stored points re-trimmed singly: the same state, status and membership. MFE
    members are trimmed cold; other converged points (often beyond the limits, reached by
    continuation) from the stored unknowns, which must be a root."""
    from envelope.trim import Structure

    rng = np.random.default_rng(3)
    with h5py.File(smoke_db, "r") as f:
        labels = [x.decode() if isinstance(x, bytes) else x for x in f["failure_label"][()]]
        axes = [f[d][()] for d in store.DIMS5[1:]]
        data = {k: f[k][()] for k in ("status", "in_mfe", "alpha", "beta", "phi", "throttle", "elevator",
                                      "aileron", "rudder")}
    status, member = data["status"], data["in_mfe"]
    members = np.argwhere(member == 1)
    others = np.argwhere((member == 0) & (status != 1))
    picks = [(i, True) for i in members[rng.choice(len(members), 12, replace=False)]]
    picks += [(i, False) for i in others[rng.choice(len(others), 8, replace=False)]]
    for idx, cold in picks:
        fi, ih, ig, ip, iv = idx
        key = tuple(idx)
        tr = trimmer(labels[fi])
        h, V, g, p = axes[0][ih], axes[3][iv], axes[1][ig], axes[2][ip]
        if cold:
            r = tr.trim(h, V, g, p)
        else:
            z = np.array([[data[u][key]] for u in Structure.of(tr.failure, tr.aircraft.layout).unknowns])
            r = tr.trim_points(h, V, g, p, guess=z).result(0)
            assert r.iterations <= 2, "a stored trim must already be a root"
        assert r.status == status[key], idx
        for name in ("alpha", "phi", "throttle", "beta"):
            assert getattr(r, name) == pytest.approx(data[name][key], abs=1e-8), (idx, name)
        assert bool(in_mfe(r.status, r.stable, r.controllable)) == bool(member[key])


def test_boundaries_enclose_members(smoke_db):
    """Every member grid point lies inside (or within a cell of) its slice's boundary polygon."""
    from matplotlib.path import Path as MPath

    b = store.read_boundaries(smoke_db)
    with h5py.File(smoke_db, "r") as f:
        member = f["in_mfe"][()] == 1
    dv, dp = np.diff(b.V_axis[:2])[0], np.diff(b.psidot_axis[:2])[0]
    Vg, Pg = np.meshgrid(b.V_axis, b.psidot_axis)
    for fi, ih, ig in np.ndindex(b.flags.shape):
        if b.flags[fi, ih, ig] & 1:
            assert not member[fi, ih, ig].any()
            continue
        poly = MPath(np.column_stack([b.V[fi, ih, ig] / dv, b.psidot[fi, ih, ig] / dp]))
        pts = np.column_stack([Vg[member[fi, ih, ig]] / dv, Pg[member[fi, ih, ig]] / dp])
        assert poly.contains_points(pts, radius=1.01).all() or poly.contains_points(pts, radius=-1.01).all()


def test_check_accepts_good_and_rejects_damaged(smoke_db, tmp_path):
    assert database.main(["--check", str(smoke_db)]) == 0
    altered = tmp_path / "altered.h5"
    altered.write_bytes(smoke_db.read_bytes())
    with h5py.File(altered, "r+") as f:
        f["alpha"][0, 0, 0, 0, 0] = 1.0
    assert any("digest" in p for p in store.check(altered))
    assert database.main(["--check", str(altered)]) == 1
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(smoke_db.read_bytes()[:50_000])
    assert database.main(["--check", str(truncated)]) == 1
    assert database.main(["--check", str(tmp_path / "absent.h5")]) == 1


def test_check_recomputes_both_memberships_from_the_one_definition(smoke_db, tmp_path):
    """store.check decides MFE and reserved-MFE membership with envelope.membership, the sweep's
    own definition: a flipped in_mfe or in_reserved_mfe entry is caught; the untouched file passes."""
    assert not [p for p in store.check(smoke_db) if "disagrees" in p]        # control: consistent as built
    for name in ("in_mfe", "in_reserved_mfe"):
        altered = tmp_path / f"{name}.h5"
        altered.write_bytes(smoke_db.read_bytes())
        with h5py.File(altered, "r+") as f:
            m = f[name][()]
            m.flat[0] = 1 - m.flat[0]
            f[name][...] = m
        assert any(p.startswith(f"{name} disagrees") for p in store.check(altered)), name


def test_dry_run(capsys):
    assert database.main(["--config", str(SMOKE), "--dry-run"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    n = DatabaseConfig.load(SMOKE).n_trims
    assert last.startswith(f"trims={n} estimated_s=")


@pytest.mark.parametrize("text,match", [
    ("[grid]\nh_m=[0]\n", "needs gamma_deg"),
    ("[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[50,40]\n", "strictly increasing"),
    ("[failure]\nkind='rudder'\ndegrees_deg=[40]\n[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,50]\n",
     "travel"),
    ("[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,50]\nspeed=3\n", "unknown key"),
    ("[grid\n", "not valid TOML"),
    ("[grid]\nh_m=[0]\ngamma_deg=[0]\npsidot_degps=[0,1]\nV_mps=[40,50]\n[solver]\nmirror_seeds=1\n", "mirror_seeds"),
])
def test_bad_config(tmp_path, capsys, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        DatabaseConfig.load(p)
    assert database.main(["--config", str(p), "--dry-run"]) == 1
    assert match.split()[0] in capsys.readouterr().err


def test_repair_options_reach_the_slabs_and_leave_other_configs_as_they_were():
    """``[solver] retry_limits`` and ``mirror_seeds`` reach every slab (envelope.sweep.SlabTask);
    off, they are left out of the stored config, so a database built before the keys existed still
    matches its config (``--resume``). The elevator's config turns both on. Control: on, they are
    stored."""
    plain = DatabaseConfig.load(SMOKE)
    assert "retry_limits" not in plain.to_json() and "mirror_seeds" not in plain.to_json()
    assert not any(t.retry_limits or t.mirror_seeds for t in database.tasks(plain))
    elevator = DatabaseConfig.load(SMOKE.parent / "database-elevator.toml")
    assert elevator.retry_limits and elevator.mirror_seeds
    assert all(t.retry_limits and t.mirror_seeds for t in database.tasks(elevator)[:3])
    assert '"mirror_seeds": true' in elevator.to_json() and '"retry_limits": true' in elevator.to_json()


@pytest.mark.parametrize("kind", ["elevator", "aileron-left", "elevator-left"])
def test_a_midpoints_database_is_its_kinds_grid_at_jams_halfway_between_its_own(kind):
    """A held-out database (``database-<kind>-midpoints.toml``, envelope.slices --held-out-db) keeps its
    kind's database's grid, boundary and repair, and its jams lie halfway between that database's, none
    of them shared. Control: the kind's own config differs from it in its jams."""
    import dataclasses

    own = DatabaseConfig.load(SMOKE.parent / f"database-{kind}.toml")
    mid = DatabaseConfig.load(SMOKE.parent / f"database-{kind}-midpoints.toml")
    assert dataclasses.replace(mid, degrees_deg=own.degrees_deg, unimpaired=own.unimpaired) == own
    jams, halfway = np.array(own.degrees_deg), np.array(mid.degrees_deg)
    np.testing.assert_allclose(halfway, (jams[1:] + jams[:-1]) / 2)
    assert mid.degrees_deg != own.degrees_deg and not set(mid.degrees_deg) & set(own.degrees_deg)


def _content(path):
    with h5py.File(path, "r") as f:
        return f.attrs["content_sha256"]


@pytest.fixture(scope="module")
def longer(tables, tmp_path_factory):
    """The smoke grid over four altitudes (16 slabs, long enough to be interrupted), built once whole."""
    d = tmp_path_factory.mktemp("longer")
    cfg = d / "longer.toml"
    cfg.write_text(SMOKE.read_text().replace("h_m = [0, 3048]", "h_m = [0, 2000, 4000, 6000]"))
    ref = d / "ref.h5"
    assert database.main(["--config", str(cfg), "--out", str(ref), "--no-progress", "--workers", "1"]) == 0
    return cfg, ref


# SIGTERM's clean stop is also tested on the main job and a two-worker build (tests/test_reliability.py)
@pytest.mark.parametrize("sig", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_interrupted_build_resumes_identically(longer, tmp_path, sig):
    config, reference = longer
    out = tmp_path / "mfe.h5"
    parts = tmp_path / "mfe.h5.parts"
    p = _cmd("--config", str(config), "--out", str(out), "--workers", "1", "--no-progress")
    deadline = time.time() + 120
    while time.time() < deadline and len(list(parts.glob("slab-*.npz"))) < 2:
        time.sleep(0.05)
    os.kill(p.pid, sig)
    _, err = p.communicate(timeout=60)
    assert not out.exists(), "no half-written database"
    saved = len(list(parts.glob("slab-*.npz")))
    assert saved >= 2
    if sig == signal.SIGTERM:
        assert p.returncode == 130 and "--resume" in err
    assert saved < 16, "the build finished before it could be interrupted"
    q = _cmd("--config", str(config), "--out", str(out), "--workers", "1", "--no-progress")   # no --resume
    assert q.wait(timeout=120) == 1 and "--resume" in q.stderr.read()
    r = _cmd("--config", str(config), "--out", str(out), "--workers", "1", "--no-progress", "--resume")
    assert r.wait(timeout=300) == 0, r.stderr.read()
    assert _content(out) == _content(reference)
    assert not parts.exists()
    assert database.main(["--check", str(out)]) == 0


def test_dask_cluster_gives_identical_results(smoke_db, tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask.h5"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        assert database.main(["--config", str(SMOKE), "--out", str(out), "--no-progress",
                              "--scheduler", cluster.scheduler_address]) == 0
    assert _content(out) == _content(smoke_db)


def test_resume_keeps_a_complete_database(smoke_db, tmp_path, capsys):
    """--resume on a finished build from the same config recomputes nothing; another config rebuilds."""
    out = tmp_path / "done.h5"
    out.write_bytes(smoke_db.read_bytes())
    before = out.stat().st_mtime_ns
    assert database.main(["--config", str(SMOKE), "--out", str(out), "--resume", "--no-progress"]) == 0
    assert "nothing to do" in capsys.readouterr().err
    assert out.stat().st_mtime_ns == before
    cfg = DatabaseConfig.load(SMOKE)
    assert database.up_to_date(out, cfg)
    assert not database.up_to_date(out, dataclasses.replace(cfg, h_m=(0.0,)))


def test_suspect_holes_are_reported(smoke_db):
    """A slice far smaller than both its gamma neighbours is reported as a suspect false hole
    (a broken continuation); the smoke database has none, and a planted one is found."""
    import dataclasses

    from envelope import store
    from pipelines.database import report

    b = store.read_boundaries(smoke_db)
    assert report(smoke_db)["suspect_holes"] == {"plain": [], "reserved": []}
    # three gamma slices (the smoke grid has two, without an interior one)
    big = np.full(b.area.shape[:2] + (3,), 5.0)
    three = dataclasses.replace(b, area=big, gamma=np.deg2rad([-5.0, -2.5, 0.0]))
    assert not three.suspect_holes()
    big[1, 0, 1] = 1.0                                        # planted: one slice a fifth of its neighbours'
    holes = dataclasses.replace(three, area=big).suspect_holes()
    assert len(holes) == 1 and holes[0]["failure"] == b.failure_label[1] and holes[0]["area"] == 1.0


def test_the_report_measures_each_failures_mirror_asymmetry(smoke_db):
    """The unimpaired aircraft is left-right symmetric: its MFE points' mirror images (psidot
    negated) are in its MFE too (the fraction without is under 1 %); a 20 deg rudder jam's are not
    (the control: it turns one way better than the other). A planted one-sided hole is measured."""
    import h5py

    from envelope import store
    from pipelines.database import mirror_asymmetry, report

    r = report(smoke_db)["mirror_asymmetry_fraction"]
    assert r["none"] < 0.01 and r["rudder-jam:20"] > 0.1, r
    b = store.read_boundaries(smoke_db)
    with h5py.File(smoke_db, "r") as f:
        member = f["in_mfe"][()] == 1
    i = b.index("none")
    member[i, :, :, b.psidot_axis > 0] = False                      # planted: every right turn lost
    assert mirror_asymmetry(member, b.psidot_axis, b.failure_label)["none"] > 0.4
