"""The aircraft seam (issue 14 item 1): outside ``models/gtm/`` no code imports the GTM or names
its controls; everything the trim, the sweep and the planner need comes through
:class:`models.aircraft.Aircraft`. Docstrings may name the reference aircraft; code may not.

The places still allowed are listed with their reason: each is work left on the seam, and
the list may only shrink."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("models", "envelope", "planner", "pipelines", "benchmarks")
GTM_CONTROLS = {"RUDU", "RUDL", "AILR", "AILL", "ELLOB", "ELLIB", "ELRIB", "ELROB", "THR_L", "THR_R", "FLAPLOB"}
ALLOWED = {
    "models/aircraft.py": "the registry: loads an aircraft, its failures and its data's provenance by name",
}


def gtm_uses(path: Path) -> list[str]:
    """Imports of models.gtm and GTM control names in code (string constants that are not docstrings)."""
    tree = ast.parse(path.read_text())
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and (node.module == "models.gtm"
                                                                   or node.module.startswith("models.gtm.")):
            found.append(f"line {node.lineno}: from {node.module} import ...")
        elif isinstance(node, ast.ImportFrom) and node.module == "models" and any(a.name == "gtm" for a in node.names):
            found.append(f"line {node.lineno}: from models import gtm")
        elif isinstance(node, ast.Import) and any(a.name.startswith("models.gtm") for a in node.names):
            found.append(f"line {node.lineno}: import models.gtm...")
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
              and node.value in GTM_CONTROLS):
            found.append(f"line {node.lineno}: the GTM control {node.value!r}")
    return found


def test_no_gtm_outside_its_package():
    offenders = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith("models/gtm/") or rel in ALLOWED:
                continue
            if uses := gtm_uses(path):
                offenders[rel] = uses
    assert not offenders, f"GTM specifics outside models/gtm (put them behind models.aircraft): {offenders}"


def test_the_allowed_places_still_need_it():
    """The allowlist only shrinks: an entry that no longer uses the GTM must be removed."""
    stale = [rel for rel in ALLOWED if not gtm_uses(ROOT / rel)]
    assert not stale, f"remove from ALLOWED: {stale}"


def test_negative_control_the_check_finds_an_import_and_a_control_name(tmp_path):
    src = tmp_path / "planner_like.py"
    src.write_text('"""Docstring naming RUDU is fine."""\nfrom models.gtm.aero import IDX\nSEG = "RUDU"\n')
    assert gtm_uses(src) == ["line 2: from models.gtm.aero import ...", "line 3: the GTM control 'RUDU'"]
