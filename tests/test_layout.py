"""The layout rules later work must keep: small modules, ctypes only in the FMI layer, one-way dependencies."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 600
GENERATED = {"components/body_equations.py"}  # written by components/derivation/derive_body.py
# Modules still over the limit, each with the size it may not grow past, until it is split (issue 13).
# Remove a line when its module is split; never add one.
STILL_TO_SPLIT = {
    "components/controllers.py": 717,
    "components/derivation/derive_body.py": 606,
}


def modules():
    for package in ("components", "orchestrator"):
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path


def test_no_module_is_over_600_lines():
    over = {}
    for rel, path in modules():
        if rel in GENERATED:
            continue
        n = len(path.read_text(encoding="utf-8").splitlines())
        limit = STILL_TO_SPLIT.get(rel, MAX_LINES)
        if n > limit:
            over[rel] = (n, limit)
    assert not over, f"modules over their line limit (lines, limit): {over}"


def test_the_list_of_modules_to_split_only_shrinks():
    for rel in STILL_TO_SPLIT:
        path = ROOT / rel
        assert path.exists(), f"{rel} is gone: remove it from STILL_TO_SPLIT"
        assert len(path.read_text(encoding="utf-8").splitlines()) > MAX_LINES, \
            f"{rel} is within {MAX_LINES} lines now: remove it from STILL_TO_SPLIT"


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_only_the_fmi_layer_imports_ctypes():
    users = [rel for rel, path in modules() if rel.startswith("orchestrator/")
             and not rel.startswith("orchestrator/fmi/") and "ctypes" in imported_modules(path)]
    assert users == []


def test_the_physics_does_not_import_the_orchestrator():
    users = [rel for rel, path in modules() if rel.startswith("components/")
             and "orchestrator" in imported_modules(path)]
    assert users == []
