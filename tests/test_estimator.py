"""The neural envelope estimator: training on the smoke database, held-out metrics, save/load,
numpy = torch = CasADi, and bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envelope import store
from envelope.estimator import Estimator, EstimatorError, default_path
from envelope.evaluate import evaluate


@pytest.fixture(scope="module")
def tiny(smoke_db, tmp_path_factory):
    from envelope.train import train

    est = train(store.read_boundaries(smoke_db), hold_out=(10.0,), hidden=12, max_epochs=1500, patience=400,
                val_fraction=0.2, progress=False)
    path = tmp_path_factory.mktemp("est")
    est.save(path)
    return path


def test_held_out_degree_metrics(tiny, smoke_db):
    """Trained on 0 and 20 deg only (4 slices each), the 10 deg envelope is still found."""
    est = Estimator.load(tiny)
    assert est.meta["held_out_degrees_deg"] == [10.0] and est.meta["train_degrees_deg"] == [0.0, 20.0]
    res = evaluate(est, store.read_boundaries(smoke_db), [10.0])
    assert res["median_iou"] > 0.6
    assert res["false_safe_area"] < 0.25
    assert res["false_safe_area_conservative"] <= res["false_safe_area"] + 1e-12
    assert 0 <= res["area_given_up_conservative"] < 0.5


def test_training_degrees_are_fitted(tiny, smoke_db):
    res = evaluate(Estimator.load(tiny), store.read_boundaries(smoke_db), [0.0, 20.0])
    assert res["median_iou"] > 0.85


def test_numpy_equals_torch(tiny):
    import torch

    est = Estimator.load(tiny)
    w = est.weights
    x = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    t = [torch.tensor(a) for a in (w.W1, w.b1, w.W2, w.b2, w.W3, w.b3)]
    tx = torch.tensor(x, dtype=torch.float32)
    a = torch.tanh(torch.einsum("mi,nih->nmh", tx, t[0]) + t[1][:, None])
    a = torch.tanh(torch.einsum("nmh,nhk->nmk", a, t[2]) + t[3][:, None])
    ref = (torch.einsum("nmh,nho->nmo", a, t[4]) + t[5][:, None]).numpy()
    np.testing.assert_allclose(w.forward(x), ref, atol=1e-6)


def test_save_load_round_trip(tiny, tmp_path):
    est = Estimator.load(tiny)
    est.save(tmp_path / "copy")
    again = Estimator.load(tmp_path / "copy")
    V1, P1, ok1 = est.boundary(1000.0, -0.05, 5.0)
    V2, P2, ok2 = again.boundary(1000.0, -0.05, 5.0)
    np.testing.assert_array_equal(V1, V2)
    np.testing.assert_array_equal(P1, P2)
    assert again.meta == est.meta


def test_casadi_equals_numpy(tiny):
    est = Estimator.load(tiny)
    f = est.casadi()
    rng = np.random.default_rng(1)
    for h, g, d in zip(rng.uniform(0, 3048, 5), rng.uniform(-0.09, 0, 5), rng.uniform(0, 20, 5)):
        V, P, _ = est.boundary(h, g, d)
        Vc, Pc, _ = f(h, g, d)
        np.testing.assert_allclose(np.array(Vc).ravel(), V[0], atol=1e-9)
        np.testing.assert_allclose(np.array(Pc).ravel(), P[0], atol=1e-9)
    with pytest.raises(EstimatorError, match="eroded"):     # an erosion has no smooth closed form
        est.conservative(0.05).casadi()


def _normal_shift(u, w, margin):
    """The former conservative boundary (control): each vertex moved inward along its normal."""
    tu, tw = np.roll(u, -1, 1) - np.roll(u, 1, 1), np.roll(w, -1, 1) - np.roll(w, 1, 1)
    nrm = np.hypot(tu, tw) + 1e-12
    return u - margin * tw / nrm, w + margin * tu / nrm


def _polygons(u, w):
    import shapely

    return shapely.polygons(np.stack([u, w], axis=-1))


def test_erosion_against_closed_forms():
    """A circle of radius 1 eroded by 0.1 is the circle of radius 0.9; the unit square, the square
    [0.1, 0.9]^2; a slice thinner than twice the margin vanishes (to its vertices' mean); the
    output runs counter-clockwise; a clockwise (inside-out) polygon is not an envelope."""
    from envelope.estimator import erode

    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    u, w, ok = erode(np.outer([1.0, 0.05], np.cos(th)), np.outer([1.0, 0.05], np.sin(th)), 0.1)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(np.hypot(u[0], w[0]), 0.9, atol=2e-3)   # the 64-gon's chords
    np.testing.assert_allclose([u[1], w[1]], 0.0, atol=1e-12)
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    t = np.linspace(0, 4, 40, endpoint=False)
    i = t.astype(int)
    p = sq[i] + (sq[(i + 1) % 4] - sq[i]) * (t - i)[:, None]
    u, w, ok = erode(p[None, :, 0], p[None, :, 1], 0.1)
    assert ok[0] and (u.min(), u.max(), w.min(), w.max()) == pytest.approx((0.1, 0.9, 0.1, 0.9), abs=0.001)
    assert 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum() > 0
    assert not erode(p[None, ::-1, 0], p[None, ::-1, 1], 0.1)[2][0]


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 0.15), st.floats(0.0, 0.3))
def test_an_eroded_polygon_is_simple_inside_and_keeps_its_distance(seed, margin, noise):
    """Any star-shaped noisy polygon (networks' boundaries are: tests/test_boundary.py): its erosion
    is a simple polygon whose vertices lie inside it, at least the margin (to 1 %) from its boundary.
    Negative control: the former shift along the vertex normals crosses itself on noisy vertices."""
    import shapely

    from envelope.estimator import erode

    rng = np.random.default_rng(seed)
    th = np.sort(rng.uniform(0, 2 * np.pi, 48))
    r = 0.5 * (1 + noise * rng.uniform(-1, 1, th.size))
    u, w = (r * np.cos(th))[None], (0.3 * r * np.sin(th))[None]
    eu, ew, ok = erode(u, w, margin)
    if not ok[0]:
        return
    raw, out = _polygons(u, w)[0], _polygons(eu, ew)[0]
    assert shapely.is_valid(out)
    vertices = shapely.points(eu[0], ew[0])       # on the eroded ring; the edges between them are chords
    assert shapely.covers(raw, vertices).all()
    assert shapely.distance(vertices, raw.exterior).min() >= 0.99 * margin     # GEOS: to 1 %


def test_the_conservative_envelope_is_simple_where_the_normal_shift_folded():
    """The shipped estimator at a 16 deg rudder jam, moved in by its margin plus the flight margin:
    every slice eroded is a simple polygon inside the networks' own, so that the even-odd
    membership test (Envelope.contains) and the NLP's polar form see one region. Negative control:
    the former normal shift folded most of the same slices back on themselves (all 35-68 slices
    of a 16-18 deg jam had loops), and contains() counted the loops' insides in the envelope."""
    import shapely

    est = Estimator.load(Path(__file__).resolve().parents[1] / "envelope" / "estimator_data" / "reserved")
    m = est.meta["conservative_margin"] + 0.03
    raw, cons = est.envelope(16.0), est.conservative(m).envelope(16.0)
    (v0, v1), (p0, p1) = est.meta["V_range"], est.meta["psidot_range"]
    ok = cons.exists
    u, w = raw.V[ok] / (v1 - v0), raw.psidot[ok] / (p1 - p0)
    assert ok.sum() >= 30 and (ok <= raw.exists).all()
    eroded = _polygons(cons.V[ok] / (v1 - v0), cons.psidot[ok] / (p1 - p0))
    assert shapely.is_valid(eroded).all()
    assert shapely.covers(shapely.buffer(_polygons(u, w), 1e-9), eroded).all()
    assert shapely.is_valid(_polygons(*_normal_shift(u, w, m))).mean() < 0.5


def test_envelope_contains(tiny):
    est = Estimator.load(tiny)
    env = est.envelope(10.0)
    assert env.V.shape == (len(est.meta["h"]), len(est.meta["gamma"]), est.K)
    ih, ig = 0, 1
    c = (env.V[ih, ig].mean(), env.psidot[ih, ig].mean())
    inside = env.contains(env.h[ih], c[0], env.gamma[ig], c[1])
    far = env.contains(env.h[ih], 500.0, env.gamma[ig], 0.0)
    assert inside and not far
    grid = env.contains(np.full((3, 4), env.h[ih]), np.full((3, 4), c[0]), env.gamma[ig], c[1])
    assert grid.shape == (3, 4) and grid.all()
    lim = env.limits()
    assert np.all(lim["V_min"][env.exists] < lim["V_max"][env.exists])


def test_bad_input(tiny):
    est = Estimator.load(tiny)
    with pytest.raises(EstimatorError, match="outside the trained range"):
        est.envelope(25.0)
    est.envelope(25.0, allow_extrapolation=True)
    with pytest.raises(EstimatorError, match="NaN"):
        est.envelope(float("nan"))
    with pytest.raises(EstimatorError, match="NaN"):
        est.envelope(5.0).contains(0.0, float("nan"), 0.0, 0.0)
    with pytest.raises(EstimatorError, match="make estimator"):
        Estimator.load(tiny.parent / "nowhere")


@pytest.mark.parametrize("margin", [-0.01, float("nan"), float("inf"), "0.03"])
def test_a_negative_or_non_finite_erosion_is_refused(margin):
    """A negative margin would grow every slice past the networks' boundary (a silent false-safe);
    NaN or infinity erodes nothing the caller meant. Controls: 0 and a positive margin are taken."""
    est = Estimator.load()
    with pytest.raises(EstimatorError, match="is not a finite number >= 0"):
        est.conservative(margin)
    assert est.conservative(0.0).margin == 0.0 and est.conservative(0.03).margin == 0.03


def test_shipped_default_estimator():
    path = default_path()
    if not (path / "weights.npz").is_file():
        pytest.skip("no shipped estimator in this checkout")
    est = Estimator.load()
    env = est.envelope(12.5)
    assert env.exists.any() and est.meta["held_out_degrees_deg"]
    assert (path / "weights.npz").stat().st_size < 1_000_000


def test_promote_swaps_in_a_checked_estimator_and_refuses_a_broken_one(tmp_path, capsys):
    """make estimator trains into data/estimators/; envelope.promote is the explicit step that
    ships one: a good directory replaces the shipped one of its name; a broken one (weights that
    do not match the metadata) is refused and the shipped one is left as it was."""
    import json
    import shutil

    from envelope import promote
    from envelope.estimator import Estimator, shipped_path

    src = shipped_path(0.0)
    root = tmp_path / "estimator_data"
    shutil.copytree(src, root / "plain")
    before = (root / "plain" / "meta.json").read_text()
    trained = tmp_path / "trained"
    shutil.copytree(shipped_path(0.15), trained)
    broken = tmp_path / "broken"
    shutil.copytree(trained, broken)
    meta = json.loads((broken / "meta.json").read_text())
    meta["K"] = int(meta["K"]) + 1
    (broken / "meta.json").write_text(json.dumps(meta))
    assert promote.main([str(broken), "--as", "plain", "--root", str(root)]) == 1
    assert "nothing shipped was changed" in capsys.readouterr().err
    assert (root / "plain" / "meta.json").read_text() == before                 # untouched
    assert promote.main([str(tmp_path / "absent"), "--as", "plain", "--root", str(root)]) == 1
    users = root / "mine"                                 # not an estimator directory: never replaced
    users.mkdir()
    (users / "notes.txt").write_text("the user's")
    assert promote.main([str(trained), "--as", "mine", "--root", str(root)]) == 1
    assert "nothing there is deleted" in capsys.readouterr().err and (users / "notes.txt").read_text() == "the user's"
    users.joinpath("notes.txt").unlink()
    users.rmdir()
    assert promote.main([str(trained), "--as", "plain", "--root", str(root)]) == 0      # control: a good one
    assert Estimator.load(root / "plain").control_reserve == pytest.approx(0.15)
    assert sorted(p.name for p in root.iterdir()) == ["plain"]                  # no temporary left behind


def test_a_slice_erodes_the_same_in_any_batch():
    """Each slice's eroded points depend on that slice alone, to the bit: the hold erodes one
    altitude's slices and the planner all of them. Negative control (seen failing): resampled on an
    axis shared by the batch, as first written, the points moved by 1e-12 with the batch, and a hold
    chosen from one altitude differed in its 10th digit, which changed paper.toml's flight (+16 m
    against +33 m)."""
    from envelope.estimator import erode

    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    rng = np.random.default_rng(3)
    r = 1 + 0.05 * rng.standard_normal((40, 64))
    scale = np.linspace(0.2, 30.0, 40)[:, None]              # rings of very different lengths
    u, w = scale * r * np.cos(th), scale * r * np.sin(th)
    U, W, ok = erode(u, w, 0.05)
    for i in (0, 17, 39):
        ui, wi, oki = erode(u[i:i + 1], w[i:i + 1], 0.05)
        assert oki[0] == ok[i]
        assert np.array_equal(ui[0], U[i]) and np.array_equal(wi[0], W[i])


def test_a_slice_the_area_calls_empty_is_not_eroded():
    """Estimator.boundary erodes only the slices its area network says exist (at a 17.5 deg rudder jam
    two thirds of the rest are tangles of dozens of loops, 50-80 ms each to erode: the whole envelope
    took 1.8 s, and the first command waited for the start altitude's): every existing slice is the
    same to the bit as when all are eroded, and an empty one comes back as its vertices' mean.
    Negative control: eroding every slice keeps some of the empty ones as polygons."""
    from envelope.estimator import erode

    est = Estimator.load(Path(__file__).resolve().parents[1] / "envelope" / "estimator_data" / "reserved")
    cons, raw = est.conservative(), Estimator(est.weights, est.meta, 0.0)
    (v0, v1), (p0, p1) = est.meta["V_range"], est.meta["psidot_range"]
    H, G = (a.ravel() for a in np.meshgrid(est.meta["h"], est.meta["gamma"], indexing="ij"))
    V, P, ok = cons.boundary(H, G, np.full(H.size, 17.5), allow_extrapolation=True)
    rV, rP, area = raw.boundary(H, G, np.full(H.size, 17.5), allow_extrapolation=True)
    u, w, kept = erode(rV / (v1 - v0), rP / (p1 - p0), cons.margin)          # every slice
    assert 20 <= ok.sum() and np.array_equal(ok, kept & area)
    assert np.array_equal(V[ok], u[ok] * (v1 - v0)) and np.array_equal(P[ok], w[ok] * (p1 - p0))
    np.testing.assert_allclose(V[~area], np.repeat(rV[~area].mean(axis=1, keepdims=True), rV.shape[1], 1), rtol=1e-12)
    assert (kept & ~area).sum() >= 5                                          # the control: kept when eroded
    assert not np.allclose(u[kept & ~area] * (v1 - v0), V[kept & ~area])
