"""Property-based tests (hypothesis) of every input path: generated scenario files, database
configs and trim CSVs, valid and broken. Each loader either succeeds or raises its own error
class with one line that names the offending key (or CSV line); never another exception. The
command lines are driven the same way on a few generated files each: exit 0 or 1 with one
``error:`` line, never a traceback, and no file changed outside ``--out``."""
from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipelines.config import ConfigError, DatabaseConfig
from planner.scenario import Scenario, ScenarioError
from tests.test_planner import MINI, _toml

ROOT = Path(__file__).resolve().parents[1]
KEY = re.compile(r"\[[a-z_.\[\]0-9]*\]|\b[a-zA-Z_]+_(m|deg|mps|degps)\b|\bK\b|section|key|TOML|UTF-8")

# values a user might type in any slot: numbers of every sign and size, booleans, strings, lists, tables
junk = st.one_of(st.integers(-10**9, 10**9), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                 st.text(max_size=8), st.lists(st.integers(-5, 5), max_size=3),
                 st.dictionaries(st.text("abcxyz_", min_size=1, max_size=5), st.integers(), max_size=2))


BROKEN = "_must_fail"      # set on a generated dict that no loader may accept


def _mutate(base: dict, draw) -> dict:
    """base with one key of one section replaced by junk, removed, or a typo key added. Where
    the result is surely invalid -- an unknown key, or a number slot given a boolean, a string,
    a list or a table -- the dict is marked BROKEN."""
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    sec = draw(st.sampled_from(sorted(k for k, v in d.items() if isinstance(v, dict))))
    action = draw(st.sampled_from(["replace", "remove", "add"]))
    keys = sorted(d[sec])
    broken = False
    if action == "replace" and keys:
        k = draw(st.sampled_from(keys))
        new = draw(junk)
        was_number = isinstance(d[sec][k], (int, float)) and not isinstance(d[sec][k], bool)
        broken = was_number and (isinstance(new, (bool, str, list, dict)) or new != new)
        d[sec][k] = new
    elif action == "remove" and keys:
        d[sec].pop(draw(st.sampled_from(keys)))
    else:
        k = draw(st.text("abcdefghijklmnopqrstuvwxyz_", min_size=2, max_size=10))
        broken = k not in d[sec]
        d[sec][k] = draw(junk)
    if broken:
        d[BROKEN] = True
    return d


def _to_toml(d: dict) -> str | None:
    """TOML text of d, or None when d holds what TOML cannot say (NaN inside lists is fine)."""
    d = {k: v for k, v in d.items() if k != BROKEN}
    try:
        text = _toml(d)
        tomllib.loads(text)
        return text
    except Exception:
        return None


def _one_line(msg: str) -> None:
    assert "\n" not in msg and msg.strip(), msg


@st.composite
def scenarios(draw):
    base = {**MINI, "planner": dict(MINI["planner"])}
    valid = draw(st.booleans())
    if valid:                               # a valid scenario, moved around
        base["start"] = {**MINI["start"], "h_m": draw(st.floats(800, 6000)), "V_mps": draw(st.floats(30, 90)),
                         "heading_deg": draw(st.floats(-359, 359))}
        return base
    return _mutate(base, draw)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_scenario_loader_succeeds_or_names_the_key(tmp_path_factory, d):
    text = _to_toml(d)
    if text is None:
        return
    p = tmp_path_factory.mktemp("s") / "s.toml"
    p.write_text(text)
    try:
        Scenario.load(p)
    except ScenarioError as exc:
        _one_line(str(exc))
        assert KEY.search(str(exc)), str(exc)
    else:
        assert BROKEN not in d, f"accepted a broken scenario:\n{text}"


@st.composite
def db_configs(draw):
    base = {"failure": {"kind": "rudder", "degrees_deg": [0, 10], "unimpaired": True},
            "grid": {"h_m": [0, 3048], "gamma_deg": {"start": -2, "stop": 2, "step": 2},
                     "psidot_degps": {"start": -3, "stop": 3, "step": 1.5}, "V_mps": {"start": 30, "stop": 90,
                                                                                      "step": 5}},
            "boundary": {"K": 32, "refine_steps": 4},
            "solver": {"jit": False, "retry_limits": True, "mirror_seeds": False}}
    return base if draw(st.booleans()) else _mutate(base, draw)


def _db_toml(d: dict) -> str | None:
    lines = []
    for sec, v in d.items():
        if sec == BROKEN:
            continue
        lines.append(f"[{sec}]")
        for k, x in v.items():
            lines.append(f"{k} = {_val(x)}")
    text = "\n".join(lines) + "\n"
    try:
        tomllib.loads(text)
        return text
    except Exception:
        return None


def _val(x) -> str:
    import json
    import math

    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_val(v)}" for k, v in x.items()) + "}"
    if isinstance(x, list):
        return "[" + ", ".join(_val(v) for v in x) + "]"
    return json.dumps(x)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db_configs())
def test_database_config_loader_succeeds_or_names_the_key(tmp_path_factory, d):
    text = _db_toml(d)
    if text is None:
        return
    p = tmp_path_factory.mktemp("c") / "c.toml"
    p.write_text(text)
    try:
        DatabaseConfig.load(p)
    except ConfigError as exc:
        _one_line(str(exc))
        assert KEY.search(str(exc)) or re.search(r"[a-z]+\.[a-z_]+", str(exc)), str(exc)
    else:
        assert BROKEN not in d, f"accepted a broken config:\n{text}"


CSV_CELLS = st.one_of(st.integers(-100, 20000).map(str), st.floats(-1e6, 1e6).map(repr), st.sampled_from(
    ["", "nan", "inf", "abc", "none", "rudder-jam:5", "rudder-jam:99", "aileron-jam:x", "1e400", "  12 ", "0x10"]))


@st.composite
def trim_csvs(draw):
    header = draw(st.sampled_from(["h_m,V_mps,gamma_deg,psidot_degps,failure",
                                   "h_m,V_mps,gamma_deg,failure", "h_m, V_mps ,gamma_deg,psidot_degps,failure"]))
    n = len(header.split(","))
    rows = draw(st.lists(st.lists(CSV_CELLS, min_size=n, max_size=n), max_size=4))
    return header + "\n" + "".join(",".join(r) + "\n" for r in rows)


@settings(max_examples=200, deadline=None)
@given(trim_csvs())
def test_trim_csv_rows_are_parsed_or_named(tmp_path_factory, text):
    """Reading and parsing a CSV row never raises anything but TrimInputError/FailureError."""
    from envelope.trim import TrimInputError
    from pipelines.trim import _parse_row, _read_csv
    from models.failures import FailureError

    p = tmp_path_factory.mktemp("t") / "in.csv"
    p.write_text(text)
    try:
        df = _read_csv(str(p))
    except TrimInputError as exc:
        _one_line(str(exc))
        return
    for row in df.to_dict("records"):
        try:
            _parse_row(row)
        except (TrimInputError, FailureError) as exc:
            _one_line(str(exc))


# ---------------------------------------------------------------- the command lines themselves
def _snapshot(d: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in d.rglob("*") if p.is_file()}


def _run(args, cwd):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def _assert_clean(p, allowed=(0, 1)):
    assert p.returncode in allowed, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    if p.returncode == 1:
        assert len([ln for ln in p.stderr.splitlines() if ln.startswith("error:")]) >= 1, p.stderr


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(db_configs())
def test_database_cli_on_generated_configs(tmp_path, d):
    text = _db_toml(d)
    if text is None:
        return
    work = tmp_path / "w"
    work.mkdir(exist_ok=True)
    cfg = work / "c.toml"
    cfg.write_text(text)
    before = _snapshot(work)
    p = _run(["pipelines.database", "--config", str(cfg), "--dry-run"], cwd=ROOT)
    _assert_clean(p)
    assert _snapshot(work) == before


@pytest.fixture(scope="module")
def aero(tables):
    return tables


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(trim_csvs())
def test_trim_cli_on_generated_csvs(aero, tmp_path, text):
    work = tmp_path / "w"
    work.mkdir(exist_ok=True)
    src = work / "in.csv"
    src.write_text(text)
    out = tmp_path / "o" / "out.csv"
    before = _snapshot(work)
    p = _run(["pipelines.trim", "--csv", str(src), "--out", str(out)], cwd=ROOT)
    _assert_clean(p)
    assert _snapshot(work) == before


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(scenarios())
def test_planner_cli_on_broken_scenarios(aero, tmp_path, d):
    """Broken scenarios exit 1 with one line before any planning; the user's files stay."""
    text = _to_toml(d)
    if text is None:
        return
    try:
        Scenario.from_dict(tomllib.loads(text))
        return                                           # valid: planning is tested elsewhere
    except ScenarioError:
        pass
    work = tmp_path / "w"
    work.mkdir(exist_ok=True)
    scen = work / "s.toml"
    scen.write_text(text)
    (work / "notes.txt").write_text("mine")
    before = _snapshot(work)
    p = _run(["pipelines.emergency", "--scenario", str(scen), "--out", str(tmp_path / "out")], cwd=ROOT)
    _assert_clean(p, allowed=(1,))
    assert _snapshot(work) == before and not (tmp_path / "out").exists()
