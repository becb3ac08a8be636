"""Shared fixtures. Tests that need NASA's aero database skip where it is absent, except
under CI (``CI`` set), where a missing database is an error."""
from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import pytest

SHARED_GTM = Path(__file__).resolve().parents[1].parent / "shared" / "gtm"


def _db_or_skip():
    from models.gtm import aerodb

    try:
        return aerodb.locate()
    except aerodb.AeroDatabaseError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI needs NASA's aero database: {exc}")
        pytest.skip(f"NASA aero database unavailable: {exc}")


@pytest.fixture(scope="session")
def tables():
    from models.gtm.tables import AeroTables

    return AeroTables.load(_db_or_skip())


@pytest.fixture(scope="session")
def gtm(tables):
    """The GTM T2 behind the aircraft seam (models.aircraft.Aircraft), built once."""
    from models.gtm.model import GTM

    return GTM(tables)


@lru_cache(maxsize=None)
def _trimmer(aircraft, failure: str, jit: bool):
    from envelope.trim import Trimmer

    return Trimmer(aircraft, failure, jit=jit)


@pytest.fixture(scope="session")
def trimmer(gtm):
    """trimmer(failure, jit=False) -> a GTM Trimmer built once per session."""
    return lambda failure="none", jit=False: _trimmer(gtm, failure, jit)


@pytest.fixture(scope="session")
def shared_json():
    def read(name):
        path = SHARED_GTM / name
        if not path.is_file():
            pytest.skip(f"{path} not present")
        return json.loads(path.read_text())
    return read


@pytest.fixture(scope="session")
def smoke_db(tables, tmp_path_factory):
    """The smoke database (configs/smoke.toml), built once per session."""
    from pipelines import database

    out = tmp_path_factory.mktemp("db") / "smoke.h5"
    cfg = Path(__file__).resolve().parents[1] / "configs" / "smoke.toml"
    assert database.main(["--config", str(cfg), "--out", str(out), "--no-progress", "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="session")
def paper_job(tables, tmp_path_factory):
    """The main job on scenarios/paper.toml, flown from the failure once per session (~20 s):
    (completed process, output directory)."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("paper_job") / "out"
    p = subprocess.run([sys.executable, "-m", "pipelines.emergency", "--scenario", str(root / "scenarios" / "paper.toml"),
                        "--out", str(out)], capture_output=True, text=True, timeout=900, cwd=root)
    return p, out
