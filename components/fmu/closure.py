"""The files an FMU carries: the import closure of its model module inside ``components``, and the data.

Read statically: every ``import components...`` / ``from components... import`` / relative import
anywhere in a module, a function's lazy import too (it might run), with the packages' ``__init__`` files
on the way. Editing a module outside an FMU's closure leaves that FMU current (its source hash is over the
closure only).
"""

from __future__ import annotations

import re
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


_IMPORT = re.compile(r"^[ \t]*import[ \t]+([\w. \t,]+)", re.M)
_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)", re.M)


def _imports(path: Path, name: str) -> list[str]:
    """Modules of the package that ``path`` (module ``name``) imports, as dotted names (candidates: a
    ``from a import b`` also names ``a.b``, which may be a submodule).

    Read with regular expressions, not ``ast``: parsing every module of every FMU's closure took two
    seconds of each ``traverse run``'s start-up. An import-like line inside a string only makes the FMU
    carry one more file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    text = path.read_text(encoding="utf-8")
    found = [m.strip() for group in _IMPORT.findall(text) for m in group.split(",")]
    found = [m.split(" as ")[0].strip() for m in found]
    for dots, module, names in _FROM.findall(text):
        if dots:
            base = package.split(".")
            base = base[: len(base) - (len(dots) - 1)]
            mod = ".".join(base + ([module] if module else []))
        else:
            mod = module
        found.append(mod)
        for item in names.strip("()").replace("\n", " ").split(","):
            item = item.split("#")[0].split(" as ")[0].strip()
            if item and item != "*":
                found.append(f"{mod}.{item}")
    return [m for m in found if m.split(".")[0] == PACKAGE]


class Scan:
    """What one look at the sources found, for closures taken one after another (the FMUs' closures share
    most of their files): each module's file and each file's imports. Kept by the caller for one check
    only: a file edited after it was scanned is not seen."""

    def __init__(self) -> None:
        self.imports: dict[Path, list[str]] = {}
        self.files: dict[tuple[str, Path], Path | None] = {}

    def module_file(self, name: str, root: Path) -> Path | None:
        key = (name, root)
        if key not in self.files:
            self.files[key] = module_file(name, root)
        return self.files[key]


def import_closure(modules: Iterable[str], root: Path = COMPONENTS_DIR, scan: Scan | None = None) -> list[Path]:
    """Every source file of ``components`` (at ``root``) that importing ``modules`` may load, sorted by
    relative path; ``scan``: what earlier closures of the same check found."""
    scan = Scan() if scan is None else scan
    todo = list(modules)
    seen: set[str] = set()
    files: set[Path] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = scan.module_file(name, root)
        if path is None:
            continue
        files.add(path)
        parts = name.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts))]  # the packages on the way
        if path not in scan.imports:
            scan.imports[path] = _imports(path, name)
        todo += scan.imports[path]
    return sorted(files, key=Path.as_posix)  # all under root: the order of their relative paths


def data_files(root: Path = COMPONENTS_DIR) -> list[Path]:
    """The package's data (the parameter file): read at run time by ``components.parameters``."""
    return sorted(root.glob("*.toml"))


def payload(modules: Iterable[str], root: Path = COMPONENTS_DIR, scan: Scan | None = None) -> list[Path]:
    """What an FMU whose script imports ``modules`` carries of ``components`` (at ``root``)."""
    return import_closure(modules, root, scan) + data_files(root)
