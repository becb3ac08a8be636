"""``make setup``'s fetch of NASA's file, offline: a local HTTP server serves a good and a
corrupted copy; only the good one may land in place."""
from __future__ import annotations

import functools
import http.server
import threading

import pytest

from models.gtm import aerodb, fetch


@pytest.fixture()
def server(tmp_path):
    src = aerodb.locate() if _has_db() else None
    if src is None:
        pytest.skip("NASA aero database unavailable to serve")
    root = tmp_path / "srv"
    root.mkdir()
    good = src.read_bytes()
    (root / "good.mat").write_bytes(good)
    bad = bytearray(good)
    bad[1000] ^= 0x01
    (root / "bad.mat").write_bytes(bytes(bad))
    (root / "short.mat").write_bytes(good[: len(good) // 2])
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()


def _has_db():
    try:
        aerodb.locate()
        return True
    except aerodb.AeroDatabaseError:
        return False


def test_fetch_good_copy(server, tmp_path):
    out = tmp_path / "data" / aerodb.FILENAME
    assert fetch.main(["--url", f"{server}/good.mat", "--out", str(out)]) == 0
    assert aerodb.sha256_of(out) == aerodb.SHA256
    assert not list(out.parent.glob(".fetch-*"))


@pytest.mark.parametrize("name", ["bad.mat", "short.mat", "missing.mat"])
def test_fetch_rejects_corrupt_or_missing(server, tmp_path, capsys, name):
    out = tmp_path / "data" / aerodb.FILENAME
    assert fetch.main(["--url", f"{server}/{name}", "--out", str(out)]) != 0
    assert not out.exists(), "a rejected download must not be left where the model would load it"
    assert not list(out.parent.glob(".fetch-*"))
    err = capsys.readouterr().err
    assert aerodb.SHA256 in err and "GTM_AERO_DB" in err


def test_check_mode(tmp_path):
    assert fetch.main(["--check", str(tmp_path / "absent.mat")]) != 0
