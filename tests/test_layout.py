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


def error_classes():
    """(module, class name) of every exception class the project defines (by its name: ...Error)."""
    for rel, path in modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.name.endswith(("Error", "Exception")):
                yield rel[:-3].replace("/", ".").removesuffix(".__init__"), node.name


def raised_names(package: str) -> set[str]:
    """The names ``package`` constructs (``SomeError(...)``) or hands on to be raised
    (``problems.raise_if_any(SomeError, ...)``)."""
    names = set()
    for rel, path in modules():
        if rel.startswith(package + "/"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call):
                    names.add(node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", ""))
                    names.update(a.id for a in node.args if isinstance(a, ast.Name))
    return names


def test_one_error_hierarchy_each_error_defined_in_the_layer_that_raises_it():
    import importlib

    from components.errors import TraverseError

    found = list(error_classes())
    assert len(found) > 10
    # the physics knows models, parameters and convoys; files, structures and FMUs are the orchestrator's
    physics = {n for m, n in found if m.startswith("components.")}
    assert not {n for n in physics if n.startswith(("Scenario", "Structure", "Sweep", "Ssp", "Fmu", "Slot"))}, physics
    raised = {p: raised_names(p) for p in ("components", "orchestrator")}
    for module, name in found:
        cls = getattr(importlib.import_module(module), name)
        assert issubclass(cls, TraverseError), f"{module}.{name} is not a TraverseError"
        layer = module.split(".")[0]
        subclassed = any(cls in getattr(importlib.import_module(m), n).__mro__[1:] for m, n in found)
        assert name in raised[layer] or subclassed or name == "TraverseError", \
            f"{module}.{name} is never raised in {layer}/: define it in the layer that raises it"
