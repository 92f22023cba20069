"""Scenario -> system structure: the vehicle short form expanded, explicit components and events resolved.

Instance names of a vehicle are ``<vehicle>.<slot>``; variable names may contain dots too
(``initial.speed``), so ``"<instance>.<variable>"`` references are split at the longest instance name
that prefixes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from components.file_cache import FileCache
from components.problems import Problems, close_match

from .errors import ScenarioError
from .fmi import read_fmu
from .scenario import Scenario
from .slots import check_info, switch_indicators, template_parameter, wired
from .structure import Component, Connection, Event
from .vehicles import (
    CONTROLLER_FMUS,
    INTERNAL_WIRING,
    LEADER_WIRING,
    SLOTS,
    controller_step_multiple,
    driver_parameters,
    flat_overrides,
    resolve_fmu,
)


def _read_parameter_starts(path: Path) -> dict[str, Any]:
    md = read_fmu(path, strict=False).model_description  # the parse the description cache keeps
    out = {}
    for v in md.modelVariables:
        if v.causality == "parameter":
            out[v.name] = v.start
    return out


# An FMU's parameters and their start values (as fmpy gives them), read once per version of the file: a
# convoy's tractors share their six FMUs, and reading a description is 3 ms (convoy_8: 40 reads of 6 files).
PARAMETER_STARTS: FileCache[dict[str, Any]] = FileCache("parameter start values of FMU files")


def _parameter_starts(path: Path) -> dict[str, Any]:
    """The FMU's parameters -> start values; the cached dict itself, to be read, never changed."""
    return PARAMETER_STARTS.get(path, _read_parameter_starts)


def _coerce(start: Any, value: Any) -> Any:
    """The parameter-file value in the FMU variable's type (fmpy gives starts as strings)."""
    if isinstance(value, bool) or isinstance(start, bool):
        return bool(value)
    return value


def split_reference(ref: str, instances, location: str) -> tuple[tuple[str, str] | None, str | None]:
    """("inst", "var") for "inst.var" by the longest matching instance name, or (None, problem)."""
    best = max((i for i in instances if ref.startswith(i + ".")), key=len, default=None)
    if best is None:
        return None, (
            f"{location}: {ref!r} names no instance of the system" + close_match(ref.rsplit(".", 1)[0], instances)
        )
    return (best, ref[len(best) + 1 :]), None


def expand_scenario(
    scenario: Scenario,
    *,
    fmu_dir: Path,
    vehicle_params: Mapping[str, dict],
    initial_values: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
    sample_time: float = 0.1,
) -> tuple[list[Component], list[Connection], list[Event]]:
    """Components, connections and events of the scenario, ready for ``build_structure``.

    ``vehicle_params`` are each vehicle's nested parameters (parameter file + overrides): every value an FMU
    of the vehicle has as a parameter, and that differs from the FMU's default, is set on it.
    ``initial_values`` are per vehicle and slot ``initial.*`` parameter values (e.g. the trim).
    """
    problems = Problems()
    components: list[Component] = []
    connections: list[Connection] = []
    fmu_dir = Path(fmu_dir)
    base_dir = scenario.path.parent
    unchecked: list[str] = []  # the instances of a vehicle whose FMUs have problems (reported already)
    for v in scenario.vehicles:
        where = f"{scenario.path}: vehicles.{v.name}"
        refs = {slot: v.fmus.get(slot, slot) for slot in SLOTS if slot != "controller"}
        refs["controller"] = v.fmus.get("controller", CONTROLLER_FMUS[v.controller])
        paths = {slot: resolve_fmu(ref, fmu_dir, base_dir) for slot, ref in refs.items()}
        starts = {}
        infos = {}
        role = {slot: v.controller if slot == "controller" else None for slot in paths}
        misfits = []
        for slot, path in paths.items():
            if not path.exists():
                problems.append(
                    f"{where}.fmus.{slot}: FMU {path} not found"
                    + (" (run `traverse build`)" if path.parent == fmu_dir else "")
                )
                continue
            try:
                starts[slot] = _parameter_starts(path)
                infos[slot] = read_fmu(path, strict=False)
            except Exception as exc:  # fmpy (and read_fmu: FmuLoadError) for unreadable archives
                problems.append(f"{where}.fmus.{slot}: {path} is not a readable FMU ({exc})")
                continue
            # every mismatch with the slot contract at once (orchestrator/slot_contracts.toml)
            misfits += [f"{where}.fmus.{slot}: {p}" for p in check_info(infos[slot], slot, role[slot])]
        problems += misfits
        for slot, values in v.slot_parameters.items():  # checked where the slot's FMU could be read
            for name in flat_overrides(values) if slot in starts else ():
                if name not in starts[slot]:
                    problems.append(
                        f"{where}.components.{slot}.parameters: {paths[slot].name} has no parameter "
                        f"{name!r}" + close_match(name, starts[slot])
                    )
        if len(starts) != len(paths) or misfits:
            unchecked += [f"{v.name}.{slot}" for slot in SLOTS]
            continue
        flat = flat_overrides(
            {s: t for s, t in vehicle_params[v.name].items() if isinstance(t, dict) and s != "terrain_presets"}
        )
        explicit = flat_overrides({**scenario.parameters, **v.parameters})
        per_slot: dict[str, dict[str, Any]] = {slot: {} for slot in paths}
        for name, value in flat.items():
            for slot, st in starts.items():
                if name in st and _differs(st[name], value):
                    per_slot[slot][name] = _coerce(st[name], value)
        for name in explicit:
            if name.split("[")[0] in ("terrain.preset",):
                continue
            if not any(name in st for st in starts.values()):
                every = sorted(set().union(*map(set, starts.values())))
                problems.append(
                    f"{where}.parameters: {name!r} is used by no FMU of this vehicle" + close_match(name, every)
                )
        if v.controller == "leader_driver":
            per_slot["controller"].update(driver_parameters(v.driver))
        for slot, values in (initial_values or {}).get(v.name, {}).items():
            # the template's values are in the slot's units; an optional one the FMU lacks is not set
            for name, value in values.items():
                if wired(infos[slot], slot, role[slot], name, "parameter"):
                    per_slot[slot][name] = template_parameter(infos[slot], slot, role[slot], name, value)
        for slot, values in v.slot_parameters.items():
            per_slot[slot].update(flat_overrides(values))
        for slot in SLOTS:
            mult = controller_step_multiple(sample_time, scenario.step) if slot == "controller" else 1
            components.append(
                Component(
                    name=f"{v.name}.{slot}",
                    fmu=paths[slot],
                    parameters=per_slot[slot],
                    step_multiple=mult,
                    location=f"{where} (slot {slot})",
                    switch_indicators=switch_indicators(infos[slot], slot, role[slot]),
                )
            )
        for a, av, b, bv in INTERNAL_WIRING:
            if wired(infos[a], a, role[a], av, "output") and wired(infos[b], b, role[b], bv, "input"):
                connections.append(
                    Connection((f"{v.name}.{a}", av), (f"{v.name}.{b}", bv), location=f"{where} (tractor template)")
                )
        if v.controller == "follower":
            for a, av, bv in LEADER_WIRING:  # the leader's ends are required by every contract
                if wired(infos["controller"], "controller", "follower", bv, "input"):
                    connections.append(
                        Connection(
                            (f"{v.leader}.{a}", av),
                            (f"{v.name}.controller", bv),
                            location=f"{where}.leader = {v.leader!r}",
                        )
                    )
    for c in scenario.components:
        path = resolve_fmu(c.fmu, fmu_dir, base_dir)
        components.append(
            Component(
                name=c.name,
                fmu=path,
                parameters=dict(c.parameters),
                start_values=dict(c.start_values),
                step_multiple=c.step_multiple,
                location=f"{scenario.path}: components.{c.name}",
                implementation=c.implementation,
                tolerance=c.tolerance,
                max_step=c.max_step,
                switch_indicators=c.switch_indicators,
            )
        )
    names = [c.name for c in components]

    def unknown(ref: str) -> bool:  # not an instance, and not one whose FMU problems are reported already
        return not any(ref.startswith(i + ".") for i in unchecked)

    for cn in scenario.connections:
        src, p1 = split_reference(cn.source, names, cn.location + ".from")
        dst, p2 = split_reference(cn.target, names, cn.location + ".to")
        problems += [p for p, ref in ((p1, cn.source), (p2, cn.target)) if p and unknown(ref)]
        if src and dst:
            connections.append(Connection(src, dst, location=cn.location))
    events = []
    for e in scenario.events:
        target, p = split_reference(e.target, names, e.location + ".set")
        if target is None:
            if unknown(e.target):
                problems.append(str(p))
        else:
            events.append(Event(time=e.time, target=target, value=e.value, location=e.location))
    problems.raise_if_any(ScenarioError, scenario.path)
    return components, connections, events


def _differs(start: Any, value: Any) -> bool:
    if isinstance(value, bool):
        return str(start).lower() != str(value).lower()
    if isinstance(value, (int, float)):
        try:
            return float(start) != float(value)
        except (TypeError, ValueError):
            return True
    return str(start) != str(value)
