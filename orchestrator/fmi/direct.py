"""FMUs made with pythonfmu, called in this interpreter without their shared library: the same seam.

A pythonfmu FMU's binary is a C++ bridge that runs the FMU's Python slave class in the host's interpreter:
every FMI call takes the interpreter lock, builds Python lists of the value references and values, calls
the slave's method, converts the result back and forwards the slave's queued log messages, which costs
about 2 us a call (``benchmarks/bench_direct.py``; the paper run makes some 300,000 calls). A
:class:`DirectInstance` does what the bridge does (``src/pythonfmu/PySlaveInstance.cpp`` and ``fmi2.cpp``
of pythonfmu 0.7) in Python:

* instantiation: the FMU's ``resources`` folder goes first on ``sys.path``, the module named in
  ``resources/slavemodule.txt`` is imported, and its class deepest below ``Fmi2Slave`` is constructed with
  ``instance_name``, ``resources`` and ``visible``;
* gets and sets pass the slave a list of value references; values travel through the same ctypes arrays
  as the binary's, so a value is converted exactly as the bridge converts it (``PyFloat_AsDouble`` on a
  get, a fresh list of Python floats on a set; Booleans by truth value);
* a doStep whose slave returns false is fmi2Discard with the terminated flag set, as in the binary;
  fmi2GetRealStatus' last successful time likewise;
* FMU states are the slave's own objects (``_get_fmu_state``), serialized by the class's
  ``_fmu_state_to_bytes``;
* the slave's log queue is forwarded after every call, only with logging on (the binary's debug-logging
  switch), the category as given;
* an exception out of the slave is what the bridge makes of one: fmi2Fatal, with "Fatal py exception
  encountered" and the exception logged; the instance refuses every call after it (the bridge has dropped
  its slave by then).

Differences, on purpose: a log message reaches the host verbatim (FMPy's logger proxy reads the binary's
as a printf format), and an FMU without a binary for this platform runs. ``TRAVERSE_PYTHON_FMUS=binary``
(or ``traverse run --python-fmus binary``) calls every FMU through its binary instead; the paper
scenario's results are byte-identical either way (``tests/test_direct.py``).
"""

from __future__ import annotations

import importlib
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import OrchestratorError
from .description import FmuInfo
from .instance import _CTYPES, FmuState, Instance, StateStore, ValueBatch

MODES = ("direct", "binary")
ENVIRONMENT = "TRAVERSE_PYTHON_FMUS"  # read at each instantiation, so that worker processes inherit it
_FATAL, _DISCARD = 4, 2
_GET_STATE, _SET_STATE = "[_get_fmu_state] PyObject_CallMethod", "[_set_fmu_state] PyObject_CallMethod"


def python_fmus_mode() -> str:
    """How FMUs made with pythonfmu are called: "direct" (the default) or "binary" (``TRAVERSE_PYTHON_FMUS``)."""
    mode = os.environ.get(ENVIRONMENT, "direct") or "direct"
    if mode not in MODES:
        raise OrchestratorError(f"environment variable {ENVIRONMENT}={mode!r}: expected one of {', '.join(MODES)}")
    return mode


def called_directly(info: FmuInfo) -> bool:
    """Whether a run calls this FMU directly: an FMI 2.0 co-simulation FMU made with pythonfmu, unless
    ``TRAVERSE_PYTHON_FMUS=binary``."""
    return (
        info.fmi_version.startswith("2")
        and info.interface == "CoSimulation"
        and info.generation_tool.startswith("PythonFMU")
        and python_fmus_mode() == "direct"
    )


def is_pythonfmu(info: FmuInfo, unzip_dir: str | Path) -> bool:
    """Whether an extracted FMU is an FMI 2.0 co-simulation FMU made with pythonfmu (its generation tool and
    the slave module its binary would load)."""
    return (
        info.fmi_version.startswith("2")
        and info.interface == "CoSimulation"
        and info.generation_tool.startswith("PythonFMU")
        and (Path(unzip_dir) / "resources" / "slavemodule.txt").is_file()
    )


class Slave:
    """What the binary's fmi2Component holds: the slave object, its log queue and status flags."""

    __slots__ = ("instance", "obj", "queue", "logging_on", "last_successful_time", "terminated", "dead")

    def __init__(self, instance: DirectInstance, obj: Any, logging_on: bool):
        self.instance = instance
        self.logging_on = logging_on
        self.last_successful_time = math.nan
        self.terminated = False
        self.dead: str | None = None  # the call whose exception ended the slave
        self.adopt(obj)

    def adopt(self, obj: Any) -> None:
        self.obj = obj
        self.queue = obj._get_log_queue()
        if self.logging_on and hasattr(obj, "log_forwarded"):  # a Traverse skin: its Python logger would repeat it
            obj.log_forwarded = True

    def flush(self) -> None:
        """Forward the slave's queued messages to the host's logger, as the bridge does after each call."""
        queue = self.queue
        if self.logging_on:
            log = self.instance._log
            for m in list(queue):
                log(int(m.status), str(m.category or "").encode("utf-8") or None, str(m.msg).encode("utf-8"))
        del queue[:]

    def fail(self, what: str, exc: BaseException) -> int:
        """The bridge's reading of an exception out of the slave: its queued messages, then the fatal one;
        the slave is gone."""
        if self.queue:
            self.flush()
        self.dead = what
        self.instance._log(_FATAL, None, f"Fatal py exception encountered: {what}\n{exc!r}".encode())
        return _FATAL

    def refused(self, call: str) -> int:
        self.instance._log(_FATAL, None, f"{call} refused: the slave failed in {self.dead} before".encode())
        return _FATAL


def _guarded(what: str, body: Callable[..., int | None]) -> Callable[..., int]:
    """An FMI function over the slave: ``body(slave, *args)`` does the work and returns a status (None: OK);
    an exception out of it is fatal. (The hot calls below write this out: one Python frame, not two.)"""

    def call(slave: Slave, *args) -> int:
        if slave.dead is not None:
            return slave.refused(what)
        try:
            status = body(slave, *args)
        except Exception as exc:  # noqa: BLE001 - any exception out of the slave is the bridge's fatal
            return slave.fail(what, exc)
        if slave.queue:
            slave.flush()
        return status or 0

    return call


def _value_call(direction: str, kind: str, bound: Callable[..., Any] | None = None) -> Callable[..., int]:
    """fmi2Get<kind> or fmi2Set<kind> over the slave's get_<kind> or set_<kind>; for Real and Integer,
    ``bound`` is that call for one fixed list of value references (``bound_get``/``bound_set`` of
    Traverse's skin, :class:`DirectValueBatch`), which then goes without the value references."""
    method = f"{direction}_{kind.lower()}"
    what = f"[{direction}{kind}] PyObject_CallMethod"
    get = direction == "get"
    if kind in ("Boolean", "String"):  # converted as the bridge does: by truth value, from and to UTF-8
        convert: Callable[[Any], Any]
        if get:
            convert = (lambda v: 1 if v else 0) if kind == "Boolean" else (lambda v: str(v).encode("utf-8"))
        else:
            convert = bool if kind == "Boolean" else (lambda v: None if v is None else v.decode("utf-8"))

        def body(slave: Slave, vrs, n, values) -> None:
            if not get:
                getattr(slave.obj, method)(vrs, [convert(v) for v in values[:n]])
                return
            got = getattr(slave.obj, method)(vrs)
            if len(got) != n:
                raise ValueError(f"returned {len(got)} values for {n} value references")
            values[:] = [convert(v) for v in got]

        return _guarded(what, body)

    # Real and Integer: _guarded written out, one Python frame instead of two on the exchange's hot path
    def call(slave: Slave, vrs, n, values) -> int:
        if slave.dead is not None:
            return slave.refused(what)
        try:
            if bound is not None:
                if get:
                    values[:] = bound()
                else:
                    bound(values[:n])
            elif get:
                values[:] = getattr(slave.obj, method)(vrs)  # ctypes converts as the bridge does; length checked
            else:
                getattr(slave.obj, method)(vrs, values[:n])  # a fresh list of Python numbers, as the bridge's
        except Exception as exc:  # noqa: BLE001
            return slave.fail(what, exc)
        if slave.queue:
            slave.flush()
        return 0

    return call


def _do_step(slave: Slave, t: float, h: float, no_set_prior: int) -> int:
    what = "[doStep] PyObject_CallMethod"
    if slave.dead is not None:
        return slave.refused(what)
    try:
        ok = slave.obj.do_step(t, h)
    except Exception as exc:  # noqa: BLE001
        return slave.fail(what, exc)
    if slave.queue:
        slave.flush()
    if ok:
        slave.last_successful_time = t + h
        return 0
    slave.last_successful_time = t
    slave.terminated = True  # what the binary does with a slave's false: discard, asking to terminate
    return _DISCARD


def _setup(slave: Slave, tolerance_defined, tolerance, start, stop_defined, stop) -> None:
    slave.obj.setup_experiment(start, stop if stop_defined else None, tolerance if tolerance_defined else None)


def _reset(slave: Slave) -> None:
    slave.adopt(slave.instance._construct())  # the binary makes a new slave object


def _method(name: str) -> Callable[[Slave], None]:
    def body(slave: Slave) -> None:
        getattr(slave.obj, name)()  # what it returns is no status (the binary ignores it too)

    return body


FUNCTIONS: dict[str, Callable[..., int]] = {
    "fmi2SetupExperiment": _guarded("[setupExperiment] PyObject_CallMethod", _setup),
    "fmi2EnterInitializationMode": _guarded(
        "[enterInitializationMode] PyObject_CallMethod", _method("enter_initialization_mode")
    ),
    "fmi2ExitInitializationMode": _guarded(
        "[exitInitializationMode] PyObject_CallMethod", _method("exit_initialization_mode")
    ),
    "fmi2DoStep": _do_step,
    "fmi2Terminate": _guarded("[terminate] PyObject_CallMethod", _method("terminate")),
    "fmi2Reset": _guarded("[initialize] PyObject_Call", _reset),
}
for _kind in _CTYPES:
    FUNCTIONS[f"fmi2Get{_kind}"] = _value_call("get", _kind)
    FUNCTIONS[f"fmi2Set{_kind}"] = _value_call("set", _kind)


class DirectValueBatch(ValueBatch):
    """A get or set of a direct instance: the ctypes value array of :class:`ValueBatch`, the value
    references as the list the bridge would build."""

    __slots__ = ()

    def _bind(self, raw: Any, direction: str) -> None:
        super()._bind(raw, direction)
        self.vrs = list(self.vrs)
        # Traverse's skin takes a list of value references once for all the calls that ask for it
        bind = getattr(self.component.obj, f"bound_{direction}", None)
        if bind is not None and self.type in ("Real", "Integer"):
            self.fn = _value_call(direction, self.type, bind(self.type, self.vrs))


class DirectStateStore(StateStore):
    """FMU states as the slave's own objects (see :class:`.instance.StateStore`)."""

    __slots__ = ()

    def __init__(self, instance: DirectInstance):
        instance._require(instance.info.can_get_and_set_state, "canGetAndSetFMUstate")
        self.instance = instance
        self.component = instance.component

    # _guarded written out in both (an iterated master saves every member's state at every step)
    def save(self, t: float) -> Any:
        slave = self.component
        if slave.dead is not None:
            status = slave.refused(_GET_STATE)
        else:
            try:
                state = slave.obj._get_fmu_state()
            except Exception as exc:  # noqa: BLE001 - the bridge's fatal
                status = slave.fail(_GET_STATE, exc)
            else:
                if slave.queue:
                    slave.flush()
                return state
        self.instance.check("fmi2GetFMUstate", status, t)
        raise AssertionError("unreachable: a failed fmi2GetFMUstate raises")  # pragma: no cover

    def restore(self, handle: Any, t: float) -> None:
        slave = self.component
        status = 0
        if slave.dead is not None:
            status = slave.refused(_SET_STATE)
        else:
            try:
                slave.obj._set_fmu_state(handle)
            except Exception as exc:  # noqa: BLE001
                status = slave.fail(_SET_STATE, exc)
            else:
                if slave.queue:
                    slave.flush()
        if status:
            self.instance.check("fmi2SetFMUstate", status, t)
        self.instance.error_logged = None
        self.instance.ended_at = None

    def free(self, handle: Any) -> None:
        """Nothing to free: the state is a Python object."""


class DirectInstance(Instance):
    """An FMI 2.0 co-simulation FMU made with pythonfmu, its slave class called in this interpreter (the
    module docstring says what that does, and how it differs from the binary)."""

    BATCH = DirectValueBatch

    def __init__(self, info: FmuInfo, name: str, unzip_dir: str | Path):
        super().__init__(info, name, unzip_dir)
        self._class: Any = None
        self._visible = False

    # --- plumbing ------------------------------------------------------------------------------------
    def function(self, call: str):
        if self.component is None:
            raise OrchestratorError(f"instance '{self.name}': {call} before fmi2Instantiate (or after it was freed)")
        return FUNCTIONS[call]

    def _terminated(self) -> bool:
        return bool(self.component is not None and self.component.terminated)

    def check_step(self, status: int, t: float) -> None:
        if status == _DISCARD and self.error_logged is None and self._terminated():
            last = self.component.last_successful_time
            self.ended_at = last if math.isfinite(last) else t
            return
        self.check(self.STEP_CALL, status, t)

    # --- lifecycle -----------------------------------------------------------------------------------
    def instantiate(self, *, visible: bool = False, logging_on: bool = True) -> None:
        self._visible = visible
        resources = self.unzip_dir / "resources"
        try:
            module_name = (resources / "slavemodule.txt").read_text(encoding="utf-8").splitlines()[0].strip()
            sys.path.insert(0, str(resources))  # what the binary does; Extractions.close takes it out again
            module = importlib.import_module(module_name)
            self._class = _slave_class(module)
            obj = self._construct()
        except Exception as exc:  # noqa: BLE001 - the binary returns NULL for any failure here
            self._log(_FATAL, None, f"fmi2Instantiate: {type(exc).__name__}: {exc}".encode())
            raise self.call_failed("fmi2Instantiate", None, self.time) from None
        self.component = Slave(self, obj, logging_on)

    def _construct(self) -> Any:
        return self._class(instance_name=self.name, resources=str(self.unzip_dir / "resources"), visible=self._visible)

    def free(self) -> None:
        if self.freed:
            return
        slave, self.component = self.component, None
        self.freed = True
        if slave is not None and slave.queue:
            slave.flush()  # the binary's destructor forwards what is left

    # --- values and states ----------------------------------------------------------------------------
    def state_store(self) -> StateStore:
        return DirectStateStore(self)

    def _checked(self, call: str, what: str, fn: Callable[[Any], Any]) -> Any:
        """``fn(slave object)`` under the bridge's guard, its status checked: what it returned."""
        out: list[Any] = []
        status = _guarded(what, lambda s: out.append(fn(s.obj)))(self.component)
        if status:
            self.check(call, status)
        return out[0]

    def get_state(self) -> FmuState:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        return FmuState(
            self._checked("fmi2GetFMUstate", "[_get_fmu_state] PyObject_CallMethod", lambda obj: obj._get_fmu_state())
        )

    def set_state(self, state: FmuState) -> None:
        self._require(self.info.can_get_and_set_state, "canGetAndSetFMUstate")
        self._checked(
            "fmi2SetFMUstate", "[_set_fmu_state] PyObject_CallMethod", lambda obj: obj._set_fmu_state(state.handle)
        )

    def free_state(self, state: FmuState) -> None:
        state.handle = None

    def serialize_state(self, state: FmuState) -> bytes:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        to_bytes = self._class._fmu_state_to_bytes
        return bytes(
            self._checked(
                "fmi2SerializeFMUstate",
                "[SerializedFMUstateSize] PyObject_CallMethod",
                lambda _: to_bytes(state.handle),
            )
        )

    def deserialize_state(self, data: bytes) -> FmuState:
        self._require(self.info.can_serialize_state, "canSerializeFMUstate")
        from_bytes = self._class._fmu_state_from_bytes
        return FmuState(
            self._checked(
                "fmi2DeSerializeFMUstate",
                "[DeSerializeFMUstate] PyObject_CallMethod",
                lambda _: from_bytes(bytes(data)),
            )
        )


def _slave_class(module: Any) -> type:
    """The class of ``module`` deepest below a class named Fmi2Slave (the binary's rule: the first found of
    the longest such chain, among the names the module's code binds)."""
    best, depth = None, 0
    for value in vars(module).values():
        if not isinstance(value, type):
            continue
        for i, base in enumerate(value.__mro__):
            if i > depth and base.__name__ == "Fmi2Slave":
                best, depth = value, i
    if best is None:
        raise OrchestratorError(f"module {module.__name__!r} defines no subclass of Fmi2Slave")
    return best
