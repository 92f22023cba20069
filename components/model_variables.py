"""The variables a component model declares, and the parameters it reads from the parameter file.

:class:`Var` is one interface variable (type, causality, unit, description, start, bounds, the inputs an
output depends on). A model's parameters are discovered by recording which keys of the nested parameter
file its ``_build_physics`` reads (:func:`used_parameters`), flattened to ``"section.key"`` names
(:func:`flatten`, :func:`unflatten`), each described by the comment beside it in the file
(:func:`parameter_descriptions`, parsed once per file).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ParameterError
from .file_cache import FileCache
from .parameters import plain_copy
from .units import PARAMETER_UNITS

VERSION = "0.1.0"


@dataclass(frozen=True)
class Var:
    """One interface variable of a component model."""

    name: str
    type: str  # "Real" | "Integer" | "Boolean" | "String"
    causality: str  # "input" | "output" | "parameter"
    unit: str | None
    description: str
    start: Any = None
    depends: tuple[str, ...] = ()  # outputs: the inputs they depend on directly
    initial_depends: tuple[str, ...] | None = None  # at initialization, if different from ``depends``
    variability: str | None = None  # None: continuous for Real, discrete otherwise; parameters tunable/fixed
    min: float | None = None
    max: float | None = None


def _real_in(name, unit, description, start=0.0, **kw):
    return Var(name, "Real", "input", unit, description, start, **kw)


def _real_out(name, unit, description, depends=(), **kw):
    return Var(name, "Real", "output", unit, description, depends=tuple(depends), **kw)


class _Recorder(dict):
    """A parameter section that records which keys a physics constructor reads."""

    def __init__(self, section: str, data: dict, used: list):
        super().__init__(data)
        self._section, self._used = section, used

    def __getitem__(self, key):
        self._used.append((self._section, key))
        return super().__getitem__(key)

    def get(self, key, default=None):
        if key in self:
            self._used.append((self._section, key))
        return super().get(key, default)


def used_parameters(build: Callable[[dict], Any], params: dict) -> list[tuple[str, str]]:
    """(section, key) pairs that ``build(params)`` reads, in first-read order (no duplicates)."""
    used: list[tuple[str, str]] = []
    rec = {s: _Recorder(s, v, used) if isinstance(v, dict) else v for s, v in params.items()}
    build(rec)
    seen: dict[tuple[str, str], None] = {}
    for k in used:
        seen.setdefault(k, None)
    return list(seen)


def flatten(params: dict, keys: list[tuple[str, str]]) -> dict[str, Any]:
    """Flat parameter values for ``keys``; list values become 1-based ``key[i]`` entries."""
    flat: dict[str, Any] = {}
    for section, key in keys:
        value = params[section][key]
        if isinstance(value, list):
            for i, v in enumerate(value, 1):
                flat[f"{section}.{key}[{i}]"] = v
        else:
            flat[f"{section}.{key}"] = value
    return flat


def unflatten(flat: dict[str, Any], base: dict) -> dict:
    """Nested parameters: ``base`` (deep-copied) with every flat value written back."""
    params = plain_copy(base)
    lists: dict[tuple[str, str], dict[int, Any]] = {}
    for name, value in flat.items():
        section, _, key = name.partition(".")
        if section not in params:
            continue  # model-specific parameters (initial.*, integrator.*, driver.*)
        if key.endswith("]"):
            key, _, idx = key[:-1].partition("[")
            lists.setdefault((section, key), {})[int(idx)] = value
        else:
            params[section][key] = value
    for (section, key), entries in lists.items():
        params[section][key] = [entries[i] for i in sorted(entries)]
    return params


def _param_var(name: str, value: Any, description: str, ranges: Mapping[str, Any]) -> Var:
    """The FMU variable of a parameter; ``ranges`` the parameter file's declared ranges
    (:func:`.parameter_ranges.parameter_ranges`, looked up once by the caller for all its parameters)."""
    base = name.split("[")[0]
    rng = ranges.get(base)
    low, high = (None, None) if rng is None else (rng.fmi_min, rng.fmi_max)
    if isinstance(value, bool):
        return Var(name, "Boolean", "parameter", None, description, value, variability="fixed")
    if isinstance(value, int) and PARAMETER_UNITS.get(base) == "1":
        return Var(name, "Integer", "parameter", None, description, value, variability="fixed", min=low, max=high)
    if isinstance(value, (int, float)):
        unit = PARAMETER_UNITS.get(base)
        if unit is None:
            raise ParameterError(f"parameter {name!r} has no unit in components/units.py PARAMETER_UNITS")
        return Var(name, "Real", "parameter", unit, description, float(value), variability="tunable", min=low, max=high)
    return Var(name, "String", "parameter", None, description, str(value), variability="fixed")


# every model instance describes its parameters: the file is parsed once per version of it
DESCRIPTIONS: FileCache[dict[str, str]] = FileCache("parameter descriptions of parameter files")


def parameter_descriptions(path=None) -> dict[str, str]:
    """``"section.key" -> comment`` from the parameter file's trailing comments (its sources and meaning);
    the cached dict itself, to be read, never changed."""
    from .parameters import DEFAULT_PARAMETER_FILE

    return DESCRIPTIONS.get(path or DEFAULT_PARAMETER_FILE, _read_descriptions)


def _read_descriptions(path: Path) -> dict[str, str]:
    from .parameter_ranges import strip_range

    text = Path(path).read_text(encoding="utf-8").splitlines()
    section, out = None, {}
    block: list[str] = []  # the last comment block of the section: explains the keys below it
    in_block = False
    for line in text:
        s = line.strip()
        if s.startswith("[") and not s.startswith("[["):
            section = s.strip("[]").strip()
            block, in_block = [], False
            continue
        if s.startswith("#"):
            if not in_block:
                block, in_block = [], True
            block.append(s.lstrip("#").strip())
            continue
        in_block = False
        if "=" in s and section:
            key = s.split("=", 1)[0].strip()
            comment = strip_range(s.split("#", 1)[1]).strip() if "#" in s else ""
            if len(comment.split()) < 2 and block:  # no comment, or only a unit: the block above explains it
                comment = "; ".join(c for c in (comment, " ".join(block)) if c)
            out[f"{section}.{key}"] = comment
    return out
