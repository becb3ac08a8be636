"""The shipped estimators against the issue's targets on their databases (``slow``: they need
``data/mfe.h5``, ``data/mfe-aileron.h5`` and ``data/mfe-damage.h5`` from ``make database``, 16, 11
and 3 minutes, 1.0, 0.43 and 0.18 GB; run by ``make bench``). The aileron's and the damage cases'
are slice tables (:mod:`envelope.slices`); the damage cases' held-out set is slices, not degrees."""
from __future__ import annotations

from pathlib import Path

import pytest

from envelope import store
from envelope.estimator import Estimator, shipped_path
from envelope.evaluate import evaluate

DATA = Path(__file__).resolve().parents[1] / "data"
DB = {"rudder": DATA / "mfe.h5", "aileron": DATA / "mfe-aileron.h5", "damage": DATA / "mfe-damage.h5"}
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[("rudder", "plain", 0.0), ("rudder", "reserved", 0.15),
                                        ("aileron", "reserved", 0.15), ("damage", "reserved", 0.15)],
                ids=["rudder-plain", "rudder-reserved", "aileron-reserved", "damage-reserved"])
def shipped(request):
    """Each shipped estimator with the boundaries of the envelope it learned."""
    kind, envelope, reserve = request.param
    if not DB[kind].is_file():
        pytest.skip(f"{DB[kind]} is absent: run `make database`")
    b = store.read_boundaries(DB[kind], envelope)
    est = Estimator.load(shipped_path(reserve, kind))
    if est.meta["db_sha256"] != b.sha256:
        pytest.skip("data/mfe.h5 is not the database the shipped estimator was trained on")
    return est, b


def test_held_out_targets(shipped):
    est, b = shipped
    if est.kind == "damage":
        from envelope.slices import held_out_metrics

        r = held_out_metrics(b, est.margin if est.margin else est.meta["conservative_margin"])
        assert r["median_iou"] >= 0.97 and r["false_safe_area"] <= 0.02
        assert r["false_safe_area_conservative"] <= 0.005
        return
    held = est.meta["held_out_degrees_deg"]
    assert len(held) >= 4 and not set(held) & set(est.meta["train_degrees_deg"])
    r = evaluate(est, b, held)
    assert r["median_iou"] >= 0.97
    assert r["false_safe_area"] <= 0.02
    assert r["false_safe_area_conservative"] <= 0.005


def test_trained_within_ten_minutes(shipped):
    est, _ = shipped
    seconds = est.meta["build_time_s"] if est.is_table else est.meta["training_time_s"]
    assert seconds <= 600.0       # calibration included, as recorded by envelope.train (a table: envelope.slices)
