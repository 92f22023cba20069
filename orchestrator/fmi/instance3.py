"""Instances of FMI 3.0 co-simulation FMUs, behind the same slave seam as FMI 2.0 (:mod:`.instance`).

A master sees the calls of :class:`~.instance.Instance`: ``batch`` -> a value batch whose ``fn(component,
vrs, n, values)`` returns a status, ``step_call`` -> a step whose ``fn(component, t, h, no_set_prior)``
returns one, ``state_store``, ``check`` and ``check_step``. FMI 3.0's calls differ in their arguments, so
here ``fn`` is a small closure over FMPy's ctypes function pointer:

* get/set pass ``nValues`` (scalars only: one value per reference), in the type's own ctypes array
  (Float32, Float64, Int8..UInt64, Boolean, String); Binary values are a Python list of ``bytes`` (the
  closure passes the sizes and pointers FMI wants); an Enumeration travels as an Int64;
* ``fmi3DoStep`` reports through out-arguments: ``terminateSimulation`` marks the instance as having ended
  the run (``ended_at``, read by the master at the communication point), ``eventHandlingNeeded`` is
  answered in event mode when the FMU has one (``fmi3EnterEventMode``, ``fmi3UpdateDiscreteStates`` until
  no update is needed, ``fmi3EnterStepMode``); without it the instance is made with
  ``eventModeUsed = false``. ``earlyReturnAllowed`` is false: every step reaches its end.
* there is no ``fmi3SetupExperiment``: start and stop go to ``fmi3EnterInitializationMode``; with event
  mode the FMU leaves initialization in event mode and is brought to step mode the same way.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Sequence
from typing import Any

from fmpy.fmi3 import (
    FMU3Slave,
    fmi3Binary,
    fmi3Boolean,
    fmi3Float32,
    fmi3Float64,
    fmi3FMUState,
    fmi3Int8,
    fmi3Int16,
    fmi3Int32,
    fmi3Int64,
    fmi3IntermediateUpdateCallback,
    fmi3LogMessageCallback,
    fmi3String,
    fmi3UInt8,
    fmi3UInt16,
    fmi3UInt32,
    fmi3UInt64,
    fmi3ValueReference,
)

from ..errors import OrchestratorError
from .description import CALL_TYPES3, FmuInfo
from .instance import _BY_ENVIRONMENT, Instance, StateStore, ValueBatch, _dispatch_log

_CTYPES3: dict[str, Any] = {
    "Float32": fmi3Float32,
    "Float64": fmi3Float64,
    "Int8": fmi3Int8,
    "UInt8": fmi3UInt8,
    "Int16": fmi3Int16,
    "UInt16": fmi3UInt16,
    "Int32": fmi3Int32,
    "UInt32": fmi3UInt32,
    "Int64": fmi3Int64,
    "UInt64": fmi3UInt64,
    "Boolean": fmi3Boolean,
    "String": fmi3String,
}


def _dispatch_log3(env, status, category, message) -> None:
    _dispatch_log(env, b"", status, category, message)


_LOG_CALLBACK3 = fmi3LogMessageCallback(_dispatch_log3)
_NO_INTERMEDIATE_UPDATE = fmi3IntermediateUpdateCallback()


class ValueBatch3(ValueBatch):
    """A typed get or set of fixed value references of an FMI 3.0 instance (see :class:`.instance.ValueBatch`:
    the same attributes; ``fn`` takes the FMI 2.0-shaped arguments)."""

    __slots__ = ()
    PREFIX = "fmi3"

    def _bind(self, raw: Any, direction: str) -> None:
        n = self.n
        if self.type != "Binary":
            self.values = (_CTYPES3[self.type] * n)()
            self.fn = lambda component, vrs, count, values: raw(component, vrs, count, values, count)
            return
        self.values = [b""] * n  # Binary: bytes in a list, which a get fills in place and a set reads
        sizes = (ctypes.c_size_t * n)()
        pointers = (fmi3Binary * n)()
        if direction == "get":

            def get(component, vrs, count, values) -> int:
                status = raw(component, vrs, count, sizes, pointers, count)
                if status <= 1:
                    values[:] = [ctypes.string_at(pointers[i], sizes[i]) for i in range(count)]
                return status

            self.fn = get
        else:

            def set_(component, vrs, count, values) -> int:
                buffers = [ctypes.create_string_buffer(bytes(v), max(1, len(v))) for v in values]
                for i, (v, b) in enumerate(zip(values, buffers, strict=True)):
                    sizes[i] = len(v)
                    pointers[i] = ctypes.cast(b, fmi3Binary)
                return raw(component, vrs, count, sizes, pointers, count)  # the buffers live until it returns

            self.fn = set_


class StepCall3:
    """A precompiled fmi3DoStep of one instance over ``h`` (see :class:`.instance.StepCall`)."""

    __slots__ = ("instance", "fn", "component", "h", "index")

    def __init__(self, instance: Instance3, h: float, index: int = -1):
        self.instance = instance
        self.fn = instance._do_step
        self.component = instance.component
        self.h = h
        self.index = index


class Instance3(Instance):
    """One instance of an FMI 3.0 co-simulation FMU, every call status-checked (lifecycle as
    :class:`.instance.Instance`; ``setup_experiment`` only records start and stop for
    ``enter_initialization_mode``)."""

    STATE_CALLS = (
        "fmi3GetFMUState",
        "fmi3SetFMUState",
        "fmi3FreeFMUState",
        "fmi3SerializedFMUStateSize",
        "fmi3SerializeFMUState",
        "fmi3DeserializeFMUState",
    )
    STATE_TYPE = fmi3FMUState
    STEP_CALL = "fmi3DoStep"
    FREE_CALL = "fmi3FreeInstance"

    def __init__(self, info: FmuInfo, name: str, unzip_dir):
        super().__init__(info, name, unzip_dir)
        cs = info.model_description.coSimulation if info.interface == "CoSimulation" else None
        self.event_mode = bool(getattr(cs, "hasEventMode", False))
        self._start = 0.0
        self._stop: float | None = None
        self._tolerance: float | None = None
        # fmi3DoStep's out-arguments, allocated once
        self._flags = [fmi3Boolean() for _ in range(3)]  # eventHandlingNeeded, terminateSimulation, earlyReturn
        self._raw_do_step: Any = None  # fmi3DoStep's function pointer, once instantiated
        self._last = fmi3Float64()
        self._refs = (*(ctypes.byref(f) for f in self._flags), ctypes.byref(self._last))
        # fmi3UpdateDiscreteStates's out-arguments
        self._update = [fmi3Boolean() for _ in range(5)]
        self._next_time = fmi3Float64()
        self._update_refs = (*(ctypes.byref(f) for f in self._update), ctypes.byref(self._next_time))

    def instantiate(self, *, visible: bool = False, logging_on: bool = True) -> None:
        info = self.info
        self._load(FMU3Slave)
        _BY_ENVIRONMENT[self._environment] = self
        resources = str(self.unzip_dir / "resources") + os.sep  # FMI 3.0: a path, not a URI

        def instantiate(event_mode: bool):
            return self.function("fmi3InstantiateCoSimulation")(
                self.name.encode("utf-8"),
                info.guid.encode("utf-8"),
                resources.encode("utf-8"),
                visible,
                logging_on,
                event_mode,
                False,  # earlyReturnAllowed
                (fmi3ValueReference * 0)(),
                0,
                ctypes.c_void_p(self._environment),
                _LOG_CALLBACK3,
                _NO_INTERMEDIATE_UPDATE,
            )

        component = instantiate(self.event_mode)
        if not component and self.event_mode:
            # an FMU that declares hasEventMode but refuses eventModeUsed (the Reference FMUs' Roberts):
            # run it without event mode, as FMPy does by default
            self.logger.info("refused eventModeUsed = true (%s); instantiated without event mode", self.last_message)
            self.event_mode = False
            self.error_logged = None
            component = instantiate(False)
        self._adopt(component, "fmi3InstantiateCoSimulation")
        self._raw_do_step = self.function("fmi3DoStep")  # looked up once: the step loop calls it

    def setup_experiment(
        self, start_time: float, stop_time: float | None = None, tolerance: float | None = None
    ) -> None:
        tolerance = self.info.default_tolerance if tolerance is None else tolerance
        self.time, self._start, self._stop, self._tolerance = start_time, start_time, stop_time, tolerance

    def enter_initialization_mode(self) -> None:
        self._call(
            "fmi3EnterInitializationMode",
            self._tolerance is not None,
            0.0 if self._tolerance is None else self._tolerance,
            self._start,
            self._stop is not None,
            0.0 if self._stop is None else self._stop,
        )

    def exit_initialization_mode(self) -> None:
        self._call("fmi3ExitInitializationMode")
        if self.event_mode:  # initialization ends in event mode: settle the discrete states, then step
            self._update_discrete_states(self._start)

    def _update_discrete_states(self, t: float) -> None:
        needs_update, terminate = self._update[0], self._update[1]
        needs_update.value = True
        while needs_update.value:
            self._call("fmi3UpdateDiscreteStates", *self._update_refs, t=t)
            if terminate.value:
                self.ended_at = t
                break
        self._call("fmi3EnterStepMode", t=t)

    def _do_step(self, component, t: float, h: float, no_set_prior: int) -> int:
        event, terminate, _ = self._flags
        status = self._raw_do_step(component, t, h, bool(no_set_prior), *self._refs)
        if status <= 1:
            if terminate.value:
                self.ended_at = t + h
            elif event.value and self.event_mode:
                self._call("fmi3EnterEventMode", t=t + h)
                self._update_discrete_states(t + h)
        return status

    def do_step(self, t: float, h: float, no_set_prior: bool = True) -> None:
        self.check_step(self._do_step(self.component, t, h, 1 if no_set_prior else 0), t)
        self.time = t + h

    def check_step(self, status: int, t: float) -> None:
        self.check(self.STEP_CALL, status, t)  # a request to end the run came in fmi3DoStep's arguments

    def terminate(self) -> None:
        self._call("fmi3Terminate")

    def reset(self) -> None:
        self._call("fmi3Reset")

    def batch(self, direction: str, call_type: str, value_references: Sequence[int], names: Sequence[str] = ()) -> Any:
        if direction not in ("get", "set") or call_type not in CALL_TYPES3:
            raise OrchestratorError(f"batch: direction must be get/set and type one of {CALL_TYPES3}")
        return ValueBatch3(self, direction, call_type, value_references, names)

    def step_call(self, h: float, index: int = -1) -> Any:
        return StepCall3(self, h, index)

    def state_store(self) -> StateStore:
        return StateStore(self)


def make_instance(
    info: FmuInfo, name: str, unzip_dir, *, tolerance: float | None = None, max_step: float | None = None
) -> Instance:
    """An instance of the FMU as ``info`` describes it: FMI 2.0 or 3.0, co-simulation or Model Exchange
    (integrated by the master with the solver's relative ``tolerance`` and ``max_step``,
    :mod:`.model_exchange`), the same seam. An FMU made with pythonfmu is called directly in this interpreter
    (:mod:`.direct`) unless ``TRAVERSE_PYTHON_FMUS=binary``."""
    from .direct import DirectInstance, called_directly, is_pythonfmu
    from .model_exchange import MeInstance, MeInstance3

    fmi3 = info.fmi_version.startswith("3")
    if info.interface == "ModelExchange":
        inst = (MeInstance3 if fmi3 else MeInstance)(info, name, unzip_dir)
        inst.tolerance, inst.max_step = tolerance, max_step
        return inst
    if called_directly(info) and is_pythonfmu(info, unzip_dir):
        return DirectInstance(info, name, unzip_dir)
    return (Instance3 if fmi3 else Instance)(info, name, unzip_dir)
