"""What an FMU's modelDescription.xml declares (read with ``fmpy.read_model_description``).

``read_fmu(path)`` parses it into an immutable :class:`FmuInfo`: variables by name with their type,
causality, variability, unit, start value and, for outputs, the inputs they depend on directly; unit
definitions by name. Anything that makes the file unusable raises :class:`FmuLoadError` with a one-line
reason naming the file.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any
from xml.etree import ElementTree

import fmpy
from fmpy.model_description import ValidationError, read_model_description

from components.file_cache import FileCache

from ..errors import FmuLoadError

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
CALL_TYPES = ("Real", "Integer", "Boolean", "String")  # the four get/set families of FMI 2.0
# the get/set families of FMI 3.0 (an Enumeration travels as an Int64)
CALL_TYPES3 = (
    "Float32",
    "Float64",
    "Int8",
    "UInt8",
    "Int16",
    "UInt16",
    "Int32",
    "UInt32",
    "Int64",
    "UInt64",
    "Boolean",
    "String",
    "Binary",
)
ALL_CALL_TYPES = CALL_TYPES + tuple(t for t in CALL_TYPES3 if t not in CALL_TYPES)
# the master's kind of value for each declared type, of both versions: what it records, connects and converts
KINDS = {
    "Real": "Real",
    "Float32": "Real",
    "Float64": "Real",
    "Integer": "Integer",
    "Enumeration": "Integer",
    **{t: "Integer" for t in CALL_TYPES3 if "Int" in t},
    "Boolean": "Boolean",
    "String": "String",
    "Binary": "Binary",
}
# the values an integer type holds (FMI 2.0's Integer and Enumeration are 32-bit, FMI 3.0's Enumeration 64)
INTEGER_RANGES = {
    "Integer": (-(2**31), 2**31 - 1),
    **{
        f"{u}Int{b}": ((0, 2**b - 1) if u else (-(2 ** (b - 1)), 2 ** (b - 1) - 1))
        for b in (8, 16, 32, 64)
        for u in ("", "U")
    },
}
_LIB_SUFFIX = {"linux": ".so", "win": ".dll", "darwin": ".dylib"}

# ------------------------------------------------------------------------------------------------------
# model description


@dataclass(frozen=True)
class UnitDefinition:
    """One ``<Unit>``: value in SI base units = factor * value + offset, over ``BASE_UNITS`` exponents."""

    name: str
    exponents: tuple[int, ...] | None  # None: the unit has no <BaseUnit> (not convertible to anything else)
    factor: float = 1.0
    offset: float = 0.0

    def conversion_to(self, other: UnitDefinition) -> tuple[float, float] | None:
        """(gain, offset) with value_other = gain * value_self + offset, or None if incompatible."""
        if self.exponents is None or other.exponents is None or self.exponents != other.exponents:
            return None
        return self.factor / other.factor, (self.offset - other.offset) / other.factor

    def base_text(self) -> str:
        """The base units as text, e.g. 'rad.s-1' ('1' for dimensionless, '?' if undefined)."""
        if self.exponents is None:
            return "?"
        parts = [b if e == 1 else f"{b}{e}" for b, e in zip(BASE_UNITS, self.exponents) if e]
        return ".".join(parts) or "1"


@dataclass(frozen=True)
class Variable:
    """One ScalarVariable of a model description."""

    name: str
    value_reference: int
    type: str  # as declared: FMI 2.0 "Real" | "Integer" | "Boolean" | "String" | "Enumeration", FMI 3.0 "Float64"...
    causality: str
    variability: str
    initial: str | None
    unit: str | None
    start: Any
    description: str = ""
    # outputs: names of the variables they depend on directly (ModelStructure/Outputs); None when the
    # model description does not say, which FMI reads as "depends on every input"
    dependencies: tuple[str, ...] | None = None
    # outputs: the same during initialization (ModelStructure/InitialUnknowns, else as above)
    initial_dependencies: tuple[str, ...] | None = None
    # the declared range of a Real or Integer (FMI min/max, inclusive; from its declared type when the
    # variable does not say); None: unbounded that way
    min: float | None = None
    max: float | None = None
    fmi_version: str = "2.0"

    def out_of_range(self, value: float) -> str | None:
        """Why ``value`` is outside the declared range (None when inside, or undeclared)."""
        if self.min is not None and value < self.min:
            return f"{value!r} is below its declared min {self.min!r}"
        if self.max is not None and value > self.max:
            return f"{value!r} is above its declared max {self.max!r}"
        return None

    @property
    def call_type(self) -> str:
        """The FMI get/set family: Enumerations travel as Integers (FMI 2.0) or Int64 (FMI 3.0)."""
        if self.type == "Enumeration":
            return "Int64" if self.fmi_version.startswith("3") else "Integer"
        return self.type

    @property
    def kind(self) -> str:
        """The master's kind of value: "Real", "Integer", "Boolean", "String" or "Binary" (see KINDS)."""
        return KINDS.get(self.type, self.type)

    @property
    def value_range(self) -> tuple[int, int] | None:
        """The values an integer variable's type can hold (None for the other kinds)."""
        return INTEGER_RANGES.get(self.call_type)


@dataclass(frozen=True)
class FmuInfo:
    """What an FMU file declares, as far as a co-simulation master needs it."""

    path: Path
    fmi_version: str
    model_name: str
    model_identifier: str
    guid: str
    description: str
    generation_tool: str
    variables: Mapping[str, Variable]  # by name, in modelDescription order
    units: Mapping[str, UnitDefinition]
    can_handle_variable_step: bool
    can_get_and_set_state: bool
    can_serialize_state: bool
    only_one_per_process: bool
    platforms: tuple[str, ...]  # binaries/<platform>/<modelIdentifier>.<ext> present in the archive
    problems: tuple[str, ...] = ()  # validation problems accepted by a lenient read
    # the DefaultExperiment's tolerance: passed to the FMU's solver unless the run gives one (as FMPy does)
    default_tolerance: float | None = None
    model_description: Any = field(default=None, repr=False, compare=False)  # fmpy's ModelDescription
    # the kind of FMU this describes ("CoSimulation", or "ModelExchange": the master integrates it), and
    # those the file offers; with_interface gives the description of another one
    interface: str = "CoSimulation"
    interfaces: tuple[str, ...] = ("CoSimulation",)
    n_states: int = 0  # Model Exchange: continuous states and event indicators
    n_event_indicators: int = 0
    needs_completed_integrator_step: bool = False

    def with_interface(self, interface: str | None) -> FmuInfo:
        """This FMU as a co-simulation or a Model Exchange component (None: co-simulation if offered).
        Raises FmuLoadError naming what the file offers when it does not offer ``interface``."""
        interface = interface or self.interfaces[0]
        if interface == self.interface:
            return self
        if interface not in self.interfaces:
            raise FmuLoadError(self.path, f"no {interface} interface (the FMU offers {' and '.join(self.interfaces)})")
        return _view(self, interface)

    def _of(self, causality: str) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables.values() if v.causality == causality)

    @property
    def inputs(self) -> tuple[Variable, ...]:
        return self._of("input")

    @property
    def outputs(self) -> tuple[Variable, ...]:
        return self._of("output")

    @property
    def parameters(self) -> tuple[Variable, ...]:
        return self._of("parameter")

    def unit(self, name: str | None) -> UnitDefinition | None:
        return None if name is None else self.units.get(name)

    def feedthrough(self, output: str, initial: bool = False) -> tuple[str, ...]:
        """The inputs ``output`` depends on directly (every input when the FMU does not say)."""
        var = self.variables[output]
        deps = var.initial_dependencies if initial else var.dependencies
        inputs = [v.name for v in self.inputs]
        if deps is None:
            return tuple(inputs)
        known = set(inputs)
        return tuple(d for d in deps if d in known)


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _parse_start(text: str | None, declared: str) -> Any:
    if text is None:
        return None
    kind = KINDS.get(declared)
    try:
        if kind == "Real":
            return float(text)
        if kind == "Integer":
            return int(text)
        if kind == "Boolean":
            return text.strip().lower() in ("true", "1")
        if kind == "Binary":
            return bytes.fromhex(text.strip())
    except ValueError:
        return text
    return text


def _unsupported(path: Path, md) -> None:
    """FMI 3.0 features the master does not support, refused naming the first variable that uses one."""
    for sv in md.modelVariables:
        if sv.causality not in ("input", "output", "parameter", "structuralParameter"):
            continue
        if getattr(sv, "dimensions", None):
            raise FmuLoadError(
                path,
                f"variable {sv.name!r} is an array (FMI 3.0 <Dimension>): arrays are not supported, only scalar "
                f"variables",
            )
        if sv.type == "Clock":
            raise FmuLoadError(path, f"variable {sv.name!r} is a Clock: clocks are not supported")


def _dependency_names(unknown) -> tuple[str, ...] | None:
    if unknown is None or unknown.dependencies is None:
        return None
    return tuple(v.name for v in unknown.dependencies)


def read_fmu(path: str | Path, *, strict: bool = True) -> FmuInfo:
    """Read an FMI 2.0 co-simulation FMU's model description.

    ``strict=False`` accepts a model description that fails FMPy's validation (pythonfmu's own output,
    for one, leaves Integer variables 'continuous'); the problems are kept in ``FmuInfo.problems`` and
    logged as warnings.
    """
    path = Path(path)
    if not path.exists():
        raise FmuLoadError(path, "no such file")
    if path.is_dir():
        raise FmuLoadError(path, "is a directory, not an FMU file")
    if not path.is_file():  # zipfile would read /dev/zero until memory ran out
        raise FmuLoadError(path, "is a device or a pipe, not an FMU file")
    # Expanding a scenario reads each FMU once per instance and check, strictly and leniently; the
    # description is immutable, and one parse serves both (a strict read is a lenient one without problems).
    info = DESCRIPTIONS.get(path, _read_fmu)
    if info.problems:
        if strict:
            raise FmuLoadError(path, _not_valid(info.fmi_version, info.problems))
        ACCEPTED.get(path, lambda p: _warn_accepted(p, info.problems))
    return info


DESCRIPTIONS: FileCache[FmuInfo] = FileCache("FMU descriptions")
ACCEPTED: FileCache[None] = FileCache("FMU descriptions accepted despite validation problems (warned once)")


def _not_valid(version: str, problems: tuple[str, ...]) -> str:
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"modelDescription.xml is not valid FMI {version}: {problems[0]}{more}"


def _warn_accepted(path: Path, problems: tuple[str, ...]) -> None:
    logging.getLogger("traverse.orchestrator").warning(
        "%s: accepted despite %d validation problem(s): %s", path, len(problems), "; ".join(problems)
    )


def _read_fmu(path: Path) -> FmuInfo:
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if "modelDescription.xml" not in names:
                raise FmuLoadError(path, "not an FMU: the archive has no modelDescription.xml")
            xml = zf.read("modelDescription.xml")
    except zipfile.BadZipFile:
        raise FmuLoadError(path, "not an FMU: not a zip archive") from None
    except OSError as exc:
        raise FmuLoadError(path, f"cannot be read ({one_line(exc)})") from None
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise FmuLoadError(path, f"modelDescription.xml is not well-formed XML ({one_line(exc)})") from None
    version = root.get("fmiVersion")
    if version is None:
        raise FmuLoadError(path, "modelDescription.xml has no fmiVersion attribute")
    if version != "2.0" and not version.startswith("3."):
        label = "an FMI 1.0" if version.startswith("1") else f"an fmiVersion={version!r}"
        raise FmuLoadError(path, f'{label} FMU (fmiVersion="{version}"): FMI 2.0 and 3.0 FMUs are supported')
    if root.find("CoSimulation") is None and root.find("ModelExchange") is None:
        what = "a scheduled execution FMU" if root.find("ScheduledExecution") is not None else "an FMU"
        raise FmuLoadError(
            path,
            f"{what} without <CoSimulation> or <ModelExchange>: only co-simulation and Model Exchange FMUs "
            f"are supported",
        )
    problems: tuple[str, ...] = ()
    try:
        md = read_model_description(str(path), validate=True)
    except ValidationError as exc:
        problems = tuple(one_line(p) for p in exc.problems) or ("(no detail)",)
        try:
            md = read_model_description(str(path), validate=False)
        except Exception as exc2:  # noqa: BLE001 - fmpy raises bare Exceptions
            why = f"{_not_valid(version, problems)}; nor can it be read without validation: {one_line(exc2)}"
            raise FmuLoadError(path, why) from None
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for malformed descriptions
        raise FmuLoadError(path, f"modelDescription.xml cannot be read: {one_line(exc)}") from None
    return _info(path, md, names, problems)


def _bound(sv, which: str) -> float | None:
    """A number's ``min``/``max`` (the variable's own, else its declared type's), or None."""
    if KINDS.get(sv.type) not in ("Real", "Integer") or sv.type == "Enumeration":
        return None
    text = getattr(sv, which, None)
    if text is None and sv.declaredType is not None:
        text = getattr(sv.declaredType, which, None)
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None  # an unreadable bound bounds nothing (fmpy validate reports the file)
    return value if value is not None and math.isfinite(value) else None


def _info(path: Path, md, names: list[str], problems: tuple[str, ...]) -> FmuInfo:
    version = md.fmiVersion
    if version.startswith("3"):
        _unsupported(path, md)
    outputs = {u.variable.name: u for u in md.outputs}
    initial = {u.variable.name: u for u in md.initialUnknowns}
    variables: dict[str, Variable] = {}
    for sv in md.modelVariables:
        variability = sv.variability
        if variability == "continuous" and KINDS.get(sv.type) != "Real":
            variability = "discrete"  # only Reals can be continuous; lenient reads meet this in pythonfmu FMUs
        deps = init_deps = None
        if sv.causality == "output":
            deps = _dependency_names(outputs.get(sv.name))
            if sv.name in initial:
                init_deps = _dependency_names(initial[sv.name])
            elif sv.initial == "exact":
                init_deps = ()  # not an initial unknown: its value is its start value
            else:
                init_deps = deps
        real = KINDS.get(sv.type) == "Real"
        unit = getattr(sv, "unit", None) if real else None
        if unit is None and real and sv.declaredType is not None:
            unit = sv.declaredType.unit
        variables[sv.name] = Variable(
            name=sv.name,
            value_reference=int(sv.valueReference),
            type=sv.type,
            causality=sv.causality,
            variability=variability,
            initial=sv.initial,
            unit=unit,
            start=_parse_start(sv.start, sv.type),
            description=sv.description or "",
            dependencies=deps,
            initial_dependencies=init_deps,
            min=_bound(sv, "min"),
            max=_bound(sv, "max"),
            fmi_version=version,
        )
    units = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        if b is None:
            units[u.name] = UnitDefinition(u.name, None)
        else:
            units[u.name] = UnitDefinition(
                u.name, tuple(int(getattr(b, k)) for k in BASE_UNITS), float(b.factor), float(b.offset)
            )
    interfaces = tuple(
        k for k, part in (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange)) if part
    )
    info = FmuInfo(
        path=path,
        fmi_version=md.fmiVersion,
        model_name=md.modelName or "",
        model_identifier="",
        guid=md.guid or "",
        description=md.description or "",
        generation_tool=md.generationTool or "",
        variables=MappingProxyType(variables),
        units=MappingProxyType(units),
        can_handle_variable_step=False,
        can_get_and_set_state=False,
        can_serialize_state=False,
        only_one_per_process=False,
        platforms=(),
        problems=problems,
        default_tolerance=_tolerance(md),
        model_description=md,
        interface="",
        interfaces=interfaces,
        n_states=int(md.numberOfContinuousStates or 0),
        n_event_indicators=int(md.numberOfEventIndicators or 0),
    )
    return _view(info, interfaces[0], names)


def _view(info: FmuInfo, interface: str, names: list[str] | None = None) -> FmuInfo:
    """``info`` as its ``interface`` describes it: identifier, binaries and capabilities of that part."""
    md = info.model_description
    part = md.coSimulation if interface == "CoSimulation" else md.modelExchange
    ident = part.modelIdentifier
    if names is None:
        with zipfile.ZipFile(info.path) as zf:
            names = zf.namelist()
    platforms = tuple(
        sorted(
            {
                n.split("/")[1]
                for n in names
                if n.startswith("binaries/") and n.count("/") == 2 and n.split("/")[2].rsplit(".", 1)[0] == ident
            }
        )
    )
    me = interface == "ModelExchange"
    return dataclasses.replace(
        info,
        interface=interface,
        model_identifier=ident,
        model_name=md.modelName or ident,
        platforms=platforms,
        # a Model Exchange component steps whatever its step: the master integrates it
        can_handle_variable_step=True if me else bool(part.canHandleVariableCommunicationStepSize),
        can_get_and_set_state=bool(part.canGetAndSetFMUstate),
        can_serialize_state=bool(part.canSerializeFMUstate),
        only_one_per_process=bool(part.canBeInstantiatedOnlyOncePerProcess),
        needs_completed_integrator_step=bool(getattr(part, "needsCompletedIntegratorStep", False)) if me else False,
    )


def _tolerance(md) -> float | None:
    text = md.defaultExperiment.tolerance if md.defaultExperiment is not None else None
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) and value > 0 else None


def current_platform(fmi_version: str = "2.0") -> str:
    """The binaries folder this machine's libraries are in: FMI 2.0 says "linux64", FMI 3.0 "x86_64-linux"."""
    return fmpy.platform_tuple if fmi_version.startswith("3") else fmpy.platform
