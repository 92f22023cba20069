"""Slot contracts: what an FMU must declare to fill a slot of the tractor template, and the check.

The contracts are data, ``orchestrator/slot_contracts.toml`` (its header explains the format): for each slot
(engine, clutch_transmission, steering, body, controller, and the controller's roles leader_driver and
follower) the inputs and outputs the template wires and the parameters it sets, each with its type, unit and
whether it is optional. They are the template's own needs, ``vehicles.INTERNAL_WIRING``, ``LEADER_WIRING``,
``trim_parameters`` and ``driver_parameters`` (a test keeps the two in step).

``check_slot(fmu, slot, role)`` lists every mismatch at once, each naming the slot, the FMU and the variable:
a missing required variable, a wrong causality or type, a Real whose unit does not convert to the slot's.
Units convert when the FMU's ``<Unit>`` has the same base-unit exponents as the project's definition of the
slot's unit (components/units.py), exactly the rule the connections use (structure.unit_conversion).
``template_parameter`` converts a value the template sets (in the slot's unit) into the FMU's unit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from components.problems import Problems, read_toml
from components.units import UNIT_DEFINITIONS

from .errors import FmuLoadError, ScenarioError
from .fmi import BASE_UNITS, FmuInfo, UnitDefinition, Variable, read_fmu
from .vehicles import SLOTS

CONTRACT_FILE = Path(__file__).with_name("slot_contracts.toml")
CAUSALITIES = {"inputs": "input", "outputs": "output", "parameters": "parameter"}
TYPES = ("Real", "Integer", "Boolean", "String")
_ENTRY_KEYS = ("type", "unit", "optional", "switch_indicator", "description")


@dataclass(frozen=True)
class SlotVariable:
    """One variable of a slot contract."""

    name: str
    causality: str  # "input" | "output" | "parameter"
    type: str
    unit: str | None  # Real only
    optional: bool
    description: str
    switch_indicator: bool = False  # a Real output whose fall through zero marks a discrete switch

    def signature(self) -> str:
        unit = f" [{self.unit}]" if self.unit else ""
        return f"{self.type} {self.causality}{unit}"


@dataclass(frozen=True)
class SlotContract:
    """The interface of a slot (in a role, for the controller)."""

    slot: str
    role: str | None
    description: str
    variables: tuple[SlotVariable, ...]

    @property
    def label(self) -> str:
        return f"{self.slot!r}" + (f" (role {self.role!r})" if self.role else "")

    def variable(self, name: str, causality: str) -> SlotVariable | None:
        return next((v for v in self.variables if v.name == name and v.causality == causality), None)

    def of(self, causality: str, *, optional: bool | None = None) -> tuple[SlotVariable, ...]:
        return tuple(
            v for v in self.variables if v.causality == causality and (optional is None or v.optional == optional)
        )


# ------------------------------------------------------------------------------------------------------
# loading


def _entries(table: Any, where: str, problems: Problems) -> list[SlotVariable]:
    out: list[SlotVariable] = []
    if not isinstance(table, dict):
        problems.append(f"{where}: expected tables of inputs, outputs and parameters")
        return out
    for group, causality in CAUSALITIES.items():
        block = table.get(group, {})
        if not isinstance(block, dict):
            problems.append(f"{where}.{group}: expected a table of variables")
            continue
        names = {f"{where}.{group}.{n}": n for n in block}  # a name may hold dots: "initial.x"
        for at, entry in problems.tables(((at, block[n]) for at, n in names.items()), _ENTRY_KEYS):
            name = names[at]
            kind = entry.get("type")
            if kind not in TYPES:
                problems.append(f"{at}.type: expected one of {', '.join(TYPES)}, got {kind!r}")
                continue
            unit = entry.get("unit")
            if kind == "Real" and unit not in UNIT_DEFINITIONS:
                problems.append(f"{at}.unit: a Real needs a unit of components/units.py, got {unit!r}")
                continue
            if kind != "Real" and unit is not None:
                problems.append(f"{at}.unit: only a Real has a unit ({kind})")
                continue
            optional = entry.get("optional", False)
            if not isinstance(optional, bool):
                problems.append(f"{at}.optional: expected true or false, got {optional!r}")
                continue
            indicator = entry.get("switch_indicator", False)
            if not isinstance(indicator, bool) or (indicator and (kind != "Real" or causality != "output")):
                problems.append(f"{at}.switch_indicator: expected true or false, and true only on a Real output")
                continue
            description = str(entry.get("description", ""))
            out.append(SlotVariable(name, causality, kind, unit, optional, description, indicator))
    return out


@lru_cache(maxsize=4)
def _load(path: Path) -> dict[tuple[str, str | None], SlotContract]:
    doc = read_toml(path, ScenarioError, "slot contract file")
    problems = Problems()
    slots = doc.get("slots")
    if not isinstance(slots, dict) or not slots:
        raise ScenarioError(f"{path}: no [slots.<slot>] tables")
    contracts: dict[tuple[str, str | None], SlotContract] = {}
    for slot, table in slots.items():
        where = f"{path.name}: slots.{slot}"
        base = _entries({k: v for k, v in table.items() if k in CAUSALITIES}, where, problems)
        descr = str(table.get("description", ""))
        contracts[(slot, None)] = SlotContract(slot, None, descr, tuple(base))
        for role, rtable in table.get("roles", {}).items():
            extra = _entries({k: v for k, v in rtable.items() if k in CAUSALITIES}, f"{where}.roles.{role}", problems)
            clash = {(v.name, v.causality) for v in base} & {(v.name, v.causality) for v in extra}
            problems += [f"{where}.roles.{role}: {c} {n!r} is already in the slot's own contract" for n, c in clash]
            contracts[(slot, role)] = SlotContract(
                slot, role, f"{descr}; {rtable.get('description', '')}", tuple(base) + tuple(extra)
            )
    problems.raise_if_any(ScenarioError, path)
    return contracts


def contracts(path: str | Path = CONTRACT_FILE) -> dict[tuple[str, str | None], SlotContract]:
    """Every contract by (slot, role); role None is the slot's own (for the controller: every role's part)."""
    return dict(_load(Path(path).resolve()))


def slot_names(path: str | Path = CONTRACT_FILE) -> list[str]:
    return list(dict.fromkeys(slot for slot, _ in contracts(path)))


def roles(slot: str, path: str | Path = CONTRACT_FILE) -> list[str]:
    return [r for s, r in contracts(path) if s == slot and r is not None]


def contract(slot: str, role: str | None = None, path: str | Path = CONTRACT_FILE) -> SlotContract:
    """The contract of ``slot`` (in ``role``); ScenarioError naming the choices for an unknown one."""
    all_ = contracts(path)
    if (slot, None) not in all_:
        raise ScenarioError(f"unknown slot {slot!r}: expected one of {', '.join(slot_names(path))}")
    if role is not None and (slot, role) not in all_:
        known = roles(slot, path)
        raise ScenarioError(
            f"slot {slot!r} has no role {role!r}"
            + (f": expected one of {', '.join(known)}" if known else " (it has no roles)")
        )
    return all_[(slot, role)]


# ------------------------------------------------------------------------------------------------------
# checking


def project_unit(name: str) -> UnitDefinition:
    """The project's definition of a contract unit (components/units.py) as an FMU UnitDefinition."""
    d = UNIT_DEFINITIONS[name]
    if d is None:
        return UnitDefinition(name, None)
    exps, factor, offset = d
    return UnitDefinition(name, tuple(exps.get(b, 0) for b in BASE_UNITS), factor, offset)


def unit_problem(info: FmuInfo, var: Variable, want: str | None) -> str | None:
    """Why the FMU variable's unit does not convert to the contract unit ``want`` (None when it does; a
    contract variable without a unit is dimensionless)."""
    want = "1" if want is None else want
    if var.unit is None:
        return None if want == "1" else f"has no unit; the slot needs {want!r} or a unit convertible to it"
    if var.unit == want:
        return None
    mine = info.units.get(var.unit)
    if mine is None:
        return (
            f"unit {var.unit!r} has no <Unit> definition in the FMU, so it cannot be converted to the slot's {want!r}"
        )
    if mine.conversion_to(project_unit(want)) is None:
        return (
            f"unit {var.unit!r} [{mine.base_text()}] is incompatible with the slot's {want!r} "
            f"[{project_unit(want).base_text()}]"
        )
    return None


def unit_gain(info: FmuInfo, var: Variable, want: str | None) -> tuple[float, float]:
    """(gain, offset) from the contract unit to the FMU variable's: value_fmu = gain * value_slot + offset."""
    want = "1" if want is None else want
    if var.unit is None or var.unit == want:
        return 1.0, 0.0
    conv = project_unit(want).conversion_to(info.units[var.unit])
    if conv is None:
        raise ScenarioError(f"{info.path.name}: {var.name!r} in {var.unit!r} does not convert from {want!r}")
    return conv


def _a(text: str) -> str:
    return ("an " if text[:1].lower() in "aeiou" else "a ") + text


def check_info(info: FmuInfo, slot: str, role: str | None = None) -> list[str]:
    """Every mismatch between an FMU's model description and the slot contract (empty: it fits)."""
    c = contract(slot, role)
    head = f"slot {c.label}: {info.path.name}"
    problems = Problems()
    for sv in c.variables:
        var = info.variables.get(sv.name)
        what = f"{sv.causality} {sv.name!r}"
        need = f"{sv.signature()}: {sv.description}" if sv.description else sv.signature()
        if var is None:
            if not sv.optional:
                problems.append(f"{head}: {what} is missing (the slot requires {_a(need)})")
            continue
        wrong = []
        if var.causality != sv.causality:
            wrong.append(f"is {_a(var.causality)}, the slot needs {_a(sv.causality)}")
        if var.kind != sv.type:  # FMI 3.0's Float64 is a Real here: the structure checks the widths
            wrong.append(f"is {var.type}, the slot needs {sv.type}")
        elif sv.type == "Real":
            bad = unit_problem(info, var, sv.unit)
            if bad:
                wrong.append(bad)
        if var.causality == "parameter" == sv.causality and var.variability == "constant":
            wrong.append("is a constant, but the template sets it")
        if wrong:
            opt = " (optional, but if declared it must fit)" if sv.optional else ""
            problems += [f"{head}: {what}{opt} {w}" for w in wrong]
    return problems


def check_slot(fmu_path: str | Path, slot: str, role: str | None = None) -> list[str]:
    """Every mismatch between the FMU at ``fmu_path`` and the contract of ``slot`` (in ``role``).

    An FMU that cannot be read at all is one problem. A model description that fails FMPy's validation is
    read leniently and its validation problems are listed too (the run would refuse it).
    """
    c = contract(slot, role)  # an unknown slot or role is bad input (ScenarioError), not a mismatch
    try:
        info = read_fmu(fmu_path, strict=False)
    except FmuLoadError as exc:
        return [f"slot {c.label}: {exc}"]
    problems = [f"slot {c.label}: {info.path.name}: model description: {p}" for p in info.problems]
    return problems + check_info(info, slot, role)


def conversions(info: FmuInfo, slot: str, role: str | None = None) -> list[str]:
    """Lines naming each contract variable the FMU declares in another (convertible) unit."""
    c = contract(slot, role)
    out = []
    for sv in c.variables:
        var = info.variables.get(sv.name)
        if (
            var is None
            or var.kind != "Real"
            or sv.type != "Real"
            or var.unit in (None, sv.unit)
            or unit_problem(info, var, sv.unit)
        ):
            continue
        if sv.causality == "output":
            gain, offset = unit_gain(info, var, sv.unit)
            gain, offset = 1.0 / gain, -offset / gain  # FMU unit -> slot unit
            arrow = f"{var.unit} -> {sv.unit}"
        else:
            gain, offset = unit_gain(info, var, sv.unit)
            arrow = f"{sv.unit} -> {var.unit}"
        text = f"x {gain!r}" + (f" + {offset!r}" if offset else "")
        out.append(f"{sv.causality} {sv.name!r}: {arrow} ({text})")
    return out


def template_parameter(info: FmuInfo, slot: str, role: str | None, name: str, value: Any) -> Any:
    """A value the template sets, in the slot's unit, converted to the FMU's unit of ``name``."""
    sv = contract(slot, role).variable(name, "parameter")
    var = info.variables.get(name)
    if sv is None or var is None or sv.type != "Real" or var.kind != "Real" or isinstance(value, bool):
        return value
    gain, offset = unit_gain(info, var, sv.unit)
    return value if (gain, offset) == (1.0, 0.0) else gain * float(value) + offset


def wired(info: FmuInfo, slot: str, role: str | None, name: str, causality: str) -> bool:
    """Whether the template should wire ``name``: the FMU declares it, or the contract requires it (so a
    missing required variable shows up as a problem instead of vanishing)."""
    if name in info.variables:
        return True
    sv = contract(slot, role).variable(name, causality)
    return sv is None or not sv.optional


def switch_indicators(info: FmuInfo | None, slot: str, role: str | None) -> tuple[str, ...]:
    """The contract's switch-indicator outputs of ``slot`` that the FMU declares."""
    if info is None:
        return ()
    return tuple(v.name for v in contract(slot, role).of("output") if v.switch_indicator and v.name in info.variables)


def conversion_report(scenario, structure) -> list[str]:
    """The unit conversions of an expanded scenario: every converting connection, and every template
    parameter set in an FMU's own unit (``traverse expand``)."""
    lines = []
    for target, cn in structure.connections.items():
        gain, offset = structure.conversions[target]
        sv, tv = structure.variable(*cn.source), structure.variable(*target)
        if (gain, offset) != (1.0, 0.0):
            lines.append(f"{cn.label}: {sv.unit} -> {tv.unit} (x {gain!r}" + (f" + {offset!r}" if offset else "") + ")")
            continue
        bare = [
            info.path.name
            for info, var in ((structure.fmus[cn.source[0]], sv), (structure.fmus[target[0]], tv))
            if var.unit is not None and (u := info.units.get(var.unit)) is not None and u.exponents is None
        ]
        if sv.unit is not None and sv.unit == tv.unit and bare:
            lines.append(
                f"{cn.label}: {sv.unit!r} connected to {tv.unit!r} by name (no base units defined in "
                f"{' and '.join(sorted(set(bare)))})"
            )
    names = set(structure.names)
    for v in scenario.vehicles:
        for slot in SLOTS:
            name = f"{v.name}.{slot}"
            if name not in names:
                continue
            role = v.controller if slot == "controller" else None
            c = contract(slot, role)
            info = structure.fmus[name]
            for pname, value in structure.component(name).parameters.items():
                sv, var = c.variable(pname, "parameter"), info.variables.get(pname)
                if sv is None or var is None or sv.type != "Real" or var.unit in (None, sv.unit):
                    continue
                gain, offset = unit_gain(info, var, sv.unit)
                lines.append(
                    f"{name}.{pname} = {value!r} {var.unit} (= {(float(value) - offset) / gain!r} {sv.unit}, "
                    f"the slot's unit)"
                )
    return lines
