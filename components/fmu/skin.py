"""The pythonfmu skin: one generic FMI 2.0 co-simulation slave over a component model.

An FMU script only names its model (``class TraverseEngine(ModelSlave): model_class = EngineModel``). The
skin registers every variable the model declares (value references follow the declaration order and are
resolved by name from modelDescription.xml by hosts), forwards FMI calls to the model, and completes the
model description pythonfmu 0.7 leaves out: units with UnitDefinitions, min/max, ModelStructure outputs
and InitialUnknowns with their direct dependencies, and a deterministic GUID (a hash of the sources).

Errors: an exception inside a step or a get/set is logged through the FMU logger (and the instance's
Python logger ``traverse.fmu.<model>.<instance>``, unless the host says it forwards the FMU logger's
messages: ``log_forwarded``) with the model, time and inputs involved; ``do_step``
then returns a failed step (fmi2Discard) instead of a silent wrong value. pythonfmu would otherwise turn
it into a bare "unknown error". No exception is ever raised into pythonfmu: its exception path corrupts
reference counts and the host crashes later. A failed get returns NaN (Integer 0, Boolean false, String
"") after logging the error, a failed set or initialization keeps the old value; either way the next
doStep refuses to run and repeats the message.
"""

from __future__ import annotations

import functools
import keyword
import logging
import math
import operator
import uuid
from collections.abc import Callable, Sequence
from types import CodeType
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from ..errors import LEFT_RANGE
from ..models import VERSION, ComponentModel, Var
from ..units import UNIT_DEFINITIONS
from .unload_guard import release_interpreter_state

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_BAD = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}  # returned by a failed get
_CONVERT = {"Real": float, "Integer": int, "Boolean": bool, "String": str}  # what a get returns
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
# Filled in by the build (components/fmu/build.py writes it into the script as SOURCE_HASH).
GUID_NAMESPACE = uuid.UUID("6f1f2c1e-3a4b-4d5e-9f60-7a8b9c0d1e2f")


def _all_within(bounds: Sequence[tuple[str, float | None, float | None]], kind: str) -> Callable[[object], bool]:
    """One generated expression for a range check done at every step, true where the loops below would find
    nothing: ``kind`` "outputs" reads ``out[name]`` of a dict and needs ``lo <= value <= hi`` (false for a
    NaN), "inputs" reads ``m.<name>`` and needs neither ``value < lo`` nor ``value > hi`` where declared (a
    NaN passes, as in those loops). Straight-line code: no loop, no tuple unpacking per value."""
    terms: list[str] = []
    namespace: dict[str, Any] = {}
    for i, (name, lo, hi) in enumerate(bounds):
        namespace[f"lo{i}"], namespace[f"hi{i}"] = lo, hi
        if kind == "outputs":
            terms.append(f"lo{i} <= v[{name!r}] <= hi{i}")
            continue
        plain = name.isidentifier() and not keyword.iskeyword(name)
        value = f"v.{name}" if plain else f"getattr(v, {name!r})"
        if lo is not None:
            terms.append(f"{value} < lo{i}")
        if hi is not None:
            terms.append(f"{value} > hi{i}")
    if kind == "outputs":
        body = " and ".join(terms) or "True"
    else:
        body = f"not ({' or '.join(terms)})" if terms else "True"
    exec(_compiled(f"def within(v):\n    return {body}\n", f"<range check of {len(bounds)} {kind}>"), namespace)
    return namespace["within"]


@functools.lru_cache(maxsize=256)
def _compiled(source: str, filename: str) -> CodeType:
    """The code of a generated function, compiled once per process: a convoy's tractors are built alike."""
    return compile(source, filename, "exec")


class ModelSlave(Fmi2Slave):
    """Generic FMI 2.0 CS slave; subclasses set ``model_class`` (and the build sets ``source_hash``)."""

    model_class: type[ComponentModel] = None  # type: ignore[assignment]
    source_hash = "unbuilt"
    author = "Traverse"
    license = "see the project's repository"
    version = VERSION
    # Set by a host that passes this slave's FMU logger messages on (Traverse's in-process path with logging
    # on): each error would otherwise reach it twice, once by each logger.
    log_forwarded = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.model = self.model_class()
        # (name, min, max) of the inputs with a declared range: do_step refuses a value outside it
        self._bounded = [(v.name, v.min, v.max) for v in self.model.INPUTS if v.min is not None or v.max is not None]
        # (name, min, max) of the Real outputs (finite, and within a declared range if any) and of the other
        # outputs that declare one: a step that starts from a state where one is outside is refused
        self._out_of_range = ""  # what was outside after the last step ('' if nothing)
        self._checked_outputs = [
            (v.name, -math.inf if v.min is None else v.min, math.inf if v.max is None else v.max)
            for v in self.model.OUTPUTS
            if v.type == "Real" or v.min is not None or v.max is not None
        ]
        self._inputs_within = _all_within(self._bounded, "inputs")
        self._outputs_within = _all_within(self._checked_outputs, "outputs")
        self.modelName = type(self).__name__
        self.description = self.model.description
        self.guid = uuid.uuid5(GUID_NAMESPACE, f"{self.modelName}:{self.source_hash}")
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=1e-3)
        self.logger = logging.getLogger(f"traverse.fmu.{self.modelName}.{self.instance_name}")
        self._start_time = 0.0
        self._running = False
        self._error: str | None = None  # a failed set/get/initialization: the next doStep fails
        for var in self.model.variables:
            self._register(var)
        self._tables()
        # pythonfmu 0.7.0's binary frees its interpreter state twice when the host exits: disarmed here
        release_interpreter_state(self.resources, self.modelName)

    # --- variables -----------------------------------------------------------------------------------
    def _register(self, var: Var) -> None:
        model = self.model
        name = var.name
        if var.causality == "input":
            getter = lambda n=name: getattr(model, n)  # noqa: E731
            setter = lambda v, n=name: model.set_input(n, v)  # noqa: E731
            variability = var.variability or ("continuous" if var.type == "Real" else "discrete")
        elif var.causality == "output":
            getter = lambda n=name: self._output(n)  # noqa: E731
            setter = None
            variability = var.variability or ("continuous" if var.type == "Real" else "discrete")
        else:
            getter = lambda n=name: model.parameter_values[n]  # noqa: E731
            setter = lambda v, n=name: self._set_parameter(n, v)  # noqa: E731
            variability = var.variability or "fixed"
        kwargs = dict(
            causality=Fmi2Causality[var.causality],
            variability=Fmi2Variability[variability],
            description=var.description,
            getter=getter,
            setter=setter,
        )
        if var.causality != "output":
            kwargs["start"] = var.start
        self.register_variable(_TYPES[var.type](name, **kwargs), nested=False)

    def _ensure_initialized(self) -> None:
        if not self.model.initialized:
            self.model.initialize(self._start_time)

    def _output(self, name: str):
        self._ensure_initialized()
        return self.model.outputs()[name]

    def _set_parameter(self, name: str, value) -> None:
        self.model.set_parameter(name, value)
        if not self._running:
            self.model.initialized = False  # initial.* values apply: initialise again on first use

    # --- FMI calls -----------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start_time = float(start_time or 0.0)

    def exit_initialization_mode(self):
        try:
            self.model.initialize(self._start_time)
        except Exception as exc:
            self._fail("fmi2ExitInitializationMode", exc)
        self._running = True

    def _fail(self, call: str, exc: Exception) -> None:
        self._report(call, self.model.time, exc)
        if self._error is None:
            self._error = f"{call} failed earlier: {exc}"

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._error is not None:
            msg = (
                f"{self.modelName} '{self.instance_name}': fmi2DoStep at t = {current_time!r} s refused: {self._error}"
            )
            self._error_message(msg)
            return False
        bad = self._input_out_of_range() or self._out_of_range
        if bad:
            msg = (
                f"{self.modelName} '{self.instance_name}': fmi2DoStep at t = {current_time!r} s refused: {bad} "
                f"(the step is not taken: a value outside the declared range would give garbage)"
            )
            self._error_message(msg)
            return False
        try:
            if not self._running:
                self._ensure_initialized()
                self._running = True
            self.model.do_step(current_time, step_size)
            self._out_of_range = self._output_out_of_range(current_time + step_size)
        except Exception as exc:
            self._report("fmi2DoStep", current_time, exc, step_size)
            return False
        return True

    def _output_out_of_range(self, t: float) -> str:
        """'output 'speed' = 1e+171 left its declared range [0.0, 600.0] at t = ...' for the first output
        that is not finite or outside its declared FMI min/max after a step, else ''.

        Why the next step refuses, not this one: a master iterating a step (its steps tentative, the FMU
        state restored between evaluations) may pass through trial states outside the range on its way to
        an accepted one; restoring a state clears this. Integrating from an accepted state outside the
        range is what gives garbage, so that step is refused, naming the value."""
        out = self.model.outputs()  # computed once per step: the host's gets read the same values
        if self._outputs_within(out):
            return ""
        for name, lo, hi in self._checked_outputs:
            value = out[name]
            if not lo <= value <= hi:  # also false for NaN
                return f"output {name!r} = {value!r} {LEFT_RANGE} [{lo!r}, {hi!r}] at t = {t!r} s"
        return ""

    def _input_out_of_range(self) -> str:
        """'input 'throttle' = 2.0 is above its declared max 1.0' for the first input outside its declared
        FMI min/max, else ''."""
        if self._inputs_within(self.model):
            return ""
        for name, lo, hi in self._bounded:
            value = getattr(self.model, name)
            if lo is not None and value < lo:
                return f"input {name!r} = {value!r} is below its declared min {lo!r}"
            if hi is not None and value > hi:
                return f"input {name!r} = {value!r} is above its declared max {hi!r}"
        return ""

    # The pythonfmu base class calls one Python lambda per value reference; a master exchanges dozens of
    # values per step, always the same lists, so each list is checked once and remembered as a plan: what
    # each value reference is (input, output, parameter) and its name.
    def _tables(self):
        kinds, names, types = [], [], []
        for var in self.vars.values():
            kinds.append({"input": 0, "output": 1}.get(var.causality.name, 2))
            names.append(var.name)
            types.append(type(var).__name__)
        self._kinds, self._names, self._vtypes = kinds, names, types
        self._plans = {}

    def _plan(self, kind: str, vrs) -> tuple[int, tuple[int, ...], tuple[str, ...]]:
        """(0 all inputs, 1 all outputs, 2 mixed; the kinds; the names) of ``vrs``; raises TypeError for a
        value reference of another type (IndexError for an unknown one)."""
        key = (kind, tuple(vrs))
        plan = self._plans.get(key)
        if plan is None:
            if len(self._plans) >= 1024:  # a host that never asks for the same list twice: keep memory bounded
                self._plans.clear()
            kinds, names, types = self._kinds, self._names, self._vtypes
            for vr in key[1]:
                if types[vr] != kind:
                    raise TypeError(f"variable with valueReference={vr} ({names[vr]}) is not of type {kind}")
            ks = tuple(kinds[vr] for vr in key[1])
            uniform = ks[0] if ks and len(set(ks)) == 1 and ks[0] < 2 else 2
            plan = self._plans[key] = (uniform, ks, tuple(names[vr] for vr in key[1]))
        return plan

    def _get(self, kind: str, vrs, convert):
        try:
            uniform, kinds, names = self._plan(kind, vrs)
            model = self.model
            if uniform == 1:  # outputs only: the common case of a master's exchange
                if not model.initialized:
                    model.initialize(self._start_time)
                computed = model.outputs()
                return [convert(computed[n]) for n in names]
            out = None
            values = []
            for k, name in zip(kinds, names):
                if k == 1:
                    if out is None:
                        if not model.initialized:
                            model.initialize(self._start_time)
                        out = model.outputs()
                    values.append(convert(out[name]))
                elif k == 0:
                    values.append(convert(getattr(model, name)))
                else:
                    values.append(convert(model.parameter_values[name]))
            return values
        except Exception as exc:
            # Never raise into pythonfmu: its exception path corrupts reference counts (the host crashes
            # later, in garbage collection). The error is logged, the values are NaN (a master's check on
            # non-finite values stops at this very point) and the next doStep fails with the message.
            self._fail(f"fmi2Get{kind}", exc)
            return [_BAD[kind]] * len(vrs)

    def _set(self, kind: str, vrs, values):
        try:
            uniform, kinds, names = self._plan(kind, vrs)
            model = self.model
            if uniform == 0:  # inputs only
                for name, value in zip(names, values):
                    setattr(model, name, value)
                model._out = None
                return
            for k, name, value in zip(kinds, names, values):
                if k == 0:
                    setattr(model, name, value)
                    model._out = None
                elif k == 2:
                    self._set_parameter(name, value)
                else:
                    raise TypeError(f"{name} is an output: it cannot be set")
        except Exception as exc:
            self._fail(f"fmi2Set{kind}", exc)  # logged now; the next doStep fails (see _get)

    # A host that calls this slave in its own interpreter (orchestrator/fmi/direct.py) and asks for the same
    # lists every time binds each list once: the plan is taken then, not per call.
    def _all_of(self, causality: int, kind: str, vrs: list) -> tuple[str, ...] | None:
        """The names of ``vrs`` if all are inputs (0) or all outputs (1), else None (also for a list the
        call itself will refuse, which then reports it as it always does)."""
        try:
            uniform, _, names = self._plan(kind, vrs)
        except Exception:  # noqa: BLE001
            return None
        return names if uniform == causality else None

    def bound_get(self, kind: str, vrs) -> Callable[[], Sequence]:
        """``get_<kind>(vrs)`` as a function of no arguments for a host that puts the values into a ctypes
        array, which converts them as the bridge converts get_<kind>'s (Real and Integer): the values as
        the model computed them, picked in one C call, without get_<kind>'s float() or int() of each; the
        same failures."""
        convert = _CONVERT[kind]
        vrs = list(vrs)
        names = self._all_of(1, kind, vrs)
        if names is None:
            return lambda: self._get(kind, vrs, convert)
        model = self.model
        only = names[0]
        pick: Callable[[dict], Sequence] = (
            operator.itemgetter(*names) if len(names) > 1 else (lambda computed: (computed[only],))
        )

        def get() -> Sequence:
            try:
                if not model.initialized:
                    model.initialize(self._start_time)
                return pick(model.outputs())
            except Exception as exc:
                self._fail(f"fmi2Get{kind}", exc)
                return [_BAD[kind]] * len(names)

        return get

    def bound_set(self, kind: str, vrs) -> Callable[[list], None]:
        """``set_<kind>(vrs, values)`` as a function of the values: the same effects, the same failures."""
        vrs = list(vrs)
        names = self._all_of(0, kind, vrs)
        if names is None:
            return lambda values: self._set(kind, vrs, values)
        model = self.model
        if all(n.isidentifier() and not keyword.iskeyword(n) for n in names):
            # one generated assignment, the inputs unpacked from the values: no setattr call per value
            namespace: dict[str, Any] = {"m": model, "fail": lambda exc: self._fail(f"fmi2Set{kind}", exc)}
            targets = "".join(f"m.{n}, " for n in names)
            code = f"def set_(values):\n    try:\n        {targets}= values\n        m._out = None\n"
            code += "    except Exception as exc:\n        fail(exc)\n"
            exec(_compiled(code, f"<set of {len(names)} inputs>"), namespace)
            return namespace["set_"]

        def set_(values: list) -> None:
            try:
                for name, value in zip(names, values, strict=True):
                    setattr(model, name, value)
                model._out = None
            except Exception as exc:
                self._fail(f"fmi2Set{kind}", exc)

        return set_

    def get_real(self, vrs):
        return self._get("Real", vrs, float)

    def get_integer(self, vrs):
        return self._get("Integer", vrs, int)

    def get_boolean(self, vrs):
        return self._get("Boolean", vrs, bool)

    def get_string(self, vrs):
        return self._get("String", vrs, str)

    def set_real(self, vrs, values):
        self._set("Real", vrs, values)

    def set_integer(self, vrs, values):
        self._set("Integer", vrs, values)

    def set_boolean(self, vrs, values):
        self._set("Boolean", vrs, values)

    def set_string(self, vrs, values):
        self._set("String", vrs, values)

    def _report(self, call: str, t: float, exc: Exception, step: float | None = None) -> None:
        inputs = ", ".join(f"{v.name}={getattr(self.model, v.name)!r}" for v in self.model.INPUTS)
        where = f"t = {t!r} s" + (f", step {step!r} s" if step is not None else "")
        msg = f"{self.modelName} '{self.instance_name}': {call} failed at {where}: {exc} (inputs: {inputs})"
        self._error_message(msg)

    def _error_message(self, msg: str) -> None:
        """An error-level message to the FMU logger, and to the Python logger unless the host passes the FMU
        logger's on (``log_forwarded``): pythonfmu forwards nothing with the host's logging off."""
        if not self.log_forwarded:
            self.logger.error(msg)
        self.log(msg, Fmi2Status.error)

    # --- FMU state -----------------------------------------------------------------------------------
    def _get_fmu_state(self):
        # The model's state shares nothing mutable with the model (ComponentModel.get_state) and holds only
        # plain values, which is what serialisation stores. The skin's own three go into the same dict
        # (one dict made per save, not two); the model ignores them on restore.
        state = self.model.get_state()
        state["skin"] = (self._running, self._start_time, self._out_of_range)  # out_of_range: a restore restores it
        return state

    def _set_fmu_state(self, state):
        self.model.set_state(state)  # copies what it keeps
        running, start, out_of_range = state["skin"]
        self._running = bool(running)
        self._start_time = float(start)
        self._out_of_range = str(out_of_range)

    # --- model description ----------------------------------------------------------------------------
    def to_xml(self, model_options=None) -> Element:
        if model_options is None:
            model_options = {}
        root = super().to_xml(model_options)
        root.attrib.pop("generationDateAndTime", None)  # reproducible builds: no clock in the FMU
        vars_by_name = {v.name: v for v in self.model.variables}
        index = {}
        units_used = []
        for i, sv in enumerate(root.find("ModelVariables"), 1):
            name = sv.get("name")
            index[name] = i
            var = vars_by_name[name]
            typed = sv[0]
            if var.type == "Real" and var.unit:
                typed.set("unit", var.unit)
                if var.unit not in units_used:
                    units_used.append(var.unit)
            if var.min is not None and var.type in ("Real", "Integer"):
                typed.set("min", _num(var.min, var.type))
            if var.max is not None and var.type in ("Real", "Integer"):
                typed.set("max", _num(var.max, var.type))
        # UnitDefinitions sit right after CoSimulation in the schema's element order.
        units = Element("UnitDefinitions")
        for u in sorted(units_used):
            unit = SubElement(units, "Unit", name=u)
            d = UNIT_DEFINITIONS[u]
            if d is not None:
                exps, factor, offset = d
                attrib = {k: str(exps[k]) for k in _BASE_ORDER if exps.get(k)}
                if factor != 1.0:
                    attrib["factor"] = repr(factor)
                if offset != 0.0:
                    attrib["offset"] = repr(offset)
                SubElement(unit, "BaseUnit", attrib)
        cs = list(root).index(root.find("CoSimulation"))
        root.insert(cs + 1, units)
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [v for v in self.model.variables if v.causality == "output"]
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = Element("InitialUnknowns")
            for v in outputs:
                SubElement(out_node, "Unknown", _unknown(index, v.name, v.depends))
                initial = v.depends if v.initial_depends is None else v.initial_depends
                SubElement(init_node, "Unknown", _unknown(index, v.name, initial))
            structure.append(init_node)
        return root


def _unknown(index: dict[str, int], name: str, depends) -> dict[str, str]:
    deps = sorted(index[d] for d in depends)
    attrib = {"index": str(index[name]), "dependencies": " ".join(map(str, deps))}
    if deps:
        attrib["dependenciesKind"] = " ".join("dependent" for _ in deps)
    return attrib


def _num(value, kind: str) -> str:
    return str(int(value)) if kind == "Integer" else repr(float(value))
