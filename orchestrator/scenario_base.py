"""A scenario built on another: the top-level key ``base = "<path>"`` of a scenario file.

The file is read as its base file (a path relative to the file that names it) with its own tables merged
over it: two tables merge key by key, recursively; any other value (a number, a string, an array, an
array of tables such as ``[[events]]``) replaces the base's. A base may name a base of its own. A file
cannot remove a key of its base, only replace it.

Paths keep the meaning they have in the file that states them: a relative ``parameter_file``, a vehicle's
``fmus.<slot>`` or a component's ``fmu`` that ends in ``.fmu`` inherited from a base is rewritten to the
same file as seen from the file read (the base's directory as named, joined without normalising ``..``,
so that symlinked directories resolve as they would from the base), before the merge.

Problems of the chain (a ``base`` that is not a string, a base that is missing, unreadable or not TOML, a
cycle, a table merged over a value that is not one or the other way round) are collected, each naming the
file and the key, with every other problem of the scenario (:func:`orchestrator.scenario.read_scenario`).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from components.problems import Problems, read_toml

from .errors import ScenarioError

BASE_KEY = "base"


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged over ``base`` (neither changed): tables merge key by key, recursively; any other
    value of ``over`` replaces the base's."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def clashes(
    base: dict[str, Any], over: dict[str, Any], prefix: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], Any, Any]]:
    """``(key path, base value, value)`` where one of the two is a table and the other is not: a merge
    would silently replace a whole table (or a value by a table), which is not what a file built on a base
    means."""
    for key, value in over.items():
        if key not in base:
            continue
        where = (*prefix, key)
        if isinstance(value, dict) and isinstance(base[key], dict):
            yield from clashes(base[key], value, where)
        elif isinstance(value, dict) != isinstance(base[key], dict):
            yield where, base[key], value


def _states(doc: dict[str, Any], key: tuple[str, ...]) -> bool:
    for k in key:
        if not isinstance(doc, dict) or k not in doc:
            return False
        doc = doc[k]
    return True


def _rebase(doc: dict[str, Any], prefix: Path) -> None:
    """The relative paths of ``doc`` (a base file's document) made relative to a file in ``prefix``'s
    parent, i.e. joined onto the base's directory as the naming file sees it."""

    def moved(value: Any, fmu_only: bool) -> Any:
        if not isinstance(value, str) or (fmu_only and not value.endswith(".fmu")) or Path(value).is_absolute():
            return value  # a project FMU name (engine), an absolute path, or a wrong type the reader reports
        return str(prefix / value)

    if "parameter_file" in doc:
        doc["parameter_file"] = moved(doc["parameter_file"], fmu_only=False)
    vehicles = doc.get("vehicles")
    for v in vehicles.values() if isinstance(vehicles, dict) else ():
        fmus = v.get("fmus") if isinstance(v, dict) else None
        if isinstance(fmus, dict):
            for slot in fmus:
                fmus[slot] = moved(fmus[slot], fmu_only=True)
    components = doc.get("components")
    for c in components.values() if isinstance(components, dict) else ():
        if isinstance(c, dict) and "fmu" in c:
            c["fmu"] = moved(c["fmu"], fmu_only=True)


def read_document(path: Path, problems: Problems) -> tuple[dict[str, Any], tuple[Path, ...]]:
    """The document of the scenario file ``path`` with its chain of bases merged under it, and that chain
    (the file's base first, then its base's, ...). Raises ScenarioError only for ``path`` itself (missing,
    not TOML); every problem with a base is added to ``problems`` and the chain ends there."""
    layers = [read_toml(path, ScenarioError, "scenario file")]
    chain: list[Path] = []
    naming, prefix = path, Path()
    while BASE_KEY in layers[-1]:
        ref = layers[-1].pop(BASE_KEY)
        where = f"{naming}: {BASE_KEY}"
        if not isinstance(ref, str) or not ref:
            problems.add(f"{where}: expected the path of the scenario file this one is built on, got {ref!r}")
            break
        target = naming.parent / ref
        seen = [path, *chain]
        if any(_same(target, p) for p in seen):
            loop = " -> ".join(str(p) for p in [*seen, target])
            problems.add(f"{where}: {ref!r} is a cycle of bases ({loop})")
            break
        try:
            doc = read_toml(target, ScenarioError, "base scenario file")
        except ScenarioError as exc:
            problems.add(f"{where}: {exc}")
            break
        prefix = prefix / Path(ref).parent
        _rebase(doc, prefix)
        layers.append(doc)
        chain.append(target)
        naming = target
    merged: dict[str, Any] = {}
    names, layers = [*chain[::-1], path], layers[::-1]  # the deepest base first
    for i, layer in enumerate(layers):
        for key, old, new in clashes(merged, layer):
            what = "a table" if isinstance(new, dict) else repr(new)
            stated_in = next(names[j] for j in range(i - 1, -1, -1) if _states(layers[j], key))
            problems.add(
                f"{names[i]}: {'.'.join(key)}: {what} cannot be merged over the base's {_describe(old)} "
                f"({stated_in}): a table merges only over a table"
            )
        merged = merge_tables(merged, layer)
    return merged, tuple(chain)


def base_chain(path: str | Path) -> tuple[Path, ...]:
    """The files the scenario at ``path`` is built on (its base first), as far as they can be read."""
    return read_document(Path(path), Problems())[1]


def _describe(value: Any) -> str:
    return "table" if isinstance(value, dict) else f"value {value!r}"


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:  # a path the system cannot resolve (a loop of symlinks) is no file of the chain
        return False
