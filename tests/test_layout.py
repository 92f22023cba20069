"""The layout rules later work must keep: small modules, ctypes only in the FMI layer, one-way dependencies."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 600
GENERATED = {"components/body_equations.py"}  # written by components/derivation/derive_body.py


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
        if n > MAX_LINES:
            over[rel] = n
    assert not over, f"modules over {MAX_LINES} lines (split them): {over}"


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
