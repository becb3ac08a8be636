"""The Monte Carlo command (issue 11, item 8): a 2-case campaign, its resume, its summary, and
a case on a Dask LocalCluster. The default 200-case campaign is a benchmark."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipelines import montecarlo as mc

ROOT = Path(__file__).resolve().parents[1]
SMALL = """
[campaign]
cases = 2
seed = 1
timeout_s = 400
[world]
peaks = [1, 2]
peak_height_m = [500, 1500]
min_peak_distance_to_runway_m = 6000
[start]
distance_m = [9000, 11000]
h_m = [2000, 2500]
min_height_above_ground_m = 1000
V_mps = [50, 60]
[failure]
degree_deg = [0, 15]
[air]
wind_speed_mps = [0, 5]
turbulence = ["light"]
"""
CASES = 2                # SMALL's cases: two workers fly them side by side
# a campaign whose every case is refused at once (a 24.5-25 deg jam: no manoeuvre of the estimated
# envelope at the start), for the Dask cluster's plumbing, not the flights (the campaign above flies)
REFUSED_AT_ONCE = SMALL.replace("degree_deg = [0, 15]", "degree_deg = [24.5, 25]")
KEYS = ("cases", "flown_safely", "no_safe_trajectory", "unsafe", "errors", "timeouts", "success_rate",
        "success_rate_ci")


@pytest.fixture(scope="module")
def campaign(tables, tmp_path_factory):
    d = tmp_path_factory.mktemp("mc")
    cfg = d / "small.toml"
    cfg.write_text(SMALL)
    out = d / "out"
    p = subprocess.run([sys.executable, "-m", "pipelines.montecarlo", "--config", str(cfg), "--out", str(out),
                        "--workers", "2", "--no-progress"], capture_output=True, text=True, timeout=1200, cwd=ROOT)
    return cfg, out, p


def test_campaign_classifies_every_case(campaign):
    _, out, p = campaign
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    for k in KEYS:
        assert k in s, k
    assert s["cases"] == CASES and s["errors"] == 0 and s["timeouts"] == 0
    assert s["flown_safely"] + s["no_safe_trajectory"] + s["unsafe"] == CASES
    assert s["success_rate"] == pytest.approx(s["flown_safely"] / CASES)
    lo, hi = s["success_rate_ci"]
    assert 0.0 <= lo <= s["success_rate"] <= hi <= 1.0
    import pandas as pd

    df = pd.read_csv(out / "cases.csv")
    assert len(df) == CASES and set(df.verdict_class) <= set(mc.CLASSES)
    assert df.reason.notna().all()
    # where each case's planning went (planner.solve_log): a case that planned names its slowest solve
    planned = df[df.solves > 0]
    assert len(planned) >= 1
    assert (planned.solves_failed <= planned.solves).all() and planned.slowest_solve_role.notna().all()
    assert (planned.slowest_solve_cpu_s > 0).all()
    assert (df.prebuilt_nlps >= 0).all() and (df.prebuild_s >= 0).all()     # what each case built before its failure
    for f in ("verdicts.png", "map.png", "distributions.png"):
        assert (out / f).is_file()


def test_every_case_is_written_as_a_scenario_that_loads_as_the_campaign_drew_it(campaign):
    """OUT/scenarios/case-NNNNN.toml holds each case's scenario as the campaign flew it: read back
    it is the campaign's dict, and it loads as a scenario (its flight seed and fixed latency in it)."""
    import tomllib

    from planner.scenario import Scenario

    cfg, out, _ = campaign
    camp = mc.Campaign.load(cfg)
    files = sorted((out / "scenarios").glob("case-*.toml"))
    assert [f.stem for f in files] == [f"case-{i:05d}" for i in range(CASES)]
    for i, f in enumerate(files):
        text = f.read_text()
        assert f"python -m pipelines.emergency --scenario {f}" in text
        assert tomllib.loads(text) == json.loads(json.dumps(camp.scenario(i), default=float))
        sc = Scenario.load(f)
        assert sc.name == f"case-{i:05d}" and sc.flight.seed == camp.scenario(i)["flight"]["seed"]
    assert tomllib.loads(files[1].read_text()) != json.loads(json.dumps(camp.scenario(0), default=float))  # control


def test_campaign_resumes_without_redoing_cases(campaign):
    cfg, out, _ = campaign
    before = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("case-*.json")}
    p = subprocess.run([sys.executable, "-m", "pipelines.montecarlo", "--config", str(cfg), "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    after = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("case-*.json")}
    assert after == before and len(after) == CASES
    q = subprocess.run([sys.executable, "-m", "pipelines.montecarlo", "--config", str(cfg), "--out", str(out),
                        "--seed", "99", "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert q.returncode == 1 and "another configuration or seed" in q.stderr


def test_cases_are_deterministic_and_feasible_by_construction():
    camp = mc.Campaign.from_dict({"campaign": {"cases": 50, "seed": 3}})
    assert camp.scenario(7) == camp.scenario(7) and camp.scenario(7) != camp.scenario(8)
    degrees = []
    for i in range(50):
        d = camp.scenario(i)
        for p in d["terrain"]["peaks"]:
            assert math.hypot(p["x_m"], p["y_m"]) >= camp.min_peak_distance_to_runway_m
        s = d["start"]
        ground = max([0.0] + [p["height_m"] * math.exp(-((s["x_m"] - p["x_m"]) / p["sx_m"]) ** 2
                                                       - ((s["y_m"] - p["y_m"]) / p["sy_m"]) ** 2)
                              for p in d["terrain"]["peaks"]])
        assert s["h_m"] - ground >= camp.min_height_above_ground_m - 1e-6 or s["h_m"] == camp.start_h_m.hi
        degrees.append(d["failure"]["degree_deg"])
    assert min(degrees) < 0 < max(degrees)                       # both signs


def test_every_shipped_campaign_config_loads_and_its_first_case_is_a_scenario():
    """Each configs/montecarlo*.toml is a valid campaign whose first case loads as a scenario (the
    keys a config ships are the keys the campaign reads; bad keys are refused: test_bad_campaign_configs)."""
    from planner.scenario import Scenario

    paths = sorted((ROOT / "configs").glob("montecarlo*.toml"))
    assert len(paths) >= 8
    for path in paths:
        Scenario.from_dict(mc.Campaign.load(path).scenario(0))


def test_a_campaign_can_tell_every_planner_its_estimates_uncertainty():
    """[failure] estimate_uncertainty_deg reaches every case's [planner] (and the campaign's identity);
    without it no case has the key (the campaign is what it was); a damage campaign refuses it."""
    from planner.scenario import Scenario

    told = mc.Campaign.from_dict({"campaign": {"cases": 3, "seed": 3}, "failure": {"estimate_uncertainty_deg": 1.0}})
    plain = mc.Campaign.from_dict({"campaign": {"cases": 3, "seed": 3}})
    assert Scenario.from_dict(told.scenario(1)).options.estimate_uncertainty_deg == 1.0
    assert "planner" not in plain.scenario(1) and told.digest() != plain.digest()
    assert {k: v for k, v in told.scenario(1).items() if k != "planner"} == plain.scenario(1)
    with pytest.raises(mc.CampaignError, match="a jam's keys"):
        mc.Campaign.from_dict({"failure": {"kind": "damage", "estimate_uncertainty_deg": 1.0}})


def test_a_dem_campaign_places_its_runways_and_starts_on_the_dem():
    """[world] kind = "dem": every case's runway is a node of the DEM on land, on its ground, with
    no node within the radius more than the relief above it (checked node by node, against the
    campaign's disc filter), it and the start inside the edge margin, the start high enough above
    the ground beneath it; each case loads as a scenario. Negative controls: a relief and margin
    that leave no site are refused with what to change, and each kind's keys are refused under the other."""
    from planner.scenario import Scenario

    camp = mc.Campaign.from_dict({"campaign": {"cases": 20, "seed": 3},
                                  "world": {"kind": "dem", "dem": "sample:topobathy.npz"}})
    dem = mc.load_dem(camp.dem)
    x0, x1, y0, y1 = dem.extent
    m = camp.edge_margin_m
    X, Y = np.meshgrid(dem.x, dem.y, indexing="ij")
    assert camp.scenario(4) == camp.scenario(4) and camp.scenario(4) != camp.scenario(5)
    runways = set()
    for i in range(20):
        d = camp.scenario(i)
        assert d["terrain"] == {"kind": "dem", "path": "sample:topobathy.npz"}
        rw, st = d["runway"], d["start"]
        i_n, j_e = int(np.argmin(np.abs(dem.x - rw["x_m"]))), int(np.argmin(np.abs(dem.y - rw["y_m"])))
        assert (dem.x[i_n], dem.y[j_e]) == (rw["x_m"], rw["y_m"]) and dem.z[i_n, j_e] > 0
        assert rw["h_m"] == pytest.approx(dem.z[i_n, j_e], abs=1e-6)
        near = np.hypot(X - rw["x_m"], Y - rw["y_m"]) <= camp.min_peak_distance_to_runway_m
        assert dem.z[near].max() - rw["h_m"] <= camp.max_relief_near_runway_m + 1e-6
        for x, y in ((rw["x_m"], rw["y_m"]), (st["x_m"], st["y_m"])):
            assert x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m
        ground = float(dem.elevation(st["x_m"], st["y_m"]))
        assert st["h_m"] - ground >= camp.min_height_above_ground_m - 1e-6 or st["h_m"] == camp.start_h_m.hi
        assert camp.start_distance_m.lo <= math.hypot(st["x_m"] - rw["x_m"], st["y_m"] - rw["y_m"]) \
            <= camp.start_distance_m.hi
        Scenario.from_dict(d)
        runways.add((rw["x_m"], rw["y_m"]))
    assert len(runways) > 10
    # a case's row names its runway (a DEM's is anywhere on it) and no peak count
    case = camp.scenario(0)
    case["failure"]["degree_deg"] = 40.0                     # past what is covered: refused before any flight
    row = mc.run_case(case)
    assert row["verdict_class"] == "no safe trajectory" and row["cause"] == "coverage"
    assert row["peaks"] is None and (row["runway_x_m"], row["runway_y_m"]) == (case["runway"]["x_m"],
                                                                              case["runway"]["y_m"])
    with pytest.raises(mc.CampaignError, match="no node of the DEM"):
        mc.Campaign.from_dict({"world": {"kind": "dem", "dem": "sample:topobathy.npz", "edge_margin_m": 120000}})
    with pytest.raises(mc.CampaignError, match="peaks: not a key of kind = 'dem'"):
        mc.Campaign.from_dict({"world": {"kind": "dem", "dem": "sample:topobathy.npz", "peaks": [1, 2]}})
    with pytest.raises(mc.CampaignError, match="dem: not a key of kind = 'gaussians'"):
        mc.Campaign.from_dict({"world": {"dem": "sample:topobathy.npz"}})
    with pytest.raises(mc.CampaignError, match="cannot load"):
        mc.Campaign.from_dict({"world": {"kind": "dem", "dem": "no-such-dem.npz"}})


def test_a_fixed_planning_latency_reaches_every_case_and_keeps_old_digests():
    """[campaign] planning_latency_s charges every solve a fixed time (a campaign that does not
    depend on the machine's load); without it each case charges its measured time, and the
    campaign's identity (resume digest) is what it was before the key existed."""
    from planner.scenario import Scenario

    fixed = mc.Campaign.from_dict({"campaign": {"cases": 5, "seed": 3, "planning_latency_s": 3.0}})
    measured = mc.Campaign.from_dict({"campaign": {"cases": 5, "seed": 3}})
    assert Scenario.from_dict(fixed.scenario(2)).flight.planning_latency_s == 3.0
    assert Scenario.from_dict(measured.scenario(2)).flight.planning_latency_s is None     # control
    fa, ma = fixed.scenario(2), measured.scenario(2)
    assert {k: v for k, v in fa.items() if k != "flight"} == {k: v for k, v in ma.items() if k != "flight"}
    assert fixed.digest() != measured.digest()
    legacy = {k: v for k, v in mc.asdict(measured).items()     # the fields before these keys existed
              if k not in ("planning_latency_s", "damage_cases", "resolve_diverged_guides", "terrain", "dem",
                           "max_relief_near_runway_m", "edge_margin_m", "estimate_uncertainty_deg")}
    assert measured.digest() == mc.hashlib.sha256(mc.json.dumps(legacy, sort_keys=True, default=str)
                                                  .encode()).hexdigest()
    with pytest.raises(mc.CampaignError, match="planning_latency_s"):
        mc.Campaign.from_dict({"campaign": {"planning_latency_s": -1.0}})


def test_the_planning_latency_flag_makes_another_campaign(tmp_path, capsys):
    """--planning-latency-s sets [campaign] planning_latency_s: an output of the measured campaign
    is refused as another campaign's (nothing is flown), and a negative latency is refused."""
    import json

    cfg = tmp_path / "c.toml"
    cfg.write_text("[campaign]\ncases = 2\nseed = 3\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "campaign.json").write_text(json.dumps({"digest": mc.Campaign.load(cfg).digest()}))
    from models.outputs import MARKER

    (out / MARKER).write_text("")
    assert mc.main(["--config", str(cfg), "--out", str(out), "--planning-latency-s", "3"]) == 1
    assert "another configuration" in capsys.readouterr().err
    assert mc.main(["--config", str(cfg), "--out", str(tmp_path / "o2"), "--planning-latency-s", "-1"]) == 1
    assert "--planning-latency-s" in capsys.readouterr().err


def test_wilson_interval():
    lo, hi = mc.wilson(99, 100)
    assert lo == pytest.approx(0.9455, abs=1e-3) and hi == pytest.approx(0.9982, abs=1e-3)
    assert mc.wilson(0, 4)[0] == 0.0 and mc.wilson(4, 4)[1] == 1.0     # exactly: the interval holds k/n
    assert all(lo <= k / n <= hi for n in range(1, 60) for k in range(n + 1) for lo, hi in [mc.wilson(k, n)])


@pytest.mark.parametrize("text,match", [("[campaign]\ncases = 0\n", r"\[campaign\] cases"),
                                        ("[air]\nturbulence = [\"gale\"]\n", r"turbulence\[0\]"),
                                        ("[start]\nh_m = [5000, 100]\n", "below min"),
                                        ("[world]\npeakz = 3\n", "unknown key"),
                                        ("[failure]\nkind = \"rudr\"\n", r"\[failure\] kind"),
                                        ("[failure]\nkind = \"damage\"\ndegree_deg = [1, 2]\n", "a jam's keys"),
                                        ("[failure]\nkind = \"damage\"\ndamage_cases = [7]\n", r"damage_cases\[0\]"),
                                        ("[failure]\ndamage_cases = [1]\n", "not a rudder jam")])
def test_bad_campaign_configs(tmp_path, text, match):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    with pytest.raises(mc.CampaignError, match=match):
        mc.Campaign.load(cfg)
    assert mc.main(["--config", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 1


def test_campaign_on_a_dask_cluster(tables, tmp_path, capsys):
    """A case sent to a Dask scheduler comes back classified, with its reason (one that is refused
    at once: what travels is the same as for a flight, which the local campaign above flies)."""
    distributed = pytest.importorskip("distributed")
    cfg = tmp_path / "small.toml"
    cfg.write_text(REFUSED_AT_ONCE)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        assert mc.main(["--config", str(cfg), "--out", str(tmp_path / "out"), "--cases", "1", "--no-progress",
                        "--scheduler", cluster.scheduler_address]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["cases"] == 1 and s["errors"] == 0 and s["no_safe_trajectory"] == 1
    import pandas as pd

    row = pd.read_csv(tmp_path / "out" / "cases.csv").iloc[0]
    assert "has no manoeuvre" in row.reason and row.cause == "no-hold"
    assert "no manoeuvre at any of its altitudes" in row.reason     # at 24.5-25 deg the reserved envelope is empty
    assert s["refusal_causes"] == {"no-hold": 1} and s["cases_with_hold"] == 0
    # the case flown alone from its scenario file: the same refusal, word for word
    from pipelines import emergency

    code = emergency.main(["--scenario", str(tmp_path / "out" / "scenarios" / "case-00000.toml"),
                           "--out", str(tmp_path / "alone")])
    assert code == 2 and capsys.readouterr().err.strip().endswith(row.reason)


def test_the_summary_counts_refusals_by_cause_and_the_rate_where_a_hold_existed():
    """success_rate_with_hold leaves out only the cases refused before any planning (counted by
    hand here: 8 cases, 3 of them refused before planning, 3 flown safely: 3 of 5). A refusal
    recorded without a cause (a row of an older campaign) stays in its denominator. Control: the
    plain success rate counts every case."""
    rows = ([{"verdict_class": "flown safely"}] * 3
            + [{"verdict_class": "no safe trajectory", "cause": "no-hold"}] * 2
            + [{"verdict_class": "no safe trajectory", "cause": "coverage"},
               {"verdict_class": "no safe trajectory", "cause": "no-plan"},
               {"verdict_class": "unsafe", "cause": None}])
    rows[0] = {**rows[0], "touchdown_sink_mps": 3.0, "touchdown_bank_deg": -12.0, "touchdown_speed_mps": 40.0}
    rows[1] = {**rows[1], "touchdown_sink_mps": 5.0, "touchdown_bank_deg": 4.0, "touchdown_speed_mps": 50.0}
    camp = mc.Campaign.from_dict({"campaign": {"cases": 9}})
    s = mc.summarise(rows, camp, 8)
    # the arrival state over the flown-safely cases that record one (2 of the 3): min, median, max
    assert s["arrival"]["cases"] == 2 and s["arrival"]["sink_mps"] == [3.0, 4.0, 5.0]
    assert s["arrival"]["bank_abs_deg"] == [4.0, 8.0, 12.0] and s["arrival"]["speed_mps"] == [40.0, 45.0, 50.0]
    assert s["refusal_causes"] == {"coverage": 1, "no-hold": 2, "no-plan": 1} and s["refusals_without_cause"] == 0
    assert s["cases_with_hold"] == 5 and s["success_rate_with_hold"] == pytest.approx(3 / 5)
    assert s["success_rate"] == pytest.approx(3 / 8)
    lo, hi = s["success_rate_with_hold_ci"]
    assert lo < 3 / 5 < hi
    old = mc.summarise(rows + [{"verdict_class": "no safe trajectory"}], camp, 9)
    assert old["refusals_without_cause"] == 1 and old["cases_with_hold"] == 6


def test_a_hold_the_loop_cannot_hold_in_turbulence_is_a_refusal_before_planning():
    """The gust check's refusal (cause "turbulence": planner.gust_response) comes before any
    planning, as "no-hold" does, and leaves the rate where a hold could be held; an in-flight
    refusal stays in it (control)."""
    rows = ([{"verdict_class": "flown safely"}] * 2
            + [{"verdict_class": "no safe trajectory", "cause": "turbulence"},
               {"verdict_class": "no safe trajectory", "cause": "in-flight"}])
    s = mc.summarise(rows, mc.Campaign.from_dict({"campaign": {"cases": 4}}), 4)
    assert s["refusal_causes"]["turbulence"] == 1
    assert s["cases_with_hold"] == 3 and s["success_rate_with_hold"] == pytest.approx(2 / 3)


@pytest.mark.parametrize("vals", [[1e20], [float("inf")], [5.0, 5.0], [-9e54, 600.0, 700.0]])
def test_figures_survive_a_diverged_flight(tmp_path, vals):
    """A diverged case's figures (infinite or absurd) must not break the campaign's report."""
    import numpy as np
    import pandas as pd

    n = len(vals)
    df = pd.DataFrame({"verdict_class": ["unsafe"] * n, "degree_deg": [1.0] * n, "wind_speed_mps": [1.0] * n,
                       "start_x_m": [0.0] * n, "start_y_m": [0.0] * n, "sim_min_clearance_m": vals,
                       "sim_max_tracking_error_m": vals, "worst_x_m": [np.nan] * n, "worst_y_m": [np.nan] * n})
    assert all(p.is_file() for p in mc.figures(df, tmp_path))


def test_an_unsafe_case_is_placed_where_it_first_went_wrong(monkeypatch):
    """The row of an unsafe case (its flight stubbed: a clearance lost at 30 s at x = 1500 m, the
    worst tracking error later at x = 3000 m) records where it first went wrong, and its own wall
    time (the case CI found: an unsafe row ended in a TypeError). Control: with no event time, the
    place is where the flight ended."""
    import numpy as np

    import planner.inflight
    from planner.result import PlanResult
    from planner.simulate import Flight

    t = np.arange(0.0, 61.0)
    n = len(t)
    fl = Flight(t=t, x=50.0 * t, y=np.zeros(n), h=np.full(n, 500.0), V=np.full(n, 50.0), alpha=np.zeros(n),
                beta=np.zeros(n), phi=np.zeros(n), theta=np.zeros(n), psi=np.zeros(n), controls=np.zeros((n, 4)),
                tracking_error=np.where(t == 60.0, 900.0, 10.0), sim_s=0.0)
    first = {"sim_first_event_s": 30.0}

    def fly(sc, est, aircraft, *a, **k):
        return PlanResult(sc.name, "piecewise", "unsafe", "terrain clearance flown ...", dict(first), flight=fl)

    monkeypatch.setattr(planner.inflight, "fly_from_failure", fly)
    camp = mc.Campaign.from_dict(__import__("tomllib").loads(SMALL))
    row = mc.run_case(camp.scenario(0))
    assert row["verdict_class"] == "unsafe" and row["worst_x_m"] == 1500.0 and 0.0 <= row["wall_s"] < 60.0
    first["sim_first_event_s"] = None
    assert mc.run_case(camp.scenario(0))["worst_x_m"] == 3000.0


def _stand_in_case(scenario: dict, path: str) -> None:
    """A case worker's stand-in flight (module level: a spawned worker imports it): case 1 hangs,
    case 2 kills its process, the others write a row naming the process that flew them."""
    import os
    import time

    i = scenario["i"]
    if i == 1:
        time.sleep(600)
    if i == 2:
        os._exit(3)
    Path(path).write_text(json.dumps({"case": f"case-{i:05d}", "verdict_class": "flown safely", "pid": os.getpid()}))


def test_case_workers_fly_cases_one_after_another_and_are_replaced_when_a_case_hangs_or_dies(tmp_path):
    """One case worker: cases 0, 3 and 4 flown (3 and 4 by the same process: what one case built
    serves the next), case 1 past its timeout (killed, its worker replaced), case 2's process
    dead (a program error, named, its worker replaced). Control: case 0's process is not case 3's."""
    from types import SimpleNamespace

    camp = SimpleNamespace(scenario=lambda i: {"i": i}, timeout_s=3.0)
    updates = []
    bar = SimpleNamespace(update=updates.append)
    mc._run_local(camp, [0, 1, 2, 3, 4], tmp_path, 1, bar, fly=_stand_in_case)
    rows = [json.loads((tmp_path / f"case-{i:05d}.json").read_text()) for i in range(5)]
    assert [r["verdict_class"] for r in rows] == ["flown safely", "timeout", "error", "flown safely", "flown safely"]
    assert "no answer within 3 s" in rows[1]["reason"] and "died (exit 3)" in rows[2]["reason"]
    assert rows[3]["pid"] == rows[4]["pid"] and rows[0]["pid"] != rows[3]["pid"]
    assert len(updates) == 5


class _SlowStartCase:
    """A case flier whose worker takes 5 s to start (unpickling it, in the spawned worker's
    start-up, sleeps): a machine loaded enough to make a worker's imports slow."""

    def __setstate__(self, state):
        import time
        time.sleep(5.0)

    def __reduce__(self):
        return (_SlowStartCase, (), {"slow": True})

    def __call__(self, scenario: dict, path: str) -> None:
        Path(path).write_text(json.dumps({"case": f"case-{scenario['i']:05d}", "verdict_class": "flown safely"}))


def test_a_case_timeout_counts_from_when_its_worker_takes_it_up_not_from_the_workers_start_up(tmp_path):
    """A worker 5 s in starting, a 3 s case timeout: the case is flown, not timed out (before, the
    clock ran from the case's sending, and a loaded machine's slow imports timed cases out).
    Control: the case was sent more than 3 s before its row came back, so a clock from the
    sending would have timed it out; and a case that hangs once taken up is still timed out
    (the test above)."""
    from types import SimpleNamespace

    camp = SimpleNamespace(scenario=lambda i: {"i": i}, timeout_s=3.0)
    t0 = time.monotonic()
    mc._run_local(camp, [0], tmp_path, 1, SimpleNamespace(update=lambda n: None), fly=_SlowStartCase())
    assert json.loads((tmp_path / "case-00000.json").read_text())["verdict_class"] == "flown safely"
    assert time.monotonic() - t0 > camp.timeout_s


def test_sigterm_stops_the_campaign_and_its_case_processes(tables, tmp_path):
    """SIGTERM to the campaign (a scheduler's kill, `kill PID`) exits 130 with the resume hint and
    leaves no case process running (before, the parent died at once and its case flew on,
    orphaned). Control: the case process was running when the signal was sent."""
    import os
    import signal
    import time

    import psutil                         # a test dependency (pyproject's [test]): never skipped
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    p = subprocess.Popen([sys.executable, "-m", "pipelines.montecarlo", "--config", str(cfg), "--out",
                          str(tmp_path / "out"), "--workers", "1", "--no-progress"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children = []
    for _ in range(300):
        children = psutil.Process(p.pid).children(recursive=True)
        if children:
            break
        time.sleep(0.1)
    assert children, "no case process started"
    time.sleep(1.0)
    assert all(c.is_running() for c in children)
    os.kill(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "run the same command to finish" in err, err[-2000:]
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive


def test_a_damage_campaign_draws_nasas_cases_as_scenarios():
    """configs/montecarlo-damage.toml: each case one of NASA's damage cases (planned as it is: no
    estimate error), in the default campaign's worlds, accepted by the scenario loader; a jam
    campaign's cases and identity are what they were before damage cases existed (control: its
    scenarios carry a jam degree and an estimate error)."""
    from planner.scenario import Scenario

    camp = mc.Campaign.load(ROOT / "configs" / "montecarlo-damage.toml")
    drawn = set()
    for i in range(30):
        d = camp.scenario(i)
        assert set(d["failure"]) == {"kind", "case"} and d["failure"]["kind"] == "damage"
        sc = Scenario.from_dict(d)
        assert sc.failure_label == f"damage:{d['failure']['case']}" and sc.estimate_error_deg == 0.0
        drawn.add(d["failure"]["case"])
    assert drawn == {1, 2, 3, 4, 5, 6}
    jam = mc.Campaign.load(ROOT / "configs" / "montecarlo.toml")
    assert set(jam.scenario(0)["failure"]) == {"kind", "degree_deg", "estimate_error_deg"}
    assert "damage_cases" not in json.dumps(jam.digest()) and camp.digest() != jam.digest()
    # one elevator side makes its cases; its table answers jams to 20 deg either way, the elevator's to 5;
    # a kind no estimator covers keeps every degree (each case to be refused as not covered)
    one_side = mc.Campaign.from_dict({"failure": {"kind": "elevator-left", "degree_deg": [0, 2]}})
    assert one_side.scenario(0)["failure"]["kind"] == "elevator-left"
    assert mc.trained_limit_deg("elevator-left") == 20.0 and mc.trained_limit_deg("elevator") == 5.0
    assert mc.trained_limit_deg("no-such-kind") == math.inf
    # the worlds and start positions are the jam campaign's: the failure, and what is drawn after it, differ
    assert all(camp.scenario(3)["start"][k] == jam.scenario(3)["start"][k] for k in ("x_m", "y_m", "h_m"))
    assert camp.scenario(3)["terrain"] == jam.scenario(3)["terrain"]


def test_the_elevator_campaign_draws_one_sign_within_its_table():
    """configs/montecarlo-elevator.toml draws elevator jams of 0 .. 3.75 deg, one sign (an elevator
    jam at -d is not the mirror image of +d), planned within 0.25 deg of the jam and within the
    table's 5 deg; each case loads as a scenario of that failure."""
    from planner.scenario import Scenario

    camp = mc.Campaign.load(ROOT / "configs" / "montecarlo-elevator.toml")
    degrees = []
    for i in range(40):
        d = camp.scenario(i)
        f = d["failure"]
        assert f["kind"] == "elevator" and 0.0 <= f["degree_deg"] <= 3.75 and abs(f["estimate_error_deg"]) <= 0.25
        assert 55.0 <= d["start"]["V_mps"] <= 80.0
        degrees.append(f["degree_deg"])
        assert Scenario.from_dict(d).failure_label.startswith("elevator-jam:")
    assert min(degrees) < 1.0 and max(degrees) > 2.75            # the range is drawn, not one jam
    assert mc.trained_limit_deg("elevator") == 5.0


def test_a_campaign_can_fly_every_case_with_its_guides_resolved():
    """``[campaign] resolve_diverged_guides = true`` writes ``[planner] resolve_diverged_guides = true``
    into every case's scenario, which the scenario loader accepts, and is part of the campaign's
    identity; false (the default) changes neither the scenarios nor the identity, so that a
    campaign begun before the key existed resumes (control: the key given as false)."""
    from planner.scenario import Scenario

    base = {"campaign": {"cases": 3, "planning_latency_s": 3.0}}
    default = mc.Campaign.from_dict(base)
    off = mc.Campaign.from_dict({"campaign": {**base["campaign"], "resolve_diverged_guides": False}})
    on = mc.Campaign.from_dict({"campaign": {**base["campaign"], "resolve_diverged_guides": True}})
    assert off.digest() == default.digest() and on.digest() != default.digest()
    assert "planner" not in default.scenario(1) and off.scenario(1) == default.scenario(1)
    d = on.scenario(1)
    assert d["planner"] == {"resolve_diverged_guides": True}
    assert {k: v for k, v in d.items() if k != "planner"} == default.scenario(1)
    assert Scenario.from_dict(d).options.resolve_diverged_guides
    with pytest.raises(mc.CampaignError, match=r"\[campaign\] resolve_diverged_guides must be true"):
        mc.Campaign.from_dict({"campaign": {"resolve_diverged_guides": "yes"}})
