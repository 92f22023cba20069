"""Scenario files (TOML): reading and validation into an immutable description.

Every problem of a file is reported at once, each with the file and the key it sits at. The format is
documented at the top of ``scenarios/leader_follower.toml``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from components.errors import TraverseError
from components.problems import Problems, close_match

from .errors import ScenarioError
from .scenario_base import read_document

CONTROLLERS = ("leader_driver", "follower")
_TOP_KEYS = ("simulation", "parameters", "vehicles", "parameter_file", "components", "connections", "events")
_SIM_KEYS = {
    "start": 0.0,
    "stop": None,
    "output_interval": 0.02,
    "step": 1e-3,
    "algorithm": "jacobi",
    "tolerance": None,
}
_VEHICLE_KEYS = ("controller", "leader", "position", "heading", "parameters", "driver", "fmus", "components")
_SLOTS = ("engine", "clutch_transmission", "steering", "body", "controller")
_COMPONENT_KEYS = (
    "fmu",
    "parameters",
    "start_values",
    "step_multiple",
    "implementation",
    "tolerance",
    "max_step",
    "switch_indicators",
)
_DRIVER_KEYS = {
    "schedule_time": "schedule_t",
    "schedule_throttle": "schedule_throttle",
    "schedule_gear": "schedule_gear",
    "waypoints": "waypoints",
    "waypoint_switch_times": "switch_times",
}


def _table(doc: dict, key: str, where: str, problems: Problems) -> dict:
    """``doc[key]`` if it is a table (default empty), else {} and a problem."""
    value = doc.get(key, {})
    if isinstance(value, dict):
        return value
    problems.append(f"{where}: expected a table, got {value!r}")
    return {}


def _numbers(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)


def _check_driver(kwargs: dict[str, Any], where: str, problems: Problems) -> None:
    """The leader's schedule: its three lists together, of numbers, of one length; the way points [X, Y]
    pairs with their switch times."""
    schedule = ("schedule_t", "schedule_throttle", "schedule_gear")
    given = [k for k in schedule if k in kwargs]
    names = {v: k for k, v in _DRIVER_KEYS.items()}
    if given and len(given) < 3:
        missing = ", ".join(names[k] for k in schedule if k not in kwargs)
        problems.append(
            f"{where}: a schedule needs schedule_time, schedule_throttle and schedule_gear (missing {missing})"
        )
    for k in given:
        if not _numbers(kwargs[k]) or not kwargs[k]:
            problems.append(f"{where}.{names[k]}: expected a non-empty list of numbers, got {kwargs[k]!r}")
    if len(given) == 3 and all(_numbers(kwargs[k]) for k in schedule):
        lengths = {names[k]: len(kwargs[k]) for k in schedule}
        if len(set(lengths.values())) > 1:
            problems.append(f"{where}: the schedule's lists differ in length ({lengths})")
    if "waypoints" in kwargs:
        wps = kwargs["waypoints"]
        if not (isinstance(wps, list) and wps and all(_numbers(p) and len(p) == 2 for p in wps)):
            problems.append(f"{where}.waypoints: expected a non-empty list of [X, Y] pairs in m, got {wps!r}")
    sw = kwargs.get("switch_times")
    if sw is not None and not (_numbers(sw) or (isinstance(sw, (int, float)) and not isinstance(sw, bool))):
        problems.append(f"{where}.waypoint_switch_times: expected a number or a list of numbers, got {sw!r}")


def vehicle_parameters(path, parameter_file, overrides, vehicles) -> tuple[dict[str, dict], list[str]]:
    """Each vehicle's parameter set (the parameter file, the scenario's [parameters], the vehicle's own) and
    every problem with them: unknown keys, wrong types, values outside their declared ranges
    (components/parameter_ranges.py), the leader's schedule against the ranges of its [scenario] defaults."""
    import copy

    from components.parameter_ranges import range_problems
    from components.parameters import apply_overrides, load_parameters

    problems: list[str] = []
    base = load_parameters(parameter_file)
    try:
        apply_overrides(base, overrides, source=f"{path}: parameters")
    except TraverseError as exc:
        problems += exc.problems
    out = {}
    for v in vehicles:
        params = copy.deepcopy(base)
        try:
            apply_overrides(params, v.parameters, source=f"{path}: vehicles.{v.name}.parameters")
        except TraverseError as exc:
            problems += exc.problems
        where = f"{path}: vehicles.{v.name}"
        problems += range_problems(params, where, parameter_file)
        problems += range_problems({"scenario": dict(v.driver)}, f"{where}.driver", parameter_file)
        out[v.name] = params
    return out, problems


@dataclass(frozen=True)
class VehicleEntry:
    name: str
    controller: str
    position: tuple[float, float]
    heading: float = 0.0
    leader: str | None = None
    parameters: Mapping[str, Any] = field(default_factory=dict)
    driver: Mapping[str, Any] = field(default_factory=dict)  # LeaderDriver keyword arguments
    fmus: Mapping[str, str] = field(default_factory=dict)  # slot -> project FMU key or path
    slot_parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # slot -> FMU name -> value


@dataclass(frozen=True)
class ComponentEntry:
    """A component written out explicitly (``[components.<name>]``)."""

    name: str
    fmu: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    start_values: Mapping[str, Any] = field(default_factory=dict)
    step_multiple: int = 1
    implementation: str | None = None  # "CoSimulation" | "ModelExchange" (None: co-simulation if offered)
    tolerance: float | None = None  # Model Exchange: the solver's relative tolerance and largest step [s]
    max_step: float | None = None
    switch_indicators: tuple[str, ...] = ()  # outputs falling through zero at a switch (algorithms/refine.py)


@dataclass(frozen=True)
class ConnectionEntry:
    source: str  # "<instance>.<variable>"
    target: str
    location: str


@dataclass(frozen=True)
class EventEntry:
    time: float
    target: str  # "<instance>.<variable>"
    value: Any
    location: str


@dataclass(frozen=True)
class Scenario:
    path: Path
    start: float
    stop: float
    output_interval: float
    step: float
    algorithm: str
    parameter_file: Path | None
    parameters: Mapping[str, Any]
    vehicles: tuple[VehicleEntry, ...]
    components: tuple[ComponentEntry, ...] = ()
    connections: tuple[ConnectionEntry, ...] = ()
    events: tuple[EventEntry, ...] = ()
    bases: tuple[Path, ...] = ()  # the files it is built on (``base``), its own base first
    # the largest error estimate the run may have, as a fraction of the error budget (None: the step is trusted)
    tolerance: float | None = None
    # each vehicle's parameter set, assembled and checked once here (vehicle_parameters)
    vehicle_params: Mapping[str, dict] = field(default_factory=dict, compare=False, repr=False)

    def vehicle(self, name: str) -> VehicleEntry:
        return next(v for v in self.vehicles if v.name == name)


def _number(value, where: str, problems: list[str], *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where}: expected a number, got {value!r}")
        return math.nan
    if positive and value <= 0:
        problems.append(f"{where}: expected a positive number, got {value!r}")
    return float(value)


def apply_document_overrides(doc: dict, overrides: Mapping[str, Any], source: str) -> None:
    """Set dotted keys of a scenario document in place (``"vehicles.follower.parameters.control.D_LA"``).

    Tables on the way are created; a key that runs into a value that is not a table is an error. A key may
    quote a segment that itself contains dots: ``'parameters."terrain.phi_deg"'``.
    """
    for key, value in overrides.items():
        parts = _split_dotted(key)
        node = doc
        for i, part in enumerate(parts[:-1]):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(f"{source}: override {key!r}: {'.'.join(parts[: i + 1])} is not a table")
            node = nxt
        node[parts[-1]] = value


def _split_dotted(key: str) -> list[str]:
    parts, buf, quoted = [], "", False
    for ch in key:
        if ch == '"':
            quoted = not quoted
        elif ch == "." and not quoted:
            parts.append(buf)
            buf = ""
        else:
            buf += ch
    parts.append(buf)
    return parts


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario file; raises ScenarioError listing every problem with its key.

    ``overrides`` (dotted keys of the document, see apply_document_overrides) apply before validation.
    """
    scenario, problems = read_scenario(path, overrides)
    problems.raise_if_any(ScenarioError, scenario.path)
    return scenario


def read_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> tuple[Scenario, Problems]:
    """The scenario as far as it could be read, and its problems (raises only for a file that cannot be
    read as TOML; a file built on another, ``base``, is read merged over it: orchestrator.scenario_base,
    whose problems are among these): with problems, values that could not be read are NaN or left out, so that the later
    stages can still report theirs in the same pass (orchestrator.api.load_experiment)."""
    path = Path(path)
    problems = Problems()
    doc, bases = read_document(path, problems)
    if overrides:
        apply_document_overrides(doc, overrides, str(path))
    at = lambda key: f"{path}: {key}"  # noqa: E731

    for key in doc:
        if key not in _TOP_KEYS:
            problems.append(f"{at(key)}: unknown table{close_match(key, _TOP_KEYS)}")
    sim = _table(doc, "simulation", at("simulation"), problems)
    if "simulation" not in doc:
        problems.append(f"{at('simulation')}: missing table [simulation] (needs at least 'stop')")
    for key in sim:
        if key not in _SIM_KEYS:
            problems.append(f"{at('simulation.' + key)}: unknown key{close_match(key, _SIM_KEYS)}")
    if "simulation" in doc and "stop" not in sim:
        problems.append(f"{at('simulation.stop')}: missing (the stop time in s)")
    start = _number(sim.get("start", 0.0), at("simulation.start"), problems)
    stop = _number(sim.get("stop", math.nan), at("simulation.stop"), problems) if "stop" in sim else math.nan
    step = _number(sim.get("step", 1e-3), at("simulation.step"), problems, positive=True)
    if "output_interval" in sim:
        out_iv = _number(sim["output_interval"], at("simulation.output_interval"), problems, positive=True)
    else:  # 20 ms, or the first whole multiple of the step from there (a step of 0.1 s records every step)
        out_iv = step * max(1, math.ceil(0.02 / step - 1e-9)) if math.isfinite(step) and step > 0 else 0.02
    tolerance = None
    if "tolerance" in sim:
        tolerance = _number(sim["tolerance"], at("simulation.tolerance"), problems, positive=True)
        tolerance = tolerance if tolerance > 0 else None
    algorithm = sim.get("algorithm", "jacobi")
    from orchestrator.algorithms import ALGORITHMS  # here: reading a scenario needs no FMI machinery otherwise

    if algorithm not in ALGORITHMS:
        problems.append(
            f"{at('simulation.algorithm')}: expected one of {', '.join(map(repr, ALGORITHMS))}, "
            f"got {algorithm!r}{close_match(str(algorithm), ALGORITHMS)}"
        )
    if not math.isnan(stop) and not math.isnan(start) and stop <= start:
        problems.append(f"{at('simulation.stop')}: {stop} must be after start {start}")

    pfile = doc.get("parameter_file")
    parameter_file = (path.parent / pfile) if isinstance(pfile, str) else None
    if pfile is not None and not isinstance(pfile, str):
        problems.append(f"{at('parameter_file')}: expected a path string, got {pfile!r}")
    overrides = doc.get("parameters", {})
    if not isinstance(overrides, dict):
        problems.append(f"{at('parameters')}: expected a table of overrides")
        overrides = {}

    vehicles_doc = doc.get("vehicles", {})
    if not vehicles_doc and not doc.get("components"):
        problems.append(f"{at('vehicles')}: nothing to simulate: declare [vehicles.<name>] or [components.<name>]")
    names = list(vehicles_doc)
    vehicles = []
    for where, v in problems.tables(((f"vehicles.{n}", v) for n, v in vehicles_doc.items()), _VEHICLE_KEYS, at):
        name = where.removeprefix("vehicles.")
        ctl = v.get("controller")
        if ctl not in CONTROLLERS:
            problems.append(
                f"{at(where + '.controller')}: expected one of {list(CONTROLLERS)}, "
                f"got {ctl!r}{close_match(str(ctl), CONTROLLERS)}"
            )
        leader = v.get("leader")
        if ctl == "follower":
            if leader is None:
                problems.append(f"{at(where + '.leader')}: a follower names its leader")
            elif leader not in names or leader == name:
                problems.append(
                    f"{at(where + '.leader')}: {leader!r} is not another vehicle of the scenario"
                    f"{close_match(str(leader), names)}"
                )
        elif leader is not None:
            problems.append(f"{at(where + '.leader')}: only a follower has a leader")
        pos = v.get("position")
        if not (isinstance(pos, list) and len(pos) == 2):
            problems.append(f"{at(where + '.position')}: expected [X, Y] in m, got {pos!r}")
            pos = [math.nan, math.nan]
        pos = (
            _number(pos[0], at(where + ".position[0]"), problems),
            _number(pos[1], at(where + ".position[1]"), problems),
        )
        heading = _number(v.get("heading", 0.0), at(where + ".heading"), problems)
        driver = _table(v, "driver", at(where + ".driver"), problems)
        if driver and ctl != "leader_driver":
            problems.append(f"{at(where + '.driver')}: only a leader_driver has a driver schedule")
        kwargs = {}
        for key, value in driver.items():
            if key not in _DRIVER_KEYS:
                problems.append(f"{at(where + '.driver.' + key)}: unknown key{close_match(key, _DRIVER_KEYS)}")
            else:
                kwargs[_DRIVER_KEYS[key]] = value
        _check_driver(kwargs, at(where + ".driver"), problems)
        fmus = _table(v, "fmus", at(where + ".fmus"), problems)
        for slot, ref in fmus.items():
            if slot not in _SLOTS:
                problems.append(
                    f"{at(where + '.fmus.' + slot)}: unknown slot{close_match(slot, _SLOTS)}; slots are {list(_SLOTS)}"
                )
            elif not isinstance(ref, str):
                problems.append(f"{at(where + '.fmus.' + slot)}: expected a project FMU name or a path to a .fmu")
        slot_params = {}
        for slot, table in _table(v, "components", at(where + ".components"), problems).items():
            if not isinstance(table, dict):
                problems.append(f"{at(where + '.components.' + slot)}: expected a table")
                continue
            if slot not in _SLOTS:
                problems.append(f"{at(where + '.components.' + slot)}: unknown slot{close_match(slot, _SLOTS)}")
                continue
            for key in table:
                if key != "parameters":
                    problems.append(f"{at(where + '.components.' + slot + '.' + key)}: unknown key (only 'parameters')")
            slot_params[slot] = MappingProxyType(dict(table.get("parameters", {})))
        vehicles.append(
            VehicleEntry(
                name=name,
                controller=str(ctl),
                position=pos,
                heading=heading,
                leader=leader,
                parameters=MappingProxyType(dict(_table(v, "parameters", at(where + ".parameters"), problems))),
                driver=MappingProxyType(kwargs),
                fmus=MappingProxyType(dict(fmus)),
                slot_parameters=MappingProxyType(slot_params),
            )
        )

    components = []
    for where, c in problems.tables(
        ((f"components.{n}", c) for n, c in doc.get("components", {}).items()), _COMPONENT_KEYS, at
    ):
        name = where.removeprefix("components.")
        if not isinstance(c.get("fmu"), str):
            problems.append(f"{at(where + '.fmu')}: expected the path of the FMU (or a project FMU name)")
        mult = c.get("step_multiple", 1)
        if isinstance(mult, bool) or not isinstance(mult, int) or mult < 1:
            problems.append(f"{at(where + '.step_multiple')}: expected a positive integer, got {mult!r}")
        if name in vehicles_doc or any(name.startswith(f"{v}.") for v in vehicles_doc):
            problems.append(f"{at(where)}: name collides with the instances of a vehicle")
        indicators = c.get("switch_indicators", [])
        if not isinstance(indicators, list) or not all(isinstance(x, str) for x in indicators):
            problems.append(f"{at(where + '.switch_indicators')}: expected a list of output names, got {indicators!r}")
            indicators = []
        components.append(
            ComponentEntry(
                name=name,
                fmu=str(c.get("fmu")),
                parameters=MappingProxyType(dict(c.get("parameters", {}))),
                start_values=MappingProxyType(dict(c.get("start_values", {}))),
                step_multiple=mult if isinstance(mult, int) else 1,
                implementation=c.get("implementation"),
                tolerance=c.get("tolerance"),
                max_step=c.get("max_step"),
                switch_indicators=tuple(indicators),
            )
        )
    connections = []
    for i, c in enumerate(doc.get("connections", [])):
        where = f"connections[{i}]"
        if (
            not isinstance(c, dict)
            or set(c) != {"from", "to"}
            or not all(isinstance(c[k], str) for k in ("from", "to"))
        ):
            problems.append(f'{at(where)}: expected {{ from = "<instance>.<output>", to = "<instance>.<input>" }}')
            continue
        connections.append(ConnectionEntry(c["from"], c["to"], at(where)))
    events = []
    for i, e in enumerate(doc.get("events", [])):
        where = f"events[{i}]"
        if not isinstance(e, dict) or set(e) != {"time", "set", "value"}:
            problems.append(f'{at(where)}: expected {{ time = <s>, set = "<instance>.<variable>", value = ... }}')
            continue
        t = _number(e["time"], at(where + ".time"), problems)
        events.append(EventEntry(t, str(e["set"]), e["value"], at(where)))
    params: dict[str, dict] = {}
    if vehicles and isinstance(overrides, dict):  # the parameter problems in the same report
        try:
            params, more = vehicle_parameters(path, parameter_file, overrides, vehicles)
        except TraverseError as exc:  # the parameter file itself
            more = list(exc.problems)
        problems.extend(p for p in more if p not in problems)
    scenario = Scenario(
        path=path,
        start=start,
        stop=stop,
        output_interval=out_iv,
        step=step,
        algorithm=algorithm,
        parameter_file=parameter_file,
        parameters=MappingProxyType(dict(overrides)),
        vehicles=tuple(vehicles),
        components=tuple(components),
        connections=tuple(connections),
        events=tuple(events),
        bases=bases,
        tolerance=tolerance,
        vehicle_params=MappingProxyType(params),
    )
    return scenario, problems
