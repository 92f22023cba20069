"""An in-memory slave behind the same seam as :class:`orchestrator.fmi.Instance`, for master tests without FMUs.

A :class:`FakeSlave` is an integrator x' = u over Real inputs and outputs (``y = x`` or, with
``feedthrough``, ``y = x + u``), stepped by explicit Euler: every number a master produces with it is an
exact discrete recursion a test can rebuild in a few lines. It offers exactly what the masters use of an
instance (precompiled batches, doStep, FMU states, the one status check) and can be told to answer a call
with another status, to test how a master reacts.
"""

from __future__ import annotations

import logging
from pathlib import Path
from types import MappingProxyType
from typing import Any

from orchestrator.errors import FmuCallError
from orchestrator.fmi import FmuInfo, Variable
from orchestrator.fmi.instance import Instance
from orchestrator.structure import Component, Connection, SystemStructure


def fake_info(name: str, n: int = 1, feedthrough: bool = False) -> FmuInfo:
    """The model description of a fake with ``n`` inputs u0.. and outputs y0.. (value references 0..2n-1)."""
    variables = {}
    for k in range(n):
        variables[f"u{k}"] = Variable(f"u{k}", k, "Real", "input", "continuous", None, None, 0.0)
    for k in range(n):
        deps = (f"u{k}",) if feedthrough else ()
        variables[f"y{k}"] = Variable(
            f"y{k}",
            n + k,
            "Real",
            "output",
            "continuous",
            None,
            None,
            None,
            dependencies=deps,
            initial_dependencies=deps,
        )
    return FmuInfo(
        path=Path(f"{name}.fmu"),
        fmi_version="2.0",
        model_name=name,
        model_identifier=name,
        guid=name,
        description="",
        generation_tool="tests/fakes.py",
        variables=MappingProxyType(variables),
        units=MappingProxyType({}),
        can_handle_variable_step=True,
        can_get_and_set_state=True,
        can_serialize_state=False,
        only_one_per_process=False,
        platforms=("fake",),
    )


def fake_structure(infos: dict[str, FmuInfo], connections: list[tuple[str, str]]) -> SystemStructure:
    """A structure of fakes, connected "A.y0" -> "B.u0", without reading any file."""
    conns: dict[tuple[str, str], Connection] = {}
    for src, tgt in connections:
        (sc, sv), (tc, tv) = src.split("."), tgt.split(".")
        conns[(tc, tv)] = Connection((sc, sv), (tc, tv))
    return SystemStructure(
        components=tuple(Component(n, info.path) for n, info in infos.items()),
        connections=MappingProxyType(conns),
        events=(),
        conversions=MappingProxyType({t: (1.0, 0.0) for t in conns}),
        fmus=MappingProxyType(dict(infos)),
    )


class _Batch:
    __slots__ = ("instance", "fn", "component", "vrs", "n", "values", "call", "names")

    def __init__(self, slave: FakeSlave, direction: str, vrs, names):
        self.instance, self.component, self.vrs, self.n = slave, slave.component, list(vrs), len(vrs)
        self.values = [0.0] * self.n
        self.call = f"fmi2{direction.capitalize()}Real"
        self.fn = slave._get if direction == "get" else slave._set
        self.names = tuple(names)


class _StepCall:
    __slots__ = ("fn", "component", "h", "index", "instance")

    def __init__(self, slave: FakeSlave, h: float, index: int):
        self.instance, self.fn, self.component, self.h, self.index = slave, slave._do_step, slave.component, h, index


class _Store:
    def __init__(self, slave: FakeSlave):
        self.slave = slave

    def save(self, t: float) -> Any:
        self.slave.saves += 1
        return (list(self.slave.x), list(self.slave.u))

    def restore(self, handle: Any, t: float) -> None:
        self.slave.x, self.slave.u = list(handle[0]), list(handle[1])
        self.slave.error_logged = self.slave.ended_at = None  # as a real restore: the trial is undone

    def free(self, handle: Any) -> None:
        pass


class FakeSlave:
    """x' = u (explicit Euler per doStep), y = x (+ u with feedthrough); ``x0`` the initial states."""

    def __init__(self, info: FmuInfo, name: str, x0: list[float]):
        self.info, self.name = info, name
        self.n = len(x0)
        self.x = list(x0)
        self.u = [0.0] * self.n
        self.feedthrough = bool(self.info.variables["y0"].dependencies)
        self.component = object()
        self.time = 0.0
        self.last_message = ""
        self.logger = logging.getLogger(f"traverse.instance.{name}")
        self.calls: list[str] = []
        self.answer: dict[str, int] = {}  # FMI function -> status to return instead of OK
        self.saves = 0
        self.error_logged: str | None = None
        self.ended_at: float | None = None
        self.held_messages = None  # an iterated master's (fmi.instance.HeldMessages)

    _log = Instance._log  # what the FMU logs goes the way of a real instance's messages

    # the calls a master's loop makes
    def _status(self, call: str, t: float | None = None) -> int:
        self.calls.append(call)
        status = self.answer.get(call, 0)
        if status:
            self.last_message = f"fake {call} answers {status}"
        return status

    def _get(self, component, vrs, n, values) -> int:
        for j, vr in enumerate(vrs):
            k = vr - self.n
            values[j] = self.x[k] + (self.u[k] if self.feedthrough else 0.0)
        return self._status("fmi2GetReal")

    def _set(self, component, vrs, n, values) -> int:
        for j, vr in enumerate(vrs):
            self.u[vr] = values[j]
        return self._status("fmi2SetReal")

    def _do_step(self, component, t, h, no_set_prior) -> int:
        status = self._status("fmi2DoStep")
        if status <= 1:
            self.x = [x + h * u for x, u in zip(self.x, self.u, strict=True)]
            self.time = t + h
        return status

    # what Instance offers
    def batch(self, direction: str, call_type: str, value_references, names=()) -> _Batch:
        return _Batch(self, direction, value_references, names)

    def step_call(self, h: float, index: int = -1) -> _StepCall:
        return _StepCall(self, h, index)

    def state_store(self) -> _Store:
        return _Store(self)

    def check(self, call: str, status: int, t: float | None = None) -> None:
        if status > 1:
            raise FmuCallError(self.name, call, status, self.time if t is None else t, self.last_message)
        if status == 1:
            self.logger.warning("%s returned warning at t = %r s: %s", call, t, self.last_message)

    def check_step(self, status: int, t: float) -> None:
        self.check("fmi2DoStep", status, t)

    def setup_experiment(self, start_time: float, stop_time: float | None = None) -> None:
        self.time = start_time

    def set(self, values: dict[str, Any]) -> None:
        for name, v in values.items():
            self.u[self.info.variables[name].value_reference] = float(v)

    def enter_initialization_mode(self) -> None:
        pass

    def exit_initialization_mode(self) -> None:
        pass

    def terminate(self) -> None:
        self.calls.append("fmi2Terminate")


def stepped(alg, structure: SystemStructure, slaves: dict, h_ns: int, steps: int, names=("A.y0", "B.y0")) -> list:
    """``alg`` set up over ``slaves`` and stepped ``steps`` times: the values of ``names`` at every point."""
    alg.setup(structure, slaves, h_ns, 0, steps * h_ns)
    alg.initialize()
    values = [tuple(alg.values(list(names)).values())]
    for n in range(steps):
        alg.do_step(n)
        values.append(tuple(alg.values(list(names)).values()))
    return values
