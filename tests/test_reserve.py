"""The control-authority reserve (issue 11 item 5): each trim's travel left per control in the
database, the reserved envelope and its boundaries, and the estimator that learned it."""
from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from envelope import reserve, store
from models.gtm.limits import FLOWN_TRAVEL
from models.limits import CONTROL_RESERVE

from models.units import DEG
RUDDER_JAM = ("elevator", "aileron")           # working groups with the rudder jammed


def test_travel_left_is_the_fraction_to_the_nearer_flown_stop():
    G = np.array([[-2 * DEG, -18.9 * DEG, 10 * DEG, 0.5],      # the documented 20-deg case (docs/main-job.md): 1.1 deg of aileron left
                  [15 * DEG, 0.0, 0.0, 0.9]])
    left = reserve.travel_left(G, RUDDER_JAM, FLOWN_TRAVEL)
    assert left[0, 1] == pytest.approx(1.1 / 40)
    assert left[0, 0] == pytest.approx(22 / 50)                # elevator -30 .. +20 deg (SPEC §12): +20 is nearer
    assert left[1, 0] == pytest.approx(5 / 50) and left[1, 3] == pytest.approx(0.1)
    assert np.isnan(left[:, 2]).all()                          # the jammed rudder keeps no reserve
    assert FLOWN_TRAVEL["elevator"][1] == pytest.approx(20 * DEG) and CONTROL_RESERVE == 0.15


def test_keeps_reserve_and_its_negative_controls():
    ok = np.array([[0.0, 10 * DEG, 25 * DEG, 0.5]])            # rudder near its stop, but jammed: ignored
    assert reserve.keeps_reserve(ok, RUDDER_JAM, 0.15, FLOWN_TRAVEL).all()
    assert not reserve.keeps_reserve(ok, ("elevator", "aileron", "rudder"), 0.15, FLOWN_TRAVEL).any()   # free rudder: counted
    one_percent = np.array([[0.0, 19.6 * DEG, 0.0, 0.5]])      # 1 % of the aileron's travel left
    assert not reserve.keeps_reserve(one_percent, RUDDER_JAM, 0.15, FLOWN_TRAVEL).any()
    assert reserve.keeps_reserve(one_percent, RUDDER_JAM, 0.0, FLOWN_TRAVEL).all()
    assert not reserve.keeps_reserve(np.array([[0.0, 0.0, 0.0, 0.05]]), RUDDER_JAM, 0.15, FLOWN_TRAVEL).any()   # idle, 5 %
    assert not reserve.keeps_reserve(np.full((1, 4), np.nan), RUDDER_JAM, 0.0, FLOWN_TRAVEL).any()       # not converged


def test_database_holds_the_reserve_and_the_reserved_envelope(smoke_db):
    with h5py.File(smoke_db, "r") as f:
        mfe, res = f["in_mfe"][()] == 1, f["in_reserved_mfe"][()] == 1
        left = np.stack([f[n][()] for n in store.TRAVEL_VARS], axis=-1)
        assert float(f.attrs["control_reserve"]) == CONTROL_RESERVE
        assert all(f[n].attrs["units"] == "1" for n in store.TRAVEL_VARS)
        labels = [x.decode() for x in f["failure_label"][()]]
    assert np.all(mfe[res])                                    # the reserved MFE is part of the MFE
    assert np.all(np.nan_to_num(left[res], nan=1.0) >= CONTROL_RESERVE - 1e-12)
    assert np.isnan(left[labels.index("rudder-jam:10")][..., 2]).all()      # jammed rudder: no reserve
    assert res.sum() < mfe.sum()                               # it is smaller
    # the 20 deg jam needs more than 14 deg of aileron everywhere: no manoeuvre keeps the reserve
    assert mfe[labels.index("rudder-jam:20")].any() and not res[labels.index("rudder-jam:20")].any()
    plain, reserved = store.read_boundaries(smoke_db), store.read_boundaries(smoke_db, "reserved")
    i = plain.index("rudder-jam:10")
    assert reserved.control_reserve == CONTROL_RESERVE and reserved.envelope == "reserved"
    assert np.nansum(reserved.area[i]) < np.nansum(plain.area[i])


def test_check_catches_a_reserved_membership_that_ignores_the_reserve(smoke_db, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(smoke_db, bad)
    with h5py.File(bad, "r+") as f:
        f["in_reserved_mfe"][...] = f["in_mfe"][()]            # as if no reserve were asked
        f.attrs["content_sha256"] = store.content_digest(f)
    assert any("in_reserved_mfe disagrees" in p for p in store.check(bad))
    assert store.check(smoke_db) == []                         # control


def test_a_trim_with_one_percent_aileron_left_is_outside_the_reserved_envelope(trimmer):
    """Trims of a 15 deg jam across the turn rates at 3000 m: the one with the least aileron left
    (a few percent) is inside the shipped plain envelope and outside the reserved one."""
    from envelope.estimator import Estimator, shipped_path

    tr = trimmer("rudder-jam:15")
    V, P = np.meshgrid(np.arange(40.0, 90.0, 2.0), np.arange(-14.0, 6.0, 0.25) * DEG)
    b = tr.trim_points(np.full(V.size, 3000.0), V.ravel(), np.full(V.size, -2 * DEG), P.ravel())
    left = reserve.travel_left(b.g, tr.structure.free_groups, FLOWN_TRAVEL)[:, 1]
    plain, reserved = Estimator.load(shipped_path(0.0)), Estimator.load(shipped_path(CONTROL_RESERVE))
    inside = plain.envelope(15.0).contains(3000.0, b.V, -2 * DEG, b.psidot) & (b.status == 0)
    assert inside.any()
    i = np.flatnonzero(inside)[np.argmin(left[inside])]
    assert left[i] < 0.05
    assert not reserved.envelope(15.0).contains(3000.0, b.V[i], -2 * DEG, b.psidot[i])
    L = reserve.travel_left(b.g, tr.structure.free_groups, FLOWN_TRAVEL)
    every = np.min(np.where(np.isnan(L), np.inf, L), axis=1)     # the jammed rudder's NaN left out
    j = np.flatnonzero(inside)[np.argmax(every[inside])]         # control: the one with most reserve on every
    assert every[j] > 0.2                                        # control is inside
    assert reserved.envelope(15.0).contains(3000.0, b.V[j], -2 * DEG, b.psidot[j])


def test_shipped_estimators_and_the_scenario_key(tmp_path):
    from envelope.estimator import Estimator, EstimatorError, shipped_path

    assert Estimator.load(shipped_path(0.0)).control_reserve == 0.0
    assert Estimator.load(shipped_path(CONTROL_RESERVE)).control_reserve == CONTROL_RESERVE
    with pytest.raises(EstimatorError, match=r"shipped: .*rudder jams at control reserve 0 \(plain\), rudder jams "
                                              r"at control reserve 0.15 \(reserved\)"):
        shipped_path(0.1)
    with pytest.raises(EstimatorError, match="no shipped estimator covers aileron failures of the f16"):
        shipped_path(CONTROL_RESERVE, "aileron", aircraft="f16")
    with pytest.raises(EstimatorError, match="control reserve of 0, the scenario asks 0.15"):
        Estimator.load(shipped_path(0.0)).check_reserve(0.15)
