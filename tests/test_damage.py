"""NASA's damage cases end to end (issue 13 item 3): the database's discrete failure axis, the
slice-table estimator (checked against an analytic family of slices and against real trims of
the damaged aircraft where the table interpolates), the scenario, and the refusals that name
what is covered."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from envelope import slices, store
from envelope.estimator import Estimator, EstimatorError, shipped_path
from models.limits import CONTROL_RESERVE
from models.units import DEG

H = np.array([0.0, 1000.0, 3000.0])
G = np.deg2rad([-4.0, -2.0, 0.0, 2.0])
K = 64


def _ellipses(centre, degrees=(1.0, 2.0), empty=(), kind="damage") -> store.Boundaries:
    """A database of elliptic slices whose centre is ``centre(h, gamma, degree)`` -> (V, psidot);
    ``empty``: (failure index, h index, gamma index) slices with no envelope."""
    t = 2 * np.pi * np.arange(K) / K
    shape = (len(degrees) + 1, len(H), len(G))
    V, P = np.zeros(shape + (K,)), np.zeros(shape + (K,))
    for f, d in enumerate((np.nan,) + tuple(degrees)):
        for i, h in enumerate(H):
            for j, g in enumerate(G):
                cV, cP = centre(h, g, 0.0 if np.isnan(d) else d)
                V[f, i, j], P[f, i, j] = cV + 12 * np.cos(t), cP + 0.1 * np.sin(t)
    flags, area = np.zeros(shape, np.int8), np.full(shape, np.pi * 12 * 0.1)
    for idx in empty:
        flags[idx], area[idx] = 1, 0.0
        V[idx], P[idx] = np.nan, np.nan
    labels = ("none",) + tuple(f"damage:{d:g}" if kind == "damage" else f"{kind}-jam:{d:g}" for d in degrees)
    return store.Boundaries(labels, np.array((np.nan,) + tuple(degrees)), H, G, np.linspace(26, 100, 38),
                            np.linspace(-16, 12, 57) * DEG, V, P, flags, area, "synthetic", "reserved", 0.15)


def _affine(h, g, d):
    return 50 + 0.004 * h + 80 * g + 3 * d, 0.02 * d - 0.5 * g + 1e-5 * h


def _curved(h, g, d):
    return 50 + 4e-6 * (h - 1500) ** 2 + 3 * d, 400 * g**2


def test_a_table_interpolates_an_affine_family_exactly_between_its_slices():
    """Between database slices the table's boundary is the bilinear interpolation of theirs:
    exact for a family of slices that moves affinely with h and gamma (the analytic truth), at
    the slices themselves and between them; case 2 is its own slice, never a blend with case 1."""
    est = slices.table(_ellipses(_affine))
    t = 2 * np.pi * np.arange(K) / K
    for h, g, d in ((1000.0, -2 * DEG, 1.0), (400.0, -3.1 * DEG, 1.0), (2200.0, 1.3 * DEG, 2.0)):
        V, P, ok = est.boundary(h, g, d)
        cV, cP = _affine(h, g, d)
        assert bool(ok[0])
        np.testing.assert_allclose(V[0], cV + 12 * np.cos(t), atol=1e-4)
        np.testing.assert_allclose(P[0], cP + 0.1 * np.sin(t), atol=1e-6)
    # negative control: a family curved in h and gamma is not reproduced between its slices
    curved = slices.table(_ellipses(_curved))
    V, P, _ = curved.boundary(2000.0, -1 * DEG, 1.0)
    cV, cP = _curved(2000.0, -1 * DEG, 1.0)
    assert np.abs(V[0] - (cV + 12 * np.cos(t))).max() > 0.5


def test_a_jam_table_interpolates_in_the_degree_too_and_mirrors_a_negative_jam():
    """For a jam the table is trilinear: exact for the affine family at a degree between the
    table's; a negative rudder jam is answered as the mirror image of the positive one (psidot
    negated, the points reversed); a jam beyond the table's degrees is refused. The negative
    control: the damage table answers no degree between its cases."""
    est = slices.table(_ellipses(_affine, degrees=(0.0, 5.0, 10.0), kind="rudder"))
    assert not est.weights.discrete and est.mirrors
    t = 2 * np.pi * np.arange(K) / K
    V, P, ok = est.boundary(1800.0, -1.7 * DEG, 6.5)
    cV, cP = _affine(1800.0, -1.7 * DEG, 6.5)
    np.testing.assert_allclose(V[0], cV + 12 * np.cos(t), atol=1e-4)
    np.testing.assert_allclose(P[0], cP + 0.1 * np.sin(t), atol=1e-6)
    Vm, Pm, okm = est.boundary(1800.0, -1.7 * DEG, -6.5)
    np.testing.assert_allclose(Vm[0], V[0, ::-1])
    np.testing.assert_allclose(Pm[0], -P[0, ::-1])
    with pytest.raises(EstimatorError, match="outside the trained range"):
        est.boundary(1800.0, -1.7 * DEG, 12.0)
    with pytest.raises(EstimatorError, match="not one of the cases"):
        slices.table(_ellipses(_affine, degrees=(1.0, 2.0))).boundary(1800.0, 0.0, 1.5)


def test_a_jam_table_is_measured_on_degrees_it_never_held():
    """``build`` leaves the held-out degrees out of the table and measures them as a network's
    (envelope.evaluate); for the affine family the interpolation is exact, so they score 1. A damage
    table has no degree to hold out and says so."""
    b = _ellipses(_affine, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder")
    est = slices.build(b, hold_out=(2.0,))
    assert est.meta["train_degrees_deg"] == [0.0, 1.0, 3.0, 4.0] and est.meta["held_out_degrees_deg"] == [2.0]
    assert est.meta["held_out_metrics"]["median_iou"] > 0.99
    assert est.meta["held_out_metrics"]["false_safe_area"] < 0.01
    with pytest.raises(ValueError, match="not all in the database"):
        slices.build(b, hold_out=(2.5,))
    with pytest.raises(ValueError, match="none is held out"):
        slices.build(_ellipses(_affine), hold_out=(1.0,))


def test_a_jam_table_is_measured_on_a_database_of_degrees_between_its_own():
    """With a second database on the same grid (``truth``), every degree of the first goes in the table,
    every other degree of the second calibrates the margin and the rest are measured: for the affine
    family the table is exact between its degrees, so they score 1 and need no margin. The control: a
    truth whose slices at those degrees are 25 m/s faster than the family's scores far less and needs
    a large margin, so the measurement and the calibration read the truth. A truth that
    shares a degree with the table, lies on another grid, or comes with held-out degrees as well, is
    refused, naming why."""
    b = _ellipses(_affine, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder")
    truth = _ellipses(_affine, degrees=(0.5, 1.5, 2.5), kind="rudder")
    est = slices.build(b, truth=truth)
    assert est.meta["train_degrees_deg"] == [0.0, 1.0, 2.0, 3.0, 4.0] and est.meta["held_out_degrees_deg"] == [1.5]
    assert est.meta["calibration_degrees_deg"] == [0.5, 2.5] and est.meta["conservative_margin"] == 0.0
    assert est.meta["held_out_db_sha256"] == truth.sha256
    m = est.meta["held_out_metrics"]
    assert m["median_iou"] > 0.99 and m["false_safe_area"] < 0.01
    faster = _ellipses(lambda h, g, d: (_affine(h, g, d)[0] + 25.0, _affine(h, g, d)[1]), degrees=(0.5, 1.5, 2.5),
                       kind="rudder")
    est = slices.build(b, truth=faster)
    assert est.meta["held_out_metrics"]["median_iou"] < 0.5 and est.meta["held_out_metrics"]["false_safe_area"] > 0.5
    assert est.meta["conservative_margin"] > 0.1                # calibrated on the truth, which is far off
    with pytest.raises(ValueError, match="needs two at least"):
        slices.build(b, truth=_ellipses(_affine, degrees=(0.5,), kind="rudder"))
    with pytest.raises(ValueError, match=r"the table's own degrees \[2.0\]"):
        slices.build(b, truth=_ellipses(_affine, degrees=(0.5, 2.0), kind="rudder"))
    other = _ellipses(_affine, degrees=(0.5,), kind="rudder")
    with pytest.raises(ValueError, match="differs from the table.s database in the h axis"):
        slices.build(b, truth=store.Boundaries(*(other.h[:2] if f == "h" else getattr(other, f)
                                                 for f in store.Boundaries.__dataclass_fields__)))
    with pytest.raises(ValueError, match="not both"):
        slices.build(b, hold_out=(2.0,), truth=truth)
    with pytest.raises(ValueError, match="damage cases are not interpolated"):
        slices.build(_ellipses(_affine), truth=_ellipses(_affine, degrees=(3.0,)))


def test_two_databases_on_one_grid_merge_into_one_table_of_all_their_jams():
    """The jams of two databases (0, 2, 4 and 1, 3) make the table of all five, sorted, each slice the
    one its database holds, the unimpaired aircraft once and first; the table is the one built on a
    single database of the five to the bit. Controls: databases on other grids, of another envelope,
    or sharing a failure are refused, naming why."""
    def bent(h, g, d):                          # a centre curved in the degree: the odd jams are not
        V, P = _curved(h, g, d)                 # their even neighbours' interpolation
        return V + 2.0 * d**2, P

    whole = _ellipses(bent, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder")
    even = _ellipses(bent, degrees=(0.0, 2.0, 4.0), kind="rudder")
    odd = _ellipses(bent, degrees=(1.0, 3.0), kind="rudder")
    odd = replace(odd, failure_label=odd.failure_label[1:], failure_degree_deg=odd.failure_degree_deg[1:],
                  V=odd.V[1:], psidot=odd.psidot[1:], flags=odd.flags[1:], area=odd.area[1:])   # no unimpaired
    m = store.merge_boundaries([odd, even])
    assert m.failure_label == whole.failure_label and m.sha256 == "synthetic+synthetic"
    for f in ("failure_degree_deg", "V", "psidot", "flags", "area"):
        np.testing.assert_array_equal(getattr(m, f), getattr(whole, f))
    at = (np.array([2500.0, 800.0]), np.array([0.02, -0.05]), np.array([1.5, 3.7]))
    for a, b in zip(slices.table(m).boundary(*at), slices.table(whole).boundary(*at)):
        np.testing.assert_array_equal(a, b)
    assert np.abs(slices.table(even).boundary(*at)[0] - slices.table(whole).boundary(*at)[0]).min() > 0.5  # odd jams count
    with pytest.raises(ValueError, match="share the failures"):
        store.merge_boundaries([even, even])
    with pytest.raises(ValueError, match="h axis"):
        store.merge_boundaries([even, replace(odd, h=odd.h + 1.0)])
    with pytest.raises(ValueError, match=r"the envelope \('plain' against 'reserved'\)"):
        store.merge_boundaries([even, replace(odd, envelope="plain")])


def test_a_margin_by_interval_is_its_own_calibration_or_its_neighbours_never_a_held_out_degrees():
    """Calibrated on a held-out database, each interval between the table's degrees takes the margin its
    own calibration degree needs, or, holding none (a held-out degree's interval), the larger of its
    neighbours'; the estimator reads it at the planned degrees (the largest over them), a degree on an
    edge the larger of its two intervals', a negative rudder jam at its magnitude. Without ``at`` it
    erodes by the largest (``conservative_margin``). The control: an estimator with one margin gives
    it at every degree."""
    m = slices.margin_by_interval([0.0, 1.0, 2.0, 3.0, 4.0], {0.5: 0.1, 2.5: 0.0})
    assert m == [0.1, 0.1, 0.0, 0.0]
    assert slices.margin_by_interval([0.0, 1.0, 2.0], {0.5: 0.02}) == [0.02, 0.02]
    est = slices.table(_ellipses(_affine, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder"))
    plain = Estimator(est.weights, {**est.meta, "conservative_margin": 0.07})
    assert [plain.margin_at(d) for d in (0.5, 2.5, -3.0)] == [0.07, 0.07, 0.07]          # the control
    est = Estimator(est.weights, {**est.meta, "conservative_margin": 0.1,
                                  "conservative_margin_by_interval": {"edges_deg": [0.0, 1.0, 2.0, 3.0, 4.0],
                                                                      "margin": m}})
    assert est.margin_at([0.5]) == 0.1 and est.margin_at([2.5, 3.5]) == 0.0 and est.margin_at([2.0]) == 0.1
    assert est.margin_at([-2.5]) == 0.0 and est.margin_at([-1.5]) == 0.1                 # mirrored
    assert est.conservative(at=[2.5]).margin == 0.0 and est.conservative().margin == 0.1
    assert est.conservative(0.03, at=[0.5]).margin == 0.03                               # a margin given wins
    truth = _ellipses(_affine, degrees=(0.5, 1.5, 2.5, 3.5), kind="rudder")
    built = slices.build(_ellipses(_affine, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder"), truth=truth)
    assert built.meta["conservative_margin_by_interval"]["margin"] == [0.0, 0.0, 0.0, 0.0]


def test_a_one_margin_kind_keeps_one_margin_for_every_degree(monkeypatch):
    """The elevator's table keeps one margin (envelope.slices.ONE_MARGIN: its margin is also the elevator
    loop's headroom at a band's edge). Calibrated on a held-out database whose 0.5 deg slice lies 3 m/s
    beside the table's interpolation, a table of a margin-by-interval kind erodes the intervals about it
    and not the others; a table of a one-margin kind erodes every degree by the margin of the calibration
    degrees together. The control: the same kind's table by interval, whose far degrees take none."""
    def shifted(h, g, d):
        V, P = _affine(h, g, d)
        return V + (3.0 if np.isclose(d, 0.5) else 0.0), P

    assert "elevator" in slices.ONE_MARGIN
    table_db = _ellipses(_affine, degrees=(0.0, 1.0, 2.0, 3.0, 4.0), kind="rudder")
    truth = _ellipses(shifted, degrees=(0.5, 1.5, 2.5, 3.5), kind="rudder")
    by_interval = slices.build(table_db, truth=truth)
    m = by_interval.meta["conservative_margin_by_interval"]["margin"]
    assert m[0] > 0.0 and m[1] == m[0] and m[2] == m[3] == 0.0                  # the control
    assert by_interval.margin_at([3.5]) == 0.0
    monkeypatch.setattr(slices, "ONE_MARGIN", frozenset({"rudder"}))
    one = slices.build(table_db, truth=truth)
    assert "conservative_margin_by_interval" not in one.meta
    assert 0.0 < one.meta["conservative_margin"] <= m[0]
    assert one.margin_at([3.5]) == one.meta["conservative_margin"] == one.margin_at([0.5])


def test_an_interval_far_from_a_calibration_takes_the_nearest_calibrated_on_either_side():
    """A table twice as fine as its held-out database (the elevator's 33 jams, 0.3125 deg apart, calibrated on
    jams 1.25 deg apart): an interval with no calibration degree takes the larger of the nearest calibrated
    intervals' on either side, not the largest of all. The control: where no interval is calibrated, the
    largest of all."""
    edges = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    assert slices.margin_by_interval(edges, {0.5: 0.01, 4.5: 0.0, 7.5: 0.03}) == [0.01, 0.01, 0.01, 0.01, 0.0,
                                                                                   0.03, 0.03, 0.03]
    assert slices.margin_by_interval([0.0, 1.0], {2.5: 0.04}) == [0.04]                  # the control


def test_a_cell_next_to_an_empty_slice_is_empty_and_a_case_between_cases_is_refused():
    est = slices.table(_ellipses(_affine, empty=[(1, 1, 1)]))        # case 1, h = 1000 m, gamma = -2 deg
    _, _, ok = est.boundary(np.array([500.0, 500.0, 2000.0, 500.0]), np.array([-3, -1, -3, 1]) * DEG, 1.0)
    np.testing.assert_array_equal(ok, [False, False, False, True])   # the four cells about it; one that is not
    assert est.boundary(500.0, -3 * DEG, 2.0)[2][0]                  # control: case 2 has that slice
    with pytest.raises(EstimatorError, match=r"damage 1.5 is not one of the cases the table holds \(1, 2\)"):
        est.boundary(500.0, -3 * DEG, 1.5)
    with pytest.raises(EstimatorError, match="does not cover rudder failures: it covers damage cases 1, 2"):
        est.check_covers("rudder", 1.0)


def test_a_saved_table_loads_as_it_was_and_a_mismatched_one_is_refused(tmp_path):
    import json

    est = slices.table(_ellipses(_affine))
    est.save(tmp_path / "t")
    back = Estimator.load(tmp_path / "t")
    assert back.is_table and back.kind == "damage"
    X = (700.0, -0.7 * DEG, 2.0)
    np.testing.assert_allclose(back.boundary(*X)[0], est.boundary(*X)[0], atol=1e-3)
    meta = json.loads((tmp_path / "t" / "meta.json").read_text())
    meta["h"] = meta["h"][:-1]                                         # metadata of another table
    (tmp_path / "t" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(EstimatorError, match="come from different builds"):
        Estimator.load(tmp_path / "t")


def test_the_shipped_table_met_the_held_out_targets():
    """The shipped damage table's held-out metrics (slices it did not see, at twice its spacing:
    envelope.slices.held_out_pairs) meet the rudder estimator's targets."""
    est = Estimator.load(shipped_path(CONTROL_RESERVE, "damage"))
    m = est.meta["held_out_metrics"]
    assert est.is_table and est.meta["train_degrees_deg"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert m["median_iou"] >= 0.97 and m["false_safe_area"] <= 0.02 and m["false_safe_area_conservative"] <= 0.005


@pytest.mark.parametrize("case", [2, 4])
def test_inside_the_table_between_its_slices_the_damaged_aircraft_trims(case, trimmer):
    """At 3500 m and -2.5 deg, between the database's slices, manoeuvres well inside the shipped
    table's envelope of damage case ``case`` trim for that damaged aircraft as members of the
    reserved MFE (the trims are the truth: none of them is in the database); a manoeuvre far
    outside (fast, in a tight left turn) does not."""
    from envelope.membership import in_mfe
    from envelope.reserve import keeps_reserve

    est = Estimator.load(shipped_path(CONTROL_RESERVE, "damage"))
    h, g = 3500.0, -2.5 * DEG
    bV, bP, ok = est.boundary(h, g, float(case))
    assert bool(ok[0])
    cV, cP = bV[0].mean(), bP[0].mean()
    V, P = cV + 0.6 * (bV[0] - cV)[::8], cP + 0.6 * (bP[0] - cP)[::8]
    tr = trimmer(f"damage:{case}")
    b = tr.trim_points(np.full(V.size + 1, h), np.r_[V, 95.0], np.full(V.size + 1, g), np.r_[P, -15 * DEG])
    member = in_mfe(b.status, b.stable, b.controllable)
    kept = keeps_reserve(b.g, tr.structure.free_groups, CONTROL_RESERVE, tr.aircraft.flown_travel)
    assert (member & kept)[:-1].all()
    assert not (member[-1] and kept[-1])


def test_a_damage_scenario_plans_its_case_and_an_uncovered_one_is_refused_naming_what_is():
    from planner.plan import load_estimator
    from planner.scenario import Scenario, ScenarioError
    from tests.test_planner import MINI

    sc = Scenario.from_dict({**MINI, "failure": {"kind": "damage", "case": 2}})
    assert sc.failure_label == "damage:2" and sc.failure().zero_gain == ("RUDU", "RUDL")
    assert load_estimator(sc).is_table
    assert Scenario.load("scenarios/damage.toml").failure_label == "damage:1"
    for failure, why in (({"kind": "damage", "degree_deg": 2.0}, "takes case = K"),
                         ({"kind": "damage", "case": 7}, "unknown damage case 7; cases are 1..6"),
                         ({"kind": "damage", "case": 2, "estimate_error_deg": 1.0}, "a damage case is planned as"),
                         ({"kind": "rudder", "case": 2}, "a rudder jam takes degree_deg")):
        with pytest.raises(ScenarioError, match=why):
            Scenario.from_dict({**MINI, "failure": failure})
    plain = Scenario.from_dict({**MINI, "failure": {"kind": "damage", "case": 2}, "planner": {"control_reserve": 0.0}})
    with pytest.raises(EstimatorError, match=r"no shipped estimator covers damage failures.*shipped: .*damage cases at control reserve 0.15 \(damage-reserved\)"):
        load_estimator(plain)


def test_the_database_config_takes_damage_cases():
    from pipelines.config import ConfigError, DatabaseConfig

    grid = {"h_m": [1000], "gamma_deg": [0], "psidot_degps": [-1, 1], "V_mps": [40, 60]}
    cfg = DatabaseConfig.from_dict({"failure": {"kind": "damage", "cases": [2, 1]}, "grid": grid})
    assert cfg.failures == ("none", "damage:1", "damage:2")
    for failure, why in (({"kind": "damage", "degrees_deg": [1, 2]}, "takes cases"),
                         ({"kind": "damage", "cases": [1.5]}, "whole case numbers"),
                         ({"kind": "damage", "cases": [1, 1]}, "each case once"),
                         ({"kind": "damage", "cases": [7]}, "unknown damage case 7"),
                         ({"kind": "rudder", "cases": [1]}, "is for kind")):
        with pytest.raises(ConfigError, match=why):
            DatabaseConfig.from_dict({"failure": failure, "grid": grid})


def test_promote_ships_a_slice_table(tmp_path):
    import shutil

    from envelope import promote

    root = tmp_path / "estimator_data"
    shutil.copytree(shipped_path(0.0), root / "damage-reserved")        # a network directory of that name
    assert promote.main([str(shipped_path(CONTROL_RESERVE, "damage")), "--as", "damage-reserved",
                         "--root", str(root)]) == 0
    assert Estimator.load(root / "damage-reserved").is_table
    assert sorted(p.name for p in (root / "damage-reserved").iterdir()) == ["meta.json", "slices.npz"]


def test_the_table_command_replaces_its_own_output_and_nothing_else(smoke_db, tmp_path, capsys):
    """``python -m envelope.slices`` writes a table of a real database (the smoke one, rudder jams
    0, 10, 20 deg, 10 held out) and may write it again over its own output; a directory holding
    anything else is refused and left as it was."""
    out = tmp_path / "table"
    args = ["--mfe-db", str(smoke_db), "--hold-out", "10", "--out", str(out)]
    assert slices.main(args) == 0 and slices.main(args) == 0                   # again: replaced
    est = Estimator.load(out)
    assert est.is_table and est.meta["held_out_degrees_deg"] == [10.0] and est.meta["train_degrees_deg"] == [0.0, 20.0]
    assert "held out ([10.0])" in capsys.readouterr().out
    users = tmp_path / "mine"
    users.mkdir()
    (users / "notes.txt").write_text("the user's")
    assert slices.main(["--mfe-db", str(smoke_db), "--out", str(users)]) == 1
    assert "nothing there is deleted" in capsys.readouterr().err and (users / "notes.txt").read_text() == "the user's"
    (users / "notes.txt").unlink()                     # the test's own file
    (users / "meta.json").write_text("{}")             # a lone meta.json: not an estimator, kept too
    assert slices.main(["--mfe-db", str(smoke_db), "--out", str(users)]) == 1
    assert (users / "meta.json").read_text() == "{}"
