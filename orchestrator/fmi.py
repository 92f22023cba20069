"""FMI 2.0 co-simulation FMUs through FMPy: what a model description declares, and checked instances.

``read_fmu(path)`` parses an FMU's modelDescription.xml (with ``fmpy.read_model_description``) into an
immutable :class:`FmuInfo`: variables by name with their type, causality, variability, unit, start value
and, for outputs, the inputs they depend on directly; unit definitions by name. Anything that makes the
file unusable raises :class:`FmuLoadError` with a one-line reason naming the file.

:class:`Instance` is one instance of an FMU (``fmpy.fmi2.FMU2Slave`` underneath). Every FMI call checks its
status: discard, error and fatal raise :class:`FmuCallError` with the instance, the function, the status,
the simulation time and the instance's last log message. The hot path of a master goes through
:class:`ValueBatch` objects: value-reference and value arrays allocated once, passed to FMPy's ctypes
function pointers directly.

FMUs made with pythonfmu run inside this Python process and every instantiation puts the FMU's resources
folder on ``sys.path``; :class:`Extractions` unpacks each FMU file once, shares the folder between the
instances of that file, and removes the folders (and those ``sys.path`` entries) when closed.
"""
from __future__ import annotations

import ctypes
import itertools
import logging
import math
import os
import shutil
import sys
import tempfile
import weakref
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping, Sequence
from xml.etree import ElementTree

import fmpy
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CoSimulation,
    fmi2FMUstate,
    fmi2Integer,
    fmi2Real,
    fmi2String,
    fmi2ValueReference,
)
from fmpy.model_description import ValidationError, read_model_description

from .errors import FmuCallError, FmuLoadError, OrchestratorError, status_name

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
CALL_TYPES = ("Real", "Integer", "Boolean", "String")  # the four get/set families of FMI 2.0
_CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}
_LIB_SUFFIX = {"linux": ".so", "win": ".dll", "darwin": ".dylib"}
_LOG_LEVELS = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)


# ------------------------------------------------------------------------------------------------------
# model description


@dataclass(frozen=True)
class UnitDefinition:
    """One ``<Unit>``: value in SI base units = factor * value + offset, over ``BASE_UNITS`` exponents."""

    name: str
    exponents: tuple[int, ...] | None  # None: the unit has no <BaseUnit> (not convertible to anything else)
    factor: float = 1.0
    offset: float = 0.0

    def conversion_to(self, other: "UnitDefinition") -> tuple[float, float] | None:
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
    type: str  # "Real" | "Integer" | "Boolean" | "String" | "Enumeration"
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

    @property
    def call_type(self) -> str:
        """The FMI get/set family: Enumerations travel as Integers."""
        return "Integer" if self.type == "Enumeration" else self.type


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
    model_description: Any = field(default=None, repr=False, compare=False)  # fmpy's ModelDescription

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


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _parse_start(text: str | None, kind: str) -> Any:
    if text is None:
        return None
    try:
        if kind == "Real":
            return float(text)
        if kind in ("Integer", "Enumeration"):
            return int(text)
        if kind == "Boolean":
            return text.strip().lower() in ("true", "1")
    except ValueError:
        return text
    return text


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
    # Expanding a scenario reads each FMU once per instance and check; the description is immutable.
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, strict)
    if key not in _READ:
        _READ[key] = _read_fmu(path, strict)
    return _READ[key]


_READ: dict[tuple, "FmuInfo"] = {}


def _read_fmu(path: Path, strict: bool) -> FmuInfo:
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if "modelDescription.xml" not in names:
                raise FmuLoadError(path, "not an FMU: the archive has no modelDescription.xml")
            xml = zf.read("modelDescription.xml")
    except zipfile.BadZipFile:
        raise FmuLoadError(path, "not an FMU: not a zip archive") from None
    except OSError as exc:
        raise FmuLoadError(path, f"cannot be read ({_one_line(exc)})") from None
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise FmuLoadError(path, f"modelDescription.xml is not well-formed XML ({_one_line(exc)})") from None
    version = root.get("fmiVersion")
    if version is None:
        raise FmuLoadError(path, "modelDescription.xml has no fmiVersion attribute")
    if version != "2.0":
        major = version.split(".")[0]
        label = {"1": "an FMI 1.0", "3": "an FMI 3.0"}.get(major, f"an fmiVersion={version!r}")
        raise FmuLoadError(path, f"{label} FMU (fmiVersion=\"{version}\"): only FMI 2.0 co-simulation FMUs are supported")
    if root.find("CoSimulation") is None:
        kind = "a model-exchange-only FMU" if root.find("ModelExchange") is not None else "an FMU"
        raise FmuLoadError(path, f"{kind} without <CoSimulation>: only FMI 2.0 co-simulation FMUs are supported")
    problems: tuple[str, ...] = ()
    try:
        md = read_model_description(str(path), validate=True)
    except ValidationError as exc:
        found = [_one_line(p) for p in exc.problems] or ["(no detail)"]
        if strict:
            more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
            raise FmuLoadError(path, f"modelDescription.xml is not valid FMI 2.0: {found[0]}{more}") from None
        problems = tuple(found)
        try:
            md = read_model_description(str(path), validate=False)
        except Exception as exc2:  # noqa: BLE001 - fmpy raises bare Exceptions
            raise FmuLoadError(path, f"modelDescription.xml cannot be read: {_one_line(exc2)}") from None
        logging.getLogger("traverse.orchestrator").warning("%s: accepted despite %d validation problem(s): %s",
                                                           path, len(problems), "; ".join(problems))
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for malformed descriptions
        raise FmuLoadError(path, f"modelDescription.xml cannot be read: {_one_line(exc)}") from None
    return _info(path, md, names, problems)


def _info(path: Path, md, names: list[str], problems: tuple[str, ...]) -> FmuInfo:
    cs = md.coSimulation
    outputs = {u.variable.name: u for u in md.outputs}
    initial = {u.variable.name: u for u in md.initialUnknowns}
    variables: dict[str, Variable] = {}
    for sv in md.modelVariables:
        variability = sv.variability
        if variability == "continuous" and sv.type != "Real":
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
        unit = sv.unit if sv.type == "Real" else None
        if unit is None and sv.type == "Real" and sv.declaredType is not None:
            unit = sv.declaredType.unit
        variables[sv.name] = Variable(
            name=sv.name, value_reference=int(sv.valueReference), type=sv.type, causality=sv.causality,
            variability=variability, initial=sv.initial, unit=unit, start=_parse_start(sv.start, sv.type),
            description=sv.description or "", dependencies=deps, initial_dependencies=init_deps)
    units = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        if b is None:
            units[u.name] = UnitDefinition(u.name, None)
        else:
            units[u.name] = UnitDefinition(u.name, tuple(int(getattr(b, k)) for k in BASE_UNITS),
                                           float(b.factor), float(b.offset))
    ident = cs.modelIdentifier
    platforms = tuple(sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") == 2
                              and n.split("/")[2].rsplit(".", 1)[0] == ident}))
    return FmuInfo(
        path=path, fmi_version=md.fmiVersion, model_name=md.modelName or ident, model_identifier=ident,
        guid=md.guid or "", description=md.description or "", generation_tool=md.generationTool or "",
        variables=MappingProxyType(variables), units=MappingProxyType(units),
        can_handle_variable_step=bool(cs.canHandleVariableCommunicationStepSize),
        can_get_and_set_state=bool(cs.canGetAndSetFMUstate), can_serialize_state=bool(cs.canSerializeFMUstate),
        only_one_per_process=bool(cs.canBeInstantiatedOnlyOncePerProcess), platforms=platforms,
        problems=problems, model_description=md)


def current_platform() -> str:
    return fmpy.platform


# ------------------------------------------------------------------------------------------------------
# extraction


class Extractions:
    """Each FMU file unpacked once into its own temporary folder, shared by all its instances."""

    def __init__(self):
        self._dirs: dict[Path, Path] = {}

    def directory(self, info: FmuInfo) -> Path:
        key = info.path.resolve()
        if key not in self._dirs:
            target = Path(tempfile.mkdtemp(prefix=f"traverse_{info.model_identifier}_"))
            try:
                fmpy.extract(str(info.path), str(target))
                guid = ElementTree.parse(target / "modelDescription.xml").getroot().get("guid")
            except Exception as exc:  # noqa: BLE001 - zip and XML errors alike end the extraction
                shutil.rmtree(target, ignore_errors=True)
                raise FmuLoadError(info.path, f"cannot be extracted: {_one_line(exc)}") from None
            if guid != info.guid:
                shutil.rmtree(target, ignore_errors=True)
                raise FmuLoadError(info.path, f"changed since it was read (guid {info.guid} is now {guid})")
            self._dirs[key] = target
        return self._dirs[key]

    def close(self) -> None:
        """Remove the folders. Call only after every instance made from them has been freed."""
        for target in self._dirs.values():
            prefix = str(target)
            # pythonfmu put each FMU's resources folder on sys.path; the folders are about to disappear
            sys.path[:] = [p for p in sys.path if p != prefix and not p.startswith(prefix + os.sep)]
            shutil.rmtree(target, ignore_errors=True)
        self._dirs.clear()


# ------------------------------------------------------------------------------------------------------
# instances

# FMPy's native logger proxy (which formats the variadic FMI message) keeps ONE Python callback for the whole
# process, the last one registered: per-instance callbacks would all receive every instance's messages. So
# every instance registers the same dispatcher and tells itself apart by its componentEnvironment.
_BY_ENVIRONMENT: "weakref.WeakValueDictionary[int, Instance]" = weakref.WeakValueDictionary()
_ENVIRONMENT_IDS = itertools.count(1)


def _dispatch_log(env, instance_name, status, category, message) -> None:
    inst = _BY_ENVIRONMENT.get(env) if env else None
    if inst is not None:
        inst._log(status, category, message)
    else:
        name = instance_name.decode("utf-8", "replace") if instance_name else "?"
        text = message.decode("utf-8", "replace") if message else ""
        logging.getLogger(f"traverse.instance.{name}").log(
            _LOG_LEVELS[status] if 0 <= status < len(_LOG_LEVELS) else logging.ERROR, "%s", text)


_LOGGER_CALLBACK = fmi2CallbackLoggerTYPE(_dispatch_log)
_ALLOCATE = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
_FREE = fmi2CallbackFreeMemoryTYPE(fmpy.free)


class ValueBatch:
    """A typed get or set of a fixed list of value references, with the arrays allocated once.

    ``values`` is the ctypes array the call reads from (set) or writes into (get); ``__call__`` performs
    the call at simulation time ``t`` (for the error message) and raises on a failed status.
    """

    __slots__ = ("instance", "call", "type", "fn", "component", "vrs", "n", "values", "names")

    def __init__(self, instance: "Instance", direction: str, call_type: str, value_references: Sequence[int],
                 names: Sequence[str] = ()):
        self.instance = instance
        self.type = call_type
        self.call = f"fmi2{direction.capitalize()}{call_type}"
        self.fn = instance.function(self.call)
        self.component = instance.component
        self.n = len(value_references)
        self.vrs = (fmi2ValueReference * self.n)(*value_references)
        self.values = (_CTYPES[call_type] * self.n)()
        self.names = tuple(names)

    def __call__(self, t: float = math.nan) -> None:
        status = self.fn(self.component, self.vrs, self.n, self.values)
        if status > 1:
            raise self.instance.call_failed(self.call, status, t)


class FmuState:
    """An FMU state captured by ``Instance.get_state`` (free it with ``Instance.free_state``)."""

    __slots__ = ("handle",)

    def __init__(self, handle: fmi2FMUstate):
        self.handle = handle


class Instance:
    """One instance of an FMI 2.0 co-simulation FMU, every call status-checked.

    Lifecycle: ``instantiate`` -> ``setup_experiment`` -> ``enter_initialization_mode`` ->
    ``exit_initialization_mode`` -> ``do_step``... -> ``terminate`` -> ``free``. ``free`` may be called in
    any state (and more than once).
    """

    def __init__(self, info: FmuInfo, name: str, unzip_dir: str | Path):
        self.info = info
        self.name = name
        self.unzip_dir = Path(unzip_dir)
        self.logger = logging.getLogger(f"traverse.instance.{name}")
        self.last_message = ""
        self.last_status = 0
        self.time = math.nan  # the master's last time for this instance, for error messages
        self.component = None
        self._fmu: FMU2Slave | None = None
        self._callbacks = None
        self._environment = next(_ENVIRONMENT_IDS)
        self.freed = False

    # --- plumbing ------------------------------------------------------------------------------------
    def function(self, call: str):
        """FMPy's ctypes function pointer for an FMI function (argument types set, no status check)."""
        return self._fmu._functions[call]

    def call_failed(self, call: str, status: int | None, t: float) -> FmuCallError:
        self.last_status = status if status is not None else 3
        return FmuCallError(self.name, call, status, t, self.last_message, self.info.path)

    def _check(self, call: str, status: int, t: float | None = None) -> None:
        if status > 1:
            raise self.call_failed(call, status, self.time if t is None else t)
        if status == 1:
            self.logger.warning("%s returned warning at t = %r s%s", call, self.time if t is None else t,
                                f": {self.last_message}" if self.last_message else "")

    def _call(self, call: str, *args, t: float | None = None) -> None:
        self._check(call, self.function(call)(self.component, *args), t)

    def _log(self, status, category, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        self.last_message = text
        self.logger.log(_LOG_LEVELS[status] if 0 <= status < len(_LOG_LEVELS) else logging.ERROR, "[%s] %s",
                        category.decode("utf-8", "replace") if category else status_name(status), text)

    # --- lifecycle -----------------------------------------------------------------------------------
    def instantiate(self, *, visible: bool = False, logging_on: bool = True) -> None:
        """Load the shared library and create the instance.

        ``logging_on`` is FMI's debug-logging switch; pythonfmu FMUs pass nothing to the logger without it,
        not even their error messages, so it is on unless asked otherwise.
        """
        info = self.info
        if current_platform() not in info.platforms:
            have = ", ".join(info.platforms) or "none"
            raise FmuLoadError(info.path, f"no binary for platform {current_platform()} (has: {have})")
        try:
            self._fmu = FMU2Slave(guid=info.guid, unzipDirectory=str(self.unzip_dir),
                                  modelIdentifier=info.model_identifier, instanceName=self.name)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for library problems
            raise FmuLoadError(info.path, f"cannot load its shared library: {_one_line(exc)}") from None
        cb = fmi2CallbackFunctions()
        cb.logger = _LOGGER_CALLBACK
        cb.allocateMemory = _ALLOCATE
        cb.freeMemory = _FREE
        cb.componentEnvironment = self._environment
        _BY_ENVIRONMENT[self._environment] = self
        try:
            from fmpy.logging import addLoggerProxy

            # the FMI logger is variadic; FMPy's native proxy formats the message before Python sees it
            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # noqa: BLE001 - without the proxy, messages arrive unformatted
            self.logger.debug("FMPy's logger proxy is unavailable: log messages arrive unformatted")
        self._callbacks = cb
        resources = (self.unzip_dir / "resources").as_uri()
        component = self.function("fmi2Instantiate")(
            self.name.encode("utf-8"), fmi2CoSimulation, info.guid.encode("utf-8"), resources.encode("utf-8"),
            ctypes.byref(cb), 1 if visible else 0, 1 if logging_on else 0)
        if not component:
            self._fmu.freeLibrary()
            self._fmu = None
            raise self.call_failed("fmi2Instantiate", None, self.time)
        self.component = component
        self._fmu.component = component

    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self.time = start_time
        self._call("fmi2SetupExperiment", 0 if tolerance is None else 1, 0.0 if tolerance is None else tolerance,
                   start_time, 0 if stop_time is None else 1, 0.0 if stop_time is None else stop_time)

    def enter_initialization_mode(self) -> None:
        self._call("fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        self._call("fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float, no_set_prior: bool = True) -> None:
        self._check("fmi2DoStep", self.function("fmi2DoStep")(self.component, t, h, 1 if no_set_prior else 0), t)
        self.time = t + h

    def terminate(self) -> None:
        self._call("fmi2Terminate")

    def reset(self) -> None:
        self._call("fmi2Reset")

    def free(self) -> None:
        """Free the instance and unload its library reference (safe in any state, idempotent)."""
        if self.freed or self._fmu is None:
            self.freed = True
            return
        try:
            if self.component:
                self.function("fmi2FreeInstance")(self.component)
        finally:
            self.component = None
            self._fmu.freeLibrary()
            self._fmu = None
            self.freed = True
            _BY_ENVIRONMENT.pop(self._environment, None)

    # --- values --------------------------------------------------------------------------------------
    def batch(self, direction: str, call_type: str, value_references: Sequence[int],
              names: Sequence[str] = ()) -> ValueBatch:
        """A preallocated typed get ("get") or set ("set") of ``value_references``."""
        if direction not in ("get", "set") or call_type not in CALL_TYPES:
            raise OrchestratorError(f"batch: direction must be get/set and type one of {CALL_TYPES}")
        return ValueBatch(self, direction, call_type, value_references, names)

    def get(self, names: Iterable[str]) -> list[Any]:
        """Values of variables by name (one call per type; allocates: not for the step loop)."""
        names = list(names)
        out: list[Any] = [None] * len(names)
        for kind, items in self._by_type(names).items():
            b = self.batch("get", kind, [self.info.variables[n].value_reference for _, n in items])
            b(self.time)
            for j, (i, _) in enumerate(items):
                out[i] = decode_value(kind, b.values[j])
        return out

    def set(self, values: Mapping[str, Any]) -> None:
        """Set variables by name (one call per type; allocates: not for the step loop)."""
        names = list(values)
        for kind, items in self._by_type(names).items():
            b = self.batch("set", kind, [self.info.variables[n].value_reference for _, n in items])
            for j, (_, n) in enumerate(items):
                b.values[j] = encode_value(kind, values[n])
            b(self.time)

    def _by_type(self, names: list[str]) -> dict[str, list[tuple[int, str]]]:
        groups: dict[str, list[tuple[int, str]]] = {}
        for i, n in enumerate(names):
            groups.setdefault(self.info.variables[n].call_type, []).append((i, n))
        return groups

    # --- FMU state -----------------------------------------------------------------------------------
    def _require(self, flag: bool, what: str) -> None:
        if not flag:
            raise OrchestratorError(f"instance '{self.name}' ({self.info.path.name}): the FMU does not declare {what}")

    def state_functions(self) -> tuple:
        """FMPy's ctypes pointers of fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate, for a master that
        saves and restores states thousands of times (no checks per call: the caller checks the status)."""
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        return tuple(self.function(f) for f in ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate"))

    def get_state(self) -> FmuState:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        handle = fmi2FMUstate()
        self._call("fmi2GetFMUstate", ctypes.byref(handle))
        return FmuState(handle)

    def set_state(self, state: FmuState) -> None:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        self._call("fmi2SetFMUstate", state.handle)

    def free_state(self, state: FmuState) -> None:
        self._call("fmi2FreeFMUstate", ctypes.byref(state.handle))

    def serialize_state(self, state: FmuState) -> bytes:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        size = ctypes.c_size_t()
        self._call("fmi2SerializedFMUstateSize", state.handle, ctypes.byref(size))
        buf = ctypes.create_string_buffer(size.value)
        self._call("fmi2SerializeFMUstate", state.handle, buf, size)
        return buf.raw

    def deserialize_state(self, data: bytes) -> FmuState:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        handle = fmi2FMUstate()
        buf = ctypes.create_string_buffer(data, len(data))
        self._call("fmi2DeSerializeFMUstate", buf, len(data), ctypes.byref(handle))
        return FmuState(handle)


def encode_value(call_type: str, value: Any) -> Any:
    """A Python value as the ctypes array element of an FMI set of ``call_type``."""
    if call_type == "Real":
        return float(value)
    if call_type == "Integer":
        return int(value)
    if call_type == "Boolean":
        return 1 if value else 0
    return str(value).encode("utf-8")


def decode_value(call_type: str, value: Any) -> Any:
    if call_type == "Boolean":
        return bool(value)
    if call_type == "String":
        return value.decode("utf-8") if value is not None else ""
    return value
