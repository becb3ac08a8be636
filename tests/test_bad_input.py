"""Bad input fails loudly with a message that says what is wrong and what to do."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from envelope import trim as T
from models.failures import Failure, FailureError
from models.gtm import aerodb
from models.units import DEG


@pytest.mark.parametrize("h,V,gamma,psidot,match", [
    (1000, math.nan, 0, 0, "V contains NaN"),
    (math.nan, 50, 0, 0, "h contains NaN"),
    (1000, 50, 0, math.inf, "psidot contains NaN or infinity"),
    (1000, 0.0, 0, 0, "must be > 0"),
    (1000, -5.0, 0, 0, "must be > 0"),
    (1000, 50, 90 * DEG, 0, "below 90 deg"),
    (1000, 50, -95 * DEG, 0, "below 90 deg"),
    (50000, 50, 0, 0, "altitude"),
])
def test_bad_manoeuvres_raise(trimmer, h, V, gamma, psidot, match):
    with pytest.raises(T.TrimInputError, match=match):
        trimmer("none").trim(h, V, gamma, psidot)
    with pytest.raises(T.TrimInputError, match=match):
        T.Manoeuvre(h, V, gamma, psidot)


def test_nan_inside_a_batch_is_rejected(trimmer):
    with pytest.raises(T.TrimInputError, match="NaN"):
        trimmer("none").trim_points(np.array([0, 1000.0]), np.array([50, np.nan]), 0.0, 0.0)


@pytest.mark.parametrize("text,match", [
    ("wing-off", "cannot read failure"), ("rudder-jam:", "cannot read failure"),
    ("rudder-jam:31", "beyond the surface's travel"), ("aileron-jam:-25", "beyond the surface's travel"),
    ("rudder-jam:nan", "cannot read failure"), ("damage:7", "damage case"), ("spoiler-jam:3", "unknown jammed surface"),
])
def test_bad_failures_raise(text, match):
    with pytest.raises(FailureError, match=match):
        Failure.parse(text)


def test_failure_text_round_trip():
    for text in ("none", "rudder-jam:10", "rudder-jam:-2.5", "aileron-left-jam:4", "elevator-jam:-3", "damage:2"):
        f = Failure.parse(text)
        assert Failure.parse(f.label) == f


def test_missing_database(tmp_path, monkeypatch):
    monkeypatch.setenv(aerodb.ENV_VAR, str(tmp_path / "nowhere.mat"))
    with pytest.raises(aerodb.AeroDatabaseError) as e:
        aerodb.locate()
    msg = str(e.value)
    assert aerodb.ENV_VAR in msg and aerodb.SHA256 in msg and "nasa/GTM_DesignSim" in msg and "gtm_design/config/" in msg


def test_altered_database(tmp_path, tables):
    bad = tmp_path / aerodb.FILENAME
    data = bytearray(aerodb.locate().read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(aerodb.AeroDatabaseError, match="is not NASA's") as e:
        aerodb.load(bad)
    assert aerodb.SHA256 in str(e.value)


def test_unreadable_database(tmp_path):
    d = tmp_path / "dir.mat"
    d.mkdir()
    with pytest.raises(aerodb.AeroDatabaseError, match="not found"):
        aerodb.locate(d)


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "pipelines.trim", *args], capture_output=True, text=True,
                          env=env, timeout=300)


def test_cli_json_contract(tables):
    p = _cli("--h-m", "6000", "--v-mps", "50", "--gamma-deg", "-2.5", "--psidot-degps", "-5",
             "--failure", "rudder-jam:10", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    for k in ("alpha_deg", "beta_deg", "phi_deg", "theta_deg", "p_degps", "q_degps", "r_degps", "throttle",
              "elevator_deg", "aileron_deg", "rudder_deg", "residual", "status", "violations", "stable",
              "controllable", "eigenvalues"):
        assert k in d, k
    assert d["status"] == "converged" and d["rudder_deg"] == pytest.approx(10.0) and len(d["eigenvalues"]) == 8
    assert d["phi_deg"] < 0  # a left turn banks left


@pytest.mark.parametrize("args,match", [
    (["--h-m", "1000", "--v-mps", "nan"], "NaN"),
    (["--h-m", "1000", "--v-mps", "-3"], "must be > 0"),
    (["--h-m", "1000", "--v-mps", "50", "--gamma-deg", "90"], "90 deg"),
    (["--h-m", "1000", "--v-mps", "50", "--failure", "tail-gone"], "cannot read failure"),
    (["--h-m", "1000", "--v-mps", "50", "--failure", "rudder-jam:45"], "travel"),
])
def test_cli_bad_input_exits_nonzero(tables, args, match):
    p = _cli(*args)
    assert p.returncode != 0 and match in p.stderr and p.stdout == ""


def test_cli_missing_database(tmp_path):
    import os
    env = dict(os.environ, GTM_AERO_DB=str(tmp_path / "none.mat"))
    p = _cli("--h-m", "1000", "--v-mps", "50", env=env)
    assert p.returncode != 0 and "GTM_AERO_DB" in p.stderr and aerodb.SHA256 in p.stderr


def test_cli_csv(tables, tmp_path):
    import pandas as pd

    src = tmp_path / "in.csv"
    pd.DataFrame({"h_m": [0, 3048, 3048, 100], "V_mps": [60, 55, 55, 15], "gamma_deg": [0, -2, -2, 0],
                  "psidot_degps": [0, 3, 3, 0], "failure": ["none", "rudder-jam:10", "rudder-jam:5", "none"]}
                 ).to_csv(src, index=False)
    out = tmp_path / "out.csv"
    p = _cli("--csv", str(src), "--out", str(out))
    assert p.returncode == 0, p.stderr
    df = pd.read_csv(out)
    assert list(df.status) == ["converged", "converged", "converged", "not converged"]
    assert df.rudder_deg[1] == pytest.approx(10) and df.rudder_deg[2] == pytest.approx(5)
    assert df.beta_deg[0] == 0 and df.beta_deg[1] > df.beta_deg[2] > 0
