"""The system structure: which FMUs, how connected, what is set when. Validated once, then immutable.

``build_structure(components, connections, events)`` checks everything a run would trip over, before
anything runs, and raises :class:`StructureError` listing every problem at once, each with its location
(the component's or connection's ``location`` string, the FMU file and the variable), with "did you mean"
suggestions for misspelt names. What it returns is a :class:`SystemStructure`: frozen, with the FMUs' model
descriptions and the unit conversion of every connection resolved, ready for any master algorithm.

Units come from each FMU's own UnitDefinitions: two units convert when they have the same base-unit
exponents (value_target = gain * value_source + offset); a variable without a unit converts to nothing and
from nothing (gain 1), as FMI leaves such values uninterpreted.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from components.problems import Problems, close_match

from .errors import FmuLoadError, StructureError
from .fmi import FmuInfo, Variable, current_platform, read_fmu

Endpoint = tuple[str, str]  # (component name, variable name)


def _endpoint(value):
    # a "<component>.<variable>" string is kept as given: both names may contain dots, so only
    # build_structure, which knows the component names, can split it (at the longest component name)
    return value if isinstance(value, str) else tuple(value)


def _text(endpoint) -> str:
    return endpoint if isinstance(endpoint, str) else ".".join(map(str, endpoint))


@dataclass(frozen=True)
class Component:
    """One FMU instance of the system.

    ``parameters`` (variable name -> value) are set before initialization; ``start_values`` are start
    values of inputs that no connection feeds. ``step_multiple`` k makes the instance step every k base
    steps with step k h. ``location`` says where the component was declared, for messages.
    ``implementation`` is "CoSimulation" or "ModelExchange" (None: co-simulation where the FMU offers
    it); a Model Exchange FMU is integrated by the master with CVODE at relative ``tolerance`` (None: the
    FMU's default experiment's, else 1e-6) and internal steps of at most ``max_step`` seconds (None: the
    component's communication step). ``switch_indicators`` name outputs whose fall through zero inside a
    step marks a discrete switch of the FMU there (the iterated masters resolve it: algorithms/refine.py).
    """

    name: str
    fmu: Path
    parameters: Mapping[str, Any] = field(default_factory=dict)
    start_values: Mapping[str, Any] = field(default_factory=dict)
    step_multiple: int = 1
    location: str = ""
    implementation: str | None = None
    tolerance: float | None = None
    max_step: float | None = None
    switch_indicators: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "fmu", Path(self.fmu))
        object.__setattr__(self, "switch_indicators", tuple(self.switch_indicators))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        object.__setattr__(self, "start_values", MappingProxyType(dict(self.start_values)))


@dataclass(frozen=True)
class Connection:
    """The output ``source`` = (component, variable) feeds the input ``target``.

    An endpoint may also be given as one string "<component>.<variable>"; ``build_structure`` splits it
    at the longest component name it starts with, and the structure holds the split form.
    """

    source: Endpoint
    target: Endpoint
    location: str = ""

    def __post_init__(self):
        object.__setattr__(self, "source", _endpoint(self.source))
        object.__setattr__(self, "target", _endpoint(self.target))

    @property
    def label(self) -> str:
        return f"{_text(self.source)} -> {_text(self.target)}"


@dataclass(frozen=True)
class Event:
    """At ``time``, set the input or tunable parameter ``target`` = (component, variable) to ``value``."""

    time: float
    target: Endpoint
    value: Any
    location: str = ""

    def __post_init__(self):
        object.__setattr__(self, "target", _endpoint(self.target))


@dataclass(frozen=True)
class SystemStructure:
    """A validated system: components in their declared order, connections keyed by target.

    Build it with :func:`build_structure`. ``conversions[target]`` is the (gain, offset) of the connection
    into ``target``; ``fmus[name]`` the model description of a component's FMU.
    """

    components: tuple[Component, ...]
    connections: Mapping[Endpoint, Connection]
    events: tuple[Event, ...]
    conversions: Mapping[Endpoint, tuple[float, float]]
    fmus: Mapping[str, FmuInfo]

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.components)

    def variable(self, component: str, variable: str) -> Variable:
        return self.fmus[component].variables[variable]

    def unconnected_inputs(self) -> tuple[Endpoint, ...]:
        """Inputs no connection feeds, in component then model-description order."""
        return tuple(
            (c.name, v.name)
            for c in self.components
            for v in self.fmus[c.name].inputs
            if (c.name, v.name) not in self.connections
        )


# ------------------------------------------------------------------------------------------------------
# validation


_PYTHON_TYPES = {
    "Real": "a number",
    "Integer": "an integer",
    "Boolean": "true or false",
    "String": "a string",
    "Binary": 'bytes (in a scenario file: hexadecimal digits, e.g. "666f6f")',
}
_FLOAT_BITS = {"Real": 64, "Float64": 64, "Float32": 32}


def _hex(value: Any) -> bool:
    """A string of hexadecimal digits: how a scenario file (TOML has no bytes) gives a Binary value."""
    try:
        bytes.fromhex(value) if isinstance(value, str) else None
    except ValueError:
        return False
    return isinstance(value, str)


def _type_problem(var: Variable, value: Any) -> str | None:
    kind = var.kind
    ok = {
        "Real": isinstance(value, (int, float)) and not isinstance(value, bool),
        "Integer": isinstance(value, int) and not isinstance(value, bool),
        "Boolean": isinstance(value, bool),
        "String": isinstance(value, str),
        "Binary": isinstance(value, (bytes, bytearray)) or _hex(value),
    }.get(kind, False)
    if not ok:
        return f"{var.type} variable: expected {_PYTHON_TYPES.get(kind, kind)}, got {value!r}"
    if kind == "Real" and not math.isfinite(value):
        return f"{var.type} variable: expected a finite number, got {value!r}"
    held = var.value_range
    if kind == "Integer" and held is not None and not held[0] <= value <= held[1]:
        return f"{var.type} variable: {value!r} does not fit its type ({held[0]} to {held[1]})"
    if kind in ("Real", "Integer"):
        return var.out_of_range(value)
    return None


def type_problem(source: Variable, target: Variable) -> str | None:
    """Why the target's type cannot hold every value of the source's ("" for different kinds of value), or
    None: the same kind, and no narrowing (FMI 2.0's Real is a Float64, its Integer an Int32; a Float32
    holds no Float64, an Int8 no Int16, an unsigned type no negative value)."""
    if source.kind != target.kind:
        return ""
    if source.kind == "Real" and _FLOAT_BITS.get(target.type, 64) < _FLOAT_BITS.get(source.type, 64):
        return f"a {target.type} cannot hold every {source.type} value"
    held, given = target.value_range, source.value_range
    if source.kind == "Integer" and held and given and not held[0] <= given[0] <= given[1] <= held[1]:
        return f"a {target.type} cannot hold every {source.type} value"
    return None


def unit_conversion(src_info: FmuInfo, src: Variable, tgt_info: FmuInfo, tgt: Variable) -> tuple[float, float] | str:
    """(gain, offset) of a Real connection, or a one-line reason why the units do not convert."""
    us, ut = src.unit, tgt.unit
    if us is None or ut is None:
        return 1.0, 0.0
    ds, dt = src_info.units.get(us), tgt_info.units.get(ut)
    if us == ut and (ds is None or dt is None or ds == dt or ds.exponents is None or dt.exponents is None):
        return 1.0, 0.0  # the same name, and nothing defined to tell them apart (traverse expand notes it)
    for name, d, info in ((us, ds, src_info), (ut, dt, tgt_info)):
        if d is None:
            return f"cannot convert {us!r} to {ut!r}: {info.path.name} has no <Unit name={name!r}> definition"
    assert ds is not None and dt is not None  # both checked just above
    conv = ds.conversion_to(dt)
    if conv is None:
        return f"incompatible units {us!r} [{ds.base_text()}] -> {ut!r} [{dt.base_text()}]"
    return conv


class _Checker:
    def __init__(self, strict: bool):
        self.strict = strict
        self.problems = Problems()
        self.infos: dict[str, FmuInfo] = {}
        self.components: dict[str, Component] = {}
        self._read: dict[Path, FmuInfo | FmuLoadError] = {}

    def add(self, where: str, text: str) -> None:
        self.problems.append(f"{where}: {text}")

    def read(self, path: Path) -> FmuInfo:
        key = path.resolve()
        if key not in self._read:
            try:
                self._read[key] = read_fmu(path, strict=self.strict)
            except FmuLoadError as exc:
                self._read[key] = exc
        got = self._read[key]
        if isinstance(got, FmuLoadError):
            raise got
        return got

    @staticmethod
    def where_component(c: Component, i: int) -> str:
        return c.location or f"components[{i}] {c.name!r}"

    def split(self, where: str, endpoint, role: str) -> Endpoint | None:
        """``endpoint`` as (component, variable); a string is split at the longest component name."""
        if isinstance(endpoint, str):
            best = max((n for n in self.components if endpoint.startswith(n + ".")), key=len, default=None)
            if best is None:
                head = endpoint.rsplit(".", 1)[0]
                self.add(where, f"{role} {endpoint!r}: names no component{close_match(head, self.components)}")
                return None
            return best, endpoint[len(best) + 1 :]
        if not (isinstance(endpoint, tuple) and len(endpoint) == 2 and all(isinstance(x, str) for x in endpoint)):
            self.add(where, f"{role} {endpoint!r}: expected (component, variable)")
            return None
        return endpoint

    def resolve(
        self, where: str, endpoint: Endpoint | None, role: str, causalities: tuple[str, ...]
    ) -> tuple[FmuInfo, Variable] | None:
        """The FMU and variable of ``endpoint`` (problems recorded; None if it does not resolve)."""
        if endpoint is None:
            return None
        comp, name = endpoint
        if comp not in self.components:
            self.add(where, f"{role} {comp}.{name}: no component {comp!r}{close_match(comp, self.components)}")
            return None
        if comp not in self.infos:  # its FMU did not load: that problem is already listed
            return None
        info = self.infos[comp]
        var = info.variables.get(name)
        label = f"{role} {comp}.{name} ({info.path.name})"
        if var is None:
            fitting = [v.name for v in info.variables.values() if v.causality in causalities]
            hint = close_match(name, fitting) or close_match(name, info.variables)
            self.add(where, f"{label}: no variable {name!r}{hint}")
            return None
        if var.causality not in causalities:
            want = " or ".join(causalities)
            self.add(where, f"{label}: causality is {var.causality!r}, expected {want}")
            return None
        return info, var

    def check_components(self, components: tuple) -> None:
        first: dict[str, str] = {}
        for i, c in enumerate(components):
            if not isinstance(c, Component):
                self.add(f"components[{i}]", f"expected a Component, got {type(c).__name__}")
                continue
            where = self.where_component(c, i)
            if (
                not isinstance(c.name, str)
                or not c.name.strip()
                or c.name != c.name.strip()
                or c.name.startswith(".")
                or c.name.endswith(".")
            ):
                self.add(
                    where, f"component name {c.name!r}: expected a non-empty name without surrounding spaces or dots"
                )
                continue
            if c.name in first:
                self.add(where, f"duplicate component name {c.name!r} (first declared at {first[c.name]})")
                continue
            first[c.name] = where
            self.components[c.name] = c
            k = c.step_multiple
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                self.add(where, f"step_multiple {k!r}: expected a positive integer")
            if c.implementation not in (None, "CoSimulation", "ModelExchange"):
                self.add(where, f"implementation {c.implementation!r}: expected 'CoSimulation' or 'ModelExchange'")
                continue
            for what, value in (("tolerance", c.tolerance), ("max_step", c.max_step)):
                if value is not None and (
                    isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf
                ):
                    self.add(where, f"{what} {value!r}: expected a positive number")
            try:
                info = self.read(c.fmu).with_interface(c.implementation)
            except FmuLoadError as exc:
                self.add(where, str(exc))
                continue
            self.infos[c.name] = info
            for name in c.switch_indicators:
                var = info.variables.get(name) if isinstance(name, str) else None
                if var is None or var.causality != "output" or var.kind != "Real":
                    self.add(
                        where,
                        f"switch indicator {name!r}: expected a Real output of {info.path.name}"
                        + ("" if var is None else f" (it is a {var.kind} {var.causality})"),
                    )
            platform = current_platform(info.fmi_version)
            if platform not in info.platforms:
                self.add(
                    where,
                    f"{info.path.name}: no binary for platform {platform} (has: {', '.join(info.platforms) or 'none'})",
                )
            self.check_values(where, c, info)
        full: dict[str, str] = {}
        for name, info in self.infos.items():
            for o in info.outputs:
                key = f"{name}.{o.name}"
                if key in full:  # the results call outputs "<component>.<variable>", and both may have dots
                    self.add(
                        self.components[name].location or f"component {name!r}",
                        f"output {o.name!r} of {name!r} and an output of {full[key]!r} are both called {key!r}",
                    )
                else:
                    full[key] = name
        shared: dict[Path, list[str]] = {}
        for name, info in self.infos.items():
            if info.only_one_per_process:
                shared.setdefault(info.path.resolve(), []).append(name)
        for path, names in shared.items():
            if len(names) > 1:
                self.add(
                    self.components[names[1]].location or f"component {names[1]!r}",
                    f"{path.name} can be instantiated only once per process, but components "
                    f"{', '.join(repr(n) for n in names)} all use it",
                )

    def check_values(self, where: str, c: Component, info: FmuInfo) -> None:
        # (what, the values, the causality they need, where else a value of that name belongs)
        for what, values, causality, other in (
            ("parameter", c.parameters, "parameter", ("input", "start_values")),
            ("start value", c.start_values, "input", ("parameter", "parameters")),
        ):
            for name, value in values.items():
                var = info.variables.get(name)
                label = f"{info.path.name}: {what} {name!r}"
                if var is None:
                    fitting = [v.name for v in info.variables.values() if v.causality == causality]
                    hint = close_match(name, fitting) or close_match(name, info.variables)
                    self.add(where, f"{label}: no such variable{hint}")
                    continue
                if var.causality != causality:
                    extra = f" (set {other[0]}s under {other[1]})" if var.causality == other[0] else ""
                    self.add(where, f"{label}: causality is {var.causality!r}, not {causality!r}{extra}")
                    continue
                if var.variability == "constant":
                    self.add(where, f"{label}: a constant cannot be set")
                    continue
                bad = _type_problem(var, value)
                if bad:
                    self.add(where, f"{label}: {bad}")

    def check_connections(self, connections: tuple) -> tuple[dict, dict]:
        by_target: dict[Endpoint, Connection] = {}
        where_of: dict[Endpoint, str] = {}
        conversions: dict[Endpoint, tuple[float, float]] = {}
        for j, cn in enumerate(connections):
            if not isinstance(cn, Connection):
                self.add(f"connections[{j}]", f"expected a Connection, got {type(cn).__name__}")
                continue
            where = f"{cn.location or f'connections[{j}]'} ({cn.label})"
            src_ep = self.split(where, cn.source, "source")
            tgt_ep = self.split(where, cn.target, "target")
            src = self.resolve(where, src_ep, "source", ("output",))
            tgt = self.resolve(where, tgt_ep, "target", ("input",))
            if tgt_ep is None:
                continue
            if tgt_ep in by_target:
                self.add(
                    where,
                    f"input {'.'.join(tgt_ep)} already has a source: {by_target[tgt_ep].label} "
                    f"(at {where_of[tgt_ep]}); one source per input",
                )
                continue
            cn = replace(cn, source=src_ep if src_ep is not None else cn.source, target=tgt_ep)
            by_target[tgt_ep] = cn
            where_of[tgt_ep] = cn.location or f"connections[{j}]"
            if src is None or tgt is None:
                continue
            (si, sv), (ti, tv) = src, tgt
            mismatch = type_problem(sv, tv)
            if mismatch is not None:
                why = f" ({mismatch})" if mismatch else ""
                self.add(
                    where, f"types differ: {'.'.join(cn.source)} is {sv.type}, {'.'.join(cn.target)} is {tv.type}{why}"
                )
                continue
            if sv.kind == "Real":
                conv = unit_conversion(si, sv, ti, tv)
                if isinstance(conv, str):
                    self.add(where, conv)
                    continue
                conversions[cn.target] = conv
            else:
                conversions[cn.target] = (1.0, 0.0)
            comp = self.components[cn.target[0]]
            if cn.target[1] in comp.start_values:
                self.add(where, f"{'.'.join(cn.target)} has a start value, but the connection sets it")
        return by_target, conversions

    def check_events(self, events: tuple, by_target: dict) -> list[Event]:
        resolved = []
        for j, ev in enumerate(events):
            if not isinstance(ev, Event):
                self.add(f"events[{j}]", f"expected an Event, got {type(ev).__name__}")
                continue
            where = ev.location or f"events[{j}]"
            t = ev.time
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
                self.add(where, f"time {t!r}: expected a finite number of seconds")
            target = self.split(where, ev.target, "event target")
            got = self.resolve(where, target, "event target", ("input", "parameter"))
            if got is None or target is None:
                continue
            ev = replace(ev, target=target)
            resolved.append(ev)
            info, var = got
            label = f"event target {'.'.join(ev.target)} ({info.path.name})"
            if var.causality == "parameter" and var.variability != "tunable":
                self.add(
                    where, f"{label}: a {var.variability} parameter cannot change during a run (only tunable ones)"
                )
                continue
            if ev.target in by_target:
                self.add(
                    where,
                    f"{label}: the input is connected ({by_target[ev.target].label}), so the connection "
                    f"would overwrite the event's value",
                )
                continue
            bad = _type_problem(var, ev.value)
            if bad:
                self.add(where, f"{label}: {bad}")
        return resolved


def build_structure(
    components: Iterable[Component],
    connections: Iterable[Connection] = (),
    events: Iterable[Event] = (),
    *,
    strict: bool = True,
) -> SystemStructure:
    """Validate a system and return its immutable structure; raises StructureError with every problem.

    ``strict=False`` accepts FMUs whose model description fails FMPy's validation (see ``read_fmu``).
    """
    comps, conns, evs = tuple(components), tuple(connections), tuple(events)
    chk = _Checker(strict)
    chk.check_components(comps)
    by_target, conversions = chk.check_connections(conns)
    resolved_events = chk.check_events(evs, by_target)
    if chk.problems:
        raise StructureError(chk.problems)
    # stable: events at the same time keep their order
    ordered_events = tuple(sorted(resolved_events, key=lambda e: float(e.time)))
    return SystemStructure(
        components=comps,
        connections=MappingProxyType(dict(by_target)),
        events=ordered_events,
        conversions=MappingProxyType(conversions),
        fmus=MappingProxyType(dict(chk.infos)),
    )


# ------------------------------------------------------------------------------------------------------
# description


def _fmt(value: Any) -> str:
    return repr(value) if not isinstance(value, str) else f'"{value}"'


def describe(structure: SystemStructure) -> str:
    """A readable listing of a structure: components, connections with unit conversions, open inputs."""
    s = structure
    lines = [f"components ({len(s.components)}):"]
    width = max((len(c.name) for c in s.components), default=0)
    for c in s.components:
        info = s.fmus[c.name]
        where = f"   [{c.location}]" if c.location else ""
        lines.append(
            f"  {c.name:<{width}}  {c.fmu} ({info.model_name}, FMI {info.fmi_version})"
            f"  step multiple {c.step_multiple}{where}"
        )
        for title, values in (("parameters", c.parameters), ("start values", c.start_values)):
            if values:
                lines.append(f"  {'':<{width}}    {title}: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in values.items()))
    lines.append(f"connections ({len(s.connections)}):")
    for target, cn in s.connections.items():
        sv, tv = s.variable(*cn.source), s.variable(*target)
        text = f"  {cn.label}"
        if sv.kind == "Real":
            text += f"   [{sv.unit or '-'} -> {tv.unit or '-'}]"
            gain, offset = s.conversions[target]
            if (gain, offset) != (1.0, 0.0):
                text += f"   x {gain!r}" + (f" + {offset!r}" if offset else "")
        else:
            text += f"   ({sv.type})"
        lines.append(text)
    if s.events:
        lines.append(f"events ({len(s.events)}):")
        for ev in s.events:
            lines.append(f"  t = {ev.time!r} s: {'.'.join(ev.target)} = {_fmt(ev.value)}")
    open_inputs = s.unconnected_inputs()
    lines.append(f"unconnected inputs ({len(open_inputs)}):")
    for comp, name in open_inputs:
        var = s.variable(comp, name)
        given = s.component(comp).start_values.get(name)
        start = f"start {_fmt(given)} (given)" if given is not None else f"start {_fmt(var.start)}"
        unit = f" [{var.unit}]" if var.unit else ""
        lines.append(f"  {comp}.{name}{unit}: {start}")
    return "\n".join(lines)
