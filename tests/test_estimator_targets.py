"""The shipped estimators against the issue's targets on their databases (``slow``: they need
``data/mfe.h5``, ``data/mfe-aileron.h5``, ``data/mfe-aileron-left.h5`` (and its midpoints),
``data/mfe-elevator.h5``, ``data/mfe-elevator-left.h5`` (each with its midpoints; the elevator's quarters too) and
``data/mfe-damage.h5`` from ``make database``; run by
``make bench``). The ailerons', the elevator's and the damage cases' estimators are slice tables
(:mod:`envelope.slices`); the damage cases' held-out set is slices, not degrees; a table measured on a
held-out database (``--held-out-db``) is measured on it here."""
from __future__ import annotations

from pathlib import Path

import pytest

from envelope import store
from envelope.estimator import Estimator, shipped_path
from envelope.evaluate import evaluate

DATA = Path(__file__).resolve().parents[1] / "data"
DB = {"rudder": DATA / "mfe.h5", "aileron": DATA / "mfe-aileron.h5", "aileron-left": DATA / "mfe-aileron-left.h5",
      "damage": DATA / "mfe-damage.h5", "elevator": DATA / "mfe-elevator.h5",
      "elevator-left": DATA / "mfe-elevator-left.h5"}
HELD_OUT_DB = {"aileron-left": DATA / "mfe-aileron-left-midpoints.h5", "elevator": DATA / "mfe-elevator-quarters.h5",
               "elevator-left": DATA / "mfe-elevator-left-midpoints.h5"}
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[("rudder", "plain", 0.0), ("rudder", "reserved", 0.15),
                                        ("aileron", "reserved", 0.15), ("aileron-left", "reserved", 0.15),
                                        ("damage", "reserved", 0.15), ("elevator", "reserved", 0.15),
                                        ("elevator-left", "reserved", 0.15)],
                ids=["rudder-plain", "rudder-reserved", "aileron-reserved", "aileron-left-reserved", "damage-reserved",
                     "elevator-reserved", "elevator-left-reserved"])
def shipped(request):
    """Each shipped estimator with the boundaries it is measured on: of the envelope it learned, in its
    held-out database where it has one."""
    kind, envelope, reserve = request.param
    est = Estimator.load(shipped_path(reserve, kind))
    path = HELD_OUT_DB[kind] if "held_out_db_sha256" in est.meta else DB[kind]
    if not path.is_file():
        pytest.skip(f"{path} is absent: run `make database`")
    b = store.read_boundaries(path, envelope)
    if b.sha256 not in (est.meta["db_sha256"], est.meta.get("held_out_db_sha256")):
        pytest.skip(f"{path} is not the database the shipped estimator was trained or measured on")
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
