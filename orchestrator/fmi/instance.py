"""Instances of FMI 2.0 co-simulation FMUs (``fmpy.fmi2.FMU2Slave`` underneath), every call checked.

FMUs that end the run: a doStep that returns fmi2Discard with ``fmi2Terminated`` set (FMPy's reading) and
logged no error in that call is no failure; :meth:`Instance.check_step` records when (``ended_at``) and the
master ends the run at that communication point. One that logged an error fails, whatever its status.

Every FMI call checks its status through one function, :meth:`Instance.check`: a warning is logged, discard,
error and fatal raise :class:`FmuCallError` with the instance, the function, the status, the simulation time
and the instance's last log message. The hot path of a master goes through precompiled calls
(:class:`ValueBatch`, :class:`StepCall`, :class:`StateStore`): value-reference and value arrays allocated
once, FMPy's ctypes function pointers called directly, the status checked only when it is not OK.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import math
import weakref
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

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

from ..errors import FmuCallError, FmuLoadError, OrchestratorError, status_name
from .description import CALL_TYPES, KINDS, FmuInfo, current_platform, one_line

_CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}
_FMI2_LAST_SUCCESSFUL_TIME, _FMI2_TERMINATED = 2, 3  # fmi2StatusKind
_LOG_LEVELS = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)

# instances

# FMPy's native logger proxy (which formats the variadic FMI message) keeps ONE Python callback for the whole
# process, the last one registered: per-instance callbacks would all receive every instance's messages. So
# every instance registers the same dispatcher and tells itself apart by its componentEnvironment.
_BY_ENVIRONMENT: weakref.WeakValueDictionary[int, Instance] = weakref.WeakValueDictionary()
_ENVIRONMENT_IDS = itertools.count(1)


def _dispatch_log(env, instance_name, status, category, message) -> None:
    inst = _BY_ENVIRONMENT.get(env) if env else None
    if inst is not None:
        inst._log(status, category, message)
    else:
        name = instance_name.decode("utf-8", "replace") if instance_name else "?"
        text = message.decode("utf-8", "replace") if message else ""
        logging.getLogger(f"traverse.instance.{name}").log(
            _LOG_LEVELS[status] if 0 <= status < len(_LOG_LEVELS) else logging.ERROR, "%s", text
        )


_LOGGER_CALLBACK = fmi2CallbackLoggerTYPE(_dispatch_log)
_ALLOCATE = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
_FREE = fmi2CallbackFreeMemoryTYPE(fmpy.free)


class ValueBatch:
    """A typed get or set of a fixed list of value references, with the arrays allocated once.

    ``values`` is the ctypes array the call reads from (set) or writes into (get); ``__call__`` performs
    the call at simulation time ``t`` (for the error message) and raises on a failed status.
    """

    __slots__ = ("instance", "call", "type", "fn", "component", "vrs", "n", "values", "names")
    PREFIX = "fmi2"

    def __init__(
        self,
        instance: Instance,
        direction: str,
        call_type: str,
        value_references: Sequence[int],
        names: Sequence[str] = (),
    ):
        self.instance = instance
        self.type = call_type
        self.call = f"{self.PREFIX}{direction.capitalize()}{call_type}"
        self.component = instance.component
        self.n = len(value_references)
        self.vrs = (fmi2ValueReference * self.n)(*value_references)  # fmi3ValueReference is the same c_uint
        self.names = tuple(names)
        self._bind(instance.function(self.call), direction)

    def _bind(self, raw: Any, direction: str) -> None:
        """``fn`` and ``values`` over FMPy's function pointer ``raw`` (FMI 2.0: the pointer itself)."""
        self.fn = raw
        self.values = (_CTYPES[self.type] * self.n)()

    def __call__(self, t: float = math.nan) -> None:
        status = self.fn(self.component, self.vrs, self.n, self.values)
        if status:
            self.instance.check(self.call, status, t)


class StepCall:
    """A precompiled fmi2DoStep of one instance over a fixed step ``h`` (seconds).

    ``fn(component, t, h, no_set_prior)`` is the raw call for a master's loop, which checks the status it
    returns through ``instance.check`` when it is not 0 and counts it under ``index``.
    """

    __slots__ = ("instance", "fn", "component", "h", "index")

    def __init__(self, instance: Instance, h: float, index: int = -1):
        self.instance = instance
        self.fn = instance.function("fmi2DoStep")
        self.component = instance.component
        self.h = h
        self.index = index  # the master's number for the component (its counters)


class StateStore:
    """Save, restore and free the FMU states of one instance through the raw FMI functions: for a master
    that does it thousands of times (an iterated step). Each call checks its status."""

    __slots__ = ("instance", "component", "_get", "_set", "_free", "_names", "_handle_type")

    def __init__(self, instance: Instance):
        instance._require(instance.info.can_get_and_set_state, "canGetAndSetFMUstate")
        self.instance = instance
        self.component = instance.component
        self._names = instance.STATE_CALLS
        self._get, self._set, self._free = (instance.function(f) for f in self._names[:3])
        self._handle_type = instance.STATE_TYPE

    def save(self, t: float) -> Any:
        handle = self._handle_type()
        status = self._get(self.component, ctypes.byref(handle))
        if status:
            self.instance.check(self._names[0], status, t)
        return handle

    def restore(self, handle: Any, t: float) -> None:
        status = self._set(self.component, handle)  # the inputs too: every input is back at its saved value
        if status:
            self.instance.check(self._names[1], status, t)
        self.instance.error_logged = None  # the trial that logged it (or asked to end the run) is undone
        self.instance.ended_at = None

    def free(self, handle: Any) -> None:
        self._free(self.component, ctypes.byref(handle))


class FmuState:
    """An FMU state captured by ``Instance.get_state`` (free it with ``Instance.free_state``)."""

    __slots__ = ("handle",)

    def __init__(self, handle: fmi2FMUstate):
        self.handle = handle


class HeldMessages:
    """What the FMUs of an iterated coupling group log while their master evaluates trials of a step.

    A trial evaluation steps the members under a guess of the coupling values, and the master rejects most
    guesses and restores the members' states: what an FMU said about a rejected guess (a refused step, a
    value out of range under a wild torque) describes nothing the run keeps. So, while ``active``, the
    members' messages wait here; the master says them at the FMU's own level for the evaluation it keeps
    (``say``), and at DEBUG, marked as a rejected trial's, for the others (``dismiss``). Shared by a group's
    instances (``Instance.held_messages``); what each message updates at once (``last_message``, ``error_logged``) is
    not held back."""

    __slots__ = ("active", "messages")

    def __init__(self) -> None:
        self.active = False
        self.messages: list[tuple[logging.Logger, int, str, str]] = []  # logger, level, category, text

    def say(self) -> None:
        """Log the held messages as the FMUs gave them, and hold no more."""
        for logger, level, category, text in self.messages:
            logger.log(level, "[%s] %s", category, text)
        self.messages.clear()

    def dismiss(self) -> None:
        """Log the held messages at DEBUG, as what the FMUs said about a rejected trial evaluation."""
        for logger, level, category, text in self.messages:
            logger.debug(
                "[%s] %s (in a trial evaluation the master rejected: was %s)",
                category,
                text,
                logging.getLevelName(level),
            )
        self.messages.clear()


_V = TypeVar("_V")


class _RaisesAttention(Generic[_V]):
    """An instance attribute whose every value but None raises the instance's ``attention`` flag."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.slot = "_" + name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:  # _V | None on an instance
        return self if obj is None else getattr(obj, self.slot)

    def __set__(self, obj: Any, value: _V | None) -> None:
        setattr(obj, self.slot, value)
        if value is not None:
            obj.attention[0] = True


class Instance:
    """One instance of an FMI 2.0 co-simulation FMU, every call status-checked.

    Lifecycle: ``instantiate`` -> ``setup_experiment`` -> ``enter_initialization_mode`` ->
    ``exit_initialization_mode`` -> ``do_step``... -> ``terminate`` -> ``free``. ``free`` may be called in
    any state (and more than once). ``ended_at`` is the time at which the FMU asked to end the run (None
    while it has not).
    """

    # get, set, free, serialized size, serialize, deserialize
    STATE_CALLS: tuple[str, ...] = (
        "fmi2GetFMUstate",
        "fmi2SetFMUstate",
        "fmi2FreeFMUstate",
        "fmi2SerializedFMUstateSize",
        "fmi2SerializeFMUstate",
        "fmi2DeSerializeFMUstate",
    )
    STATE_TYPE: Any = fmi2FMUstate
    STEP_CALL = "fmi2DoStep"
    FREE_CALL = "fmi2FreeInstance"
    FMU_CLASS: Any = FMU2Slave  # FMPy's class over the library, and fmi2Instantiate's fmuType
    BATCH: type[ValueBatch] = ValueBatch
    INTERFACE_TYPE = fmi2CoSimulation

    def __init__(self, info: FmuInfo, name: str, unzip_dir: str | Path):
        self.info = info
        self.name = name
        self.unzip_dir = Path(unzip_dir)
        self.logger = logging.getLogger(f"traverse.instance.{name}")
        self.last_message = ""
        self.last_status = 0
        # Raised (attention[0] = True) whenever error_logged or ended_at is set, so that a communication
        # point looks at its instances only then; a simulation shares one list among its instances.
        self.attention: list[bool] = [False]
        # the last error-level message the FMU logged since the last communication point (or restored
        # state): a step that logged an error is a failure, whatever status carried it
        self.error_logged = None
        self.time = math.nan  # the master's last time for this instance, for error messages
        self.ended_at = None
        self.component: Any = None  # the FMU's fmi2Component (a direct instance: its Slave)
        self._fmu: FMU2Slave | None = None
        self._callbacks = None
        self._environment = next(_ENVIRONMENT_IDS)
        self.freed = False
        self.held_messages: HeldMessages | None = None  # set by an iterated master for the members of a group

    error_logged = _RaisesAttention[str]()
    ended_at = _RaisesAttention[float]()

    # --- plumbing ------------------------------------------------------------------------------------
    def function(self, call: str):
        """FMPy's ctypes function pointer for an FMI function (argument types set, no status check)."""
        if self._fmu is None:
            raise OrchestratorError(f"instance '{self.name}': {call} before fmi2Instantiate (or after it was freed)")
        return self._fmu._functions[call]

    def check_logged(self, t: float) -> None:
        """At a communication point: raise FmuCallError if the FMU logged an error since the last one,
        even if every call returned OK or warning (the convention: an error logged is a failure)."""
        if self.error_logged is not None:
            text, self.error_logged = self.error_logged, None
            raise FmuCallError(
                self.name, "fmi2DoStep", 3, t, f"logged an error although its calls returned OK: {text}", self.info.path
            )

    def call_failed(self, call: str, status: int | None, t: float) -> FmuCallError:
        self.last_status = status if status is not None else 3
        return FmuCallError(self.name, call, status, t, self.last_message, self.info.path)

    def check(self, call: str, status: int, t: float | None = None) -> None:
        """The one status check of every call: OK passes, a warning is logged (with the FMU's last
        message), discard, error and fatal raise :class:`FmuCallError`. Hot paths call it only when the
        status is not OK."""
        if status > 1:
            raise self.call_failed(call, status, self.time if t is None else t)
        if status == 1:
            self.logger.warning(
                "%s returned warning at t = %r s%s",
                call,
                self.time if t is None else t,
                f": {self.last_message}" if self.last_message else "",
            )

    def check_step(self, status: int, t: float) -> None:
        """The status check of a doStep from ``t``: a request to end the run (fmi2Discard with
        fmi2Terminated, no error logged) sets ``ended_at``; anything else goes through :meth:`check`."""
        if status == 2 and self.error_logged is None and self._terminated():
            last = fmi2Real()
            got = self.function("fmi2GetRealStatus")(self.component, _FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(last))
            self.ended_at = last.value if got == 0 and math.isfinite(last.value) else t
            return
        self.check(self.STEP_CALL, status, t)

    def _terminated(self) -> bool:
        flag = fmi2Boolean()
        try:
            status = self.function("fmi2GetBooleanStatus")(self.component, _FMI2_TERMINATED, ctypes.byref(flag))
        except KeyError:  # an FMU without the function cannot say
            return False
        return status == 0 and bool(flag.value)

    def _call(self, call: str, *args, t: float | None = None) -> None:
        self.check(call, self.function(call)(self.component, *args), t)

    def _log(self, status, category, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        self.last_message = text
        if status >= 3:  # fmi2Error, fmi2Fatal
            self.error_logged = text
        level = _LOG_LEVELS[status] if 0 <= status < len(_LOG_LEVELS) else logging.ERROR
        kind = category.decode("utf-8", "replace") if category else status_name(status)
        held = self.held_messages
        if held is not None and held.active:
            held.messages.append((self.logger, level, kind, text))
        else:
            self.logger.log(level, "[%s] %s", kind, text)

    # --- lifecycle -----------------------------------------------------------------------------------
    def instantiate(self, *, visible: bool = False, logging_on: bool = True) -> None:
        """Load the shared library and create the instance.

        ``logging_on`` is FMI's debug-logging switch; pythonfmu FMUs pass nothing to the logger without it,
        not even their error messages, so it is on unless asked otherwise.
        """
        info = self.info
        self._load(self.FMU_CLASS)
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
            self.name.encode("utf-8"),
            self.INTERFACE_TYPE,
            info.guid.encode("utf-8"),
            resources.encode("utf-8"),
            ctypes.byref(cb),
            1 if visible else 0,
            1 if logging_on else 0,
        )
        self._adopt(component, "fmi2Instantiate")

    def _load(self, fmu_class: Any) -> None:
        """Load the shared library (an FMPy FMU class over the binary of this platform)."""
        info = self.info
        platform = current_platform(info.fmi_version)
        if platform not in info.platforms:
            have = ", ".join(info.platforms) or "none"
            raise FmuLoadError(info.path, f"no binary for platform {platform} (has: {have})")
        try:
            self._fmu = fmu_class(
                guid=info.guid,
                unzipDirectory=str(self.unzip_dir),
                modelIdentifier=info.model_identifier,
                instanceName=self.name,
            )
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for library problems
            raise FmuLoadError(info.path, f"cannot load its shared library: {one_line(exc)}") from None

    def _adopt(self, component: Any, call: str) -> None:
        """Keep the instance an instantiation returned (NULL: unload the library and fail)."""
        if not component:
            assert self._fmu is not None
            self._fmu.freeLibrary()
            self._fmu = None
            raise self.call_failed(call, None, self.time)
        self.component = component
        assert self._fmu is not None
        self._fmu.component = component

    def setup_experiment(
        self, start_time: float, stop_time: float | None = None, tolerance: float | None = None
    ) -> None:
        """``tolerance`` None: the FMU's DefaultExperiment tolerance, if it declares one."""
        self.time = start_time
        tolerance = self.info.default_tolerance if tolerance is None else tolerance
        self._call(
            "fmi2SetupExperiment",
            0 if tolerance is None else 1,
            0.0 if tolerance is None else tolerance,
            start_time,
            0 if stop_time is None else 1,
            0.0 if stop_time is None else stop_time,
        )

    def enter_initialization_mode(self) -> None:
        self._call("fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        self._call("fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float, no_set_prior: bool = True) -> None:
        self.check_step(self.function("fmi2DoStep")(self.component, t, h, 1 if no_set_prior else 0), t)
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
                self.function(self.FREE_CALL)(self.component)
        finally:
            self.component = None
            self._fmu.freeLibrary()
            self._fmu = None
            self.freed = True
            _BY_ENVIRONMENT.pop(self._environment, None)

    # --- values --------------------------------------------------------------------------------------
    def batch(
        self, direction: str, call_type: str, value_references: Sequence[int], names: Sequence[str] = ()
    ) -> ValueBatch:
        """A preallocated typed get ("get") or set ("set") of ``value_references``."""
        if direction not in ("get", "set") or call_type not in CALL_TYPES:
            raise OrchestratorError(f"batch: direction must be get/set and type one of {CALL_TYPES}")
        return self.BATCH(self, direction, call_type, value_references, names)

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

    def state_store(self) -> StateStore:
        """Precompiled state save/restore for a master's loop (see :class:`StateStore`)."""
        return StateStore(self)

    def step_call(self, h: float, index: int = -1) -> StepCall:
        """A precompiled fmi2DoStep over ``h`` (see :class:`StepCall`)."""
        return StepCall(self, h, index)

    def get_state(self) -> FmuState:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        handle = self.STATE_TYPE()
        self._call(self.STATE_CALLS[0], ctypes.byref(handle))
        return FmuState(handle)

    def set_state(self, state: FmuState) -> None:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        self._call(self.STATE_CALLS[1], state.handle)

    def free_state(self, state: FmuState) -> None:
        self._call(self.STATE_CALLS[2], ctypes.byref(state.handle))

    def serialize_state(self, state: FmuState) -> bytes:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        size = ctypes.c_size_t()
        self._call(self.STATE_CALLS[3], state.handle, ctypes.byref(size))
        buf = ctypes.create_string_buffer(size.value)
        self._call(self.STATE_CALLS[4], state.handle, buf, size)
        return buf.raw

    def deserialize_state(self, data: bytes) -> FmuState:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        handle = self.STATE_TYPE()
        buf = ctypes.create_string_buffer(data, len(data))
        self._call(self.STATE_CALLS[5], buf, len(data), ctypes.byref(handle))
        return FmuState(handle)


def encode_value(call_type: str, value: Any) -> Any:
    """A Python value as the element of an FMI set of ``call_type`` (FMI 2.0 or 3.0 family)."""
    kind = KINDS.get(call_type)
    if kind == "Real":
        return float(value)
    if kind == "Integer":
        return int(value)
    if call_type == "Boolean":
        return bool(value)  # 1/0 for FMI 2.0's int, True/False for FMI 3.0's bool
    if call_type == "Binary":
        return bytes.fromhex(value) if isinstance(value, str) else bytes(value)
    return str(value).encode("utf-8")


def decode_value(call_type: str, value: Any) -> Any:
    if call_type == "Boolean":
        return bool(value)
    if call_type == "String":
        return value.decode("utf-8") if value is not None else ""
    return value
