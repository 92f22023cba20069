"""The project's parameter set: loading, terrain presets and overrides.

The defaults live in ``components/parameters.toml`` (a copy of the canonical reference set, every value
with its source). Users edit a copy of it or override single values; nothing here hard-codes a value.

Parameters are a nested mapping ``section -> name -> value`` exactly as in the TOML file (``body``,
``engine``, ``clutch``, ``transmission``, ``steering``, ``terrain``, ``sled``, ``regularisation``,
``scenario``, ``control``). Overrides use dotted names (``"terrain.phi_deg"``) or nested mappings.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import ParameterError
from .file_cache import FileCache
from .problems import close_match, read_toml

DEFAULT_PARAMETER_FILE = Path(__file__).with_name("parameters.toml")

# Keys of a terrain preset that replace the active [terrain] values when the preset is selected.
_PRESET_SECTION = "terrain_presets"


PARSED_FILES: FileCache[dict[str, Any]] = FileCache("parsed parameter files")  # every model instance reads one


def load_parameter_file(path: str | Path | None = None) -> dict[str, Any]:
    """Read a parameter file (TOML) into a nested dict; the project default when ``path`` is None.

    The dict is shared between calls while the file is unchanged: callers copy before changing it
    (``load_parameters`` does)."""
    path = Path(path) if path is not None else DEFAULT_PARAMETER_FILE
    try:
        return PARSED_FILES.get(path, lambda p: read_toml(p, ParameterError, "parameter file"))
    except OSError:
        return read_toml(path, ParameterError, "parameter file")  # it says what is wrong with the path


def select_terrain(params: dict[str, Any], preset: str, *, source: str = "terrain") -> None:
    """Replace the active ``[terrain]`` soil values by the preset ``[terrain_presets.<preset>]``."""
    presets = params.get(_PRESET_SECTION, {})
    if not isinstance(preset, str) or preset not in presets:
        raise ParameterError(
            f"{source}: unknown terrain preset {preset!r}; expected one of {sorted(presets)}"
            + close_match(str(preset), presets)
        )
    params["terrain"].update(presets[preset])


def apply_overrides(params: dict[str, Any], overrides: Mapping[str, Any], *, source: str = "overrides") -> None:
    """Apply overrides in place: ``{"terrain.phi_deg": 20}`` or ``{"terrain": {"phi_deg": 20}}``.

    Every unknown section or name is reported at once, with its place and a suggestion.
    """
    problems: list[str] = []
    for key, value in _flatten(overrides):
        section, _, name = key.partition(".")
        if section == "terrain" and name == "preset":
            try:
                select_terrain(params, value, source=f"{source}: {key}")
            except ParameterError as exc:
                problems.append(str(exc))
            continue
        if section not in params or not isinstance(params[section], dict) or not name:
            problems.append(
                f"{source}: {key!r}: unknown parameter section {section!r}"
                + close_match(section, [s for s in params if isinstance(params[s], dict)])
            )
            continue
        if name not in params[section]:
            problems.append(
                f"{source}: {key!r}: section [{section}] has no parameter {name!r}"
                + close_match(name, list(params[section])).replace("(did you mean '", f"(did you mean '{section}.")
            )
            continue
        old = params[section][name]
        if isinstance(old, (int, float)) and not isinstance(old, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problems.append(f"{source}: {key!r}: expected a number, got {value!r}")
                continue
        elif isinstance(old, list) and not isinstance(value, list):
            problems.append(f"{source}: {key!r}: expected a list, got {value!r}")
            continue
        params[section][name] = value
    if problems:
        raise ParameterError("\n".join(problems), problems=problems)


_ATOMS = (str, int, float, bool, type(None))


def plain_copy(value: Any) -> Any:
    """A deep copy of nested parameters: what ``copy.deepcopy`` makes of them, in half its time (convoy_8's
    set-up copies the parameter tables 121 times: 41 -> 20 ms, without deepcopy's memo and dispatch). Dicts,
    lists and tuples are copied, numbers and text shared as deepcopy shares them, anything else left to
    deepcopy."""
    if isinstance(value, dict):
        return {k: plain_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [plain_copy(v) for v in value]
    if isinstance(value, _ATOMS):
        return value
    if isinstance(value, tuple):
        return tuple(plain_copy(v) for v in value)
    return copy.deepcopy(value)


def load_parameters(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    terrain: str | None = None,
) -> dict[str, Any]:
    """Parameter file, then an optional terrain preset, then overrides; returns a fresh nested dict."""
    params = plain_copy(load_parameter_file(path))
    if terrain is not None:
        select_terrain(params, terrain)
    if overrides:
        apply_overrides(params, overrides)
    return params


def _flatten(mapping: Mapping[str, Any], prefix: str = ""):
    for key, value in mapping.items():
        full = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from _flatten(value, full + ".")
        else:
            yield full, value
