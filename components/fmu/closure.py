"""The files an FMU carries: the import closure of its model module inside ``components``, and the data.

Read statically (``ast``): every ``import components...`` / ``from components... import`` / relative import
anywhere in a module, a function's lazy import too (it might run), with the packages' ``__init__`` files
on the way. Editing a module outside an FMU's closure leaves that FMU current (its source hash is over the
closure only).
"""
from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

COMPONENTS_DIR = Path(__file__).resolve().parents[1]
PACKAGE = "components"


def module_file(name: str, root: Path = COMPONENTS_DIR) -> Path | None:
    """The source of ``components.x.y`` (module or package) under ``root``, or None outside the package."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _imports(path: Path, name: str) -> list[str]:
    """Modules of the package that ``path`` (module ``name``) imports, as dotted names (candidates: a
    ``from a import b`` also names ``a.b``, which may be a submodule)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.append(mod)
            found += [f"{mod}.{a.name}" for a in node.names]
    return [m for m in found if m.split(".")[0] == PACKAGE]


def import_closure(modules: Iterable[str], root: Path = COMPONENTS_DIR) -> list[Path]:
    """Every source file of ``components`` (at ``root``) that importing ``modules`` may load, sorted by
    relative path."""
    todo = list(modules)
    seen: set[str] = set()
    files: set[Path] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = module_file(name, root)
        if path is None:
            continue
        files.add(path)
        parts = name.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts))]  # the packages on the way
        todo += _imports(path, name)
    return sorted(files, key=lambda p: p.relative_to(root).as_posix())


def data_files(root: Path = COMPONENTS_DIR) -> list[Path]:
    """The package's data (the parameter file): read at run time by ``components.parameters``."""
    return sorted(root.glob("*.toml"))


def payload(modules: Iterable[str], root: Path = COMPONENTS_DIR) -> list[Path]:
    """What an FMU whose script imports ``modules`` carries of ``components`` (at ``root``)."""
    return import_closure(modules, root) + data_files(root)
