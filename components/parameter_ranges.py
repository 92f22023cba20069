"""The valid range of every bounded value of the parameter file, declared once, beside the value.

In ``components/parameters.toml`` a bounded value's comment ends with its range in interval notation:
``m_T = 25000.0  # kg, tractor mass (Nom.) {(0, inf)}``; ``(`` and ``)`` exclude the bound, ``[`` and ``]``
include it; a list's range holds for each element. The ranges are what the physics needs (masses and
inertias positive, a friction angle in (0, 90) deg, a throttle in [0, 1]): a scenario, an SSP system or a
sweep case whose values leave them is bad input, reported with the key and the range before any trim or
FMU runs (:func:`range_problems`), and the FMUs declare them as their parameters' FMI ``min``/``max`` (FMI
bounds are inclusive: an open bound is declared as the bound itself).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .file_cache import FileCache

RANGE = re.compile(r"\{\s*([\[(])\s*([^,{}]+?)\s*,\s*([^,{}]+?)\s*([\])])\s*\}")


@dataclass(frozen=True)
class Range:
    """An interval of valid values; open or closed at each end."""

    low: float
    high: float
    low_open: bool
    high_open: bool

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    @property
    def text(self) -> str:
        def num(v: float) -> str:
            return "inf" if v == math.inf else "-inf" if v == -math.inf else f"{v:g}"

        return f"{'(' if self.low_open else '['}{num(self.low)}, {num(self.high)}{')' if self.high_open else ']'}"

    @property
    def fmi_min(self) -> float | None:
        return None if self.low == -math.inf else self.low

    @property
    def fmi_max(self) -> float | None:
        return None if self.high == math.inf else self.high


RANGES: FileCache[dict[str, Range]] = FileCache("declared ranges of parameter files")


def parse_range(comment: str) -> Range | None:
    """The range a comment ends with, or None."""
    m = RANGE.search(comment)
    if m is None:
        return None
    return Range(float(m.group(2)), float(m.group(3)), m.group(1) == "(", m.group(4) == ")")


def strip_range(comment: str) -> str:
    """The comment without its range (the FMUs' descriptions)."""
    return RANGE.sub("", comment).rstrip()


def parameter_ranges(path: str | Path | None = None) -> dict[str, Range]:
    """``"section.key" -> Range`` of every bounded value of the parameter file (default the project's)."""
    from .parameters import DEFAULT_PARAMETER_FILE

    return RANGES.get(Path(path) if path is not None else DEFAULT_PARAMETER_FILE, _read_ranges)


def _read_ranges(p: Path) -> dict[str, Range]:
    out: dict[str, Range] = {}
    section = None
    for line in p.read_text(encoding="utf-8").splitlines():
        s = line.strip()
        if s.startswith("[") and not s.startswith("[["):
            section = s.strip("[]").strip()
        elif section and "=" in s and "#" in s and not s.startswith("#"):
            rng = parse_range(s.split("#", 1)[1])
            if rng is not None:
                out[f"{section}.{s.split('=', 1)[0].strip()}"] = rng
    return out


def range_problems(params: Mapping[str, Any], where: str = "parameters", path: str | Path | None = None) -> list[str]:
    """One problem per value of ``params`` (section -> key -> value) outside its declared range, naming
    ``where`` (a vehicle, a file), the key, the value and the range."""
    problems = []
    for name, rng in parameter_ranges(path).items():
        section, _, key = name.partition(".")
        table = params.get(section)
        if not isinstance(table, Mapping) or key not in table:
            continue
        value = table[key]
        for i, v in enumerate(value) if isinstance(value, (list, tuple)) else [(None, value)]:
            label = f"{name}[{i}]" if i is not None else name
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                problems.append(f"{where}: {label} = {v!r}: expected a number in {rng.text}")
            elif not rng.contains(float(v)):
                problems.append(f"{where}: {label} = {v!r} is outside its valid range {rng.text}")
    return problems
