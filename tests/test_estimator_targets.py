"""The shipped estimator against the issue's targets on the default database (``slow``: it needs
``data/mfe.h5`` from ``make database``, 12 minutes, 885 MB; run by ``make bench``)."""
from __future__ import annotations

from pathlib import Path

import pytest

from envelope import store
from envelope.estimator import Estimator, shipped_path
from envelope.evaluate import evaluate

DB = Path(__file__).resolve().parents[1] / "data" / "mfe.h5"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[("plain", 0.0), ("reserved", 0.15)], ids=["plain", "reserved"])
def shipped(request):
    """Each shipped estimator with the boundaries of the envelope it learned."""
    if not DB.is_file():
        pytest.skip(f"{DB} is absent: run `make database`")
    envelope, reserve = request.param
    b = store.read_boundaries(DB, envelope)
    est = Estimator.load(shipped_path(reserve))
    if est.meta["db_sha256"] != b.sha256:
        pytest.skip("data/mfe.h5 is not the database the shipped estimator was trained on")
    return est, b


def test_held_out_targets(shipped):
    est, b = shipped
    held = est.meta["held_out_degrees_deg"]
    assert len(held) >= 5 and not set(held) & set(est.meta["train_degrees_deg"])
    r = evaluate(est, b, held)
    assert r["median_iou"] >= 0.97
    assert r["false_safe_area"] <= 0.02
    assert r["false_safe_area_conservative"] <= 0.005


def test_trained_within_ten_minutes(shipped):
    est, _ = shipped
    assert est.meta["training_time_s"] <= 600.0       # calibration included, as recorded by envelope.train
