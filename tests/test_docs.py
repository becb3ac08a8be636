"""The documentation site builds with ``mkdocs build --strict`` (issue 14 item 7): every page in
the nav exists, every internal link resolves, and the API pages generated from the docstrings
raise no warning. Negative control: a page with a broken link fails the same build."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "--site-dir",
                           str(site)], capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)


def test_the_documentation_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    p = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert p.returncode == 0, p.stderr[-3000:]
    for page in ("index.html", "tutorial/index.html", "model/index.html", "api/envelope-trim/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    api = (tmp_path / "site" / "api" / "models-aircraft" / "index.html").read_text()
    assert "ControlLayout" in api and "failure_catalogue" in api          # generated from the docstrings


def test_negative_control_a_broken_link_fails_the_build(tmp_path):
    pytest.importorskip("mkdocs")
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Home\n\nSee [the missing page](missing.md).\n")
    cfg = tmp_path / "mkdocs.yml"
    cfg.write_text(f"site_name: t\ndocs_dir: {docs}\nstrict: true\nnav:\n  - Home: index.md\n")
    p = _build(cfg, tmp_path / "site")
    assert p.returncode != 0 and "missing.md" in p.stderr
