"""The Python API of the co-simulation master: a validated structure in, a run with observers out.

    structure = build_structure(components, connections, events)
    with Simulation(structure, step_size=1e-3, algorithm="jacobi", observers=[CsvRecorder("out.csv")]) as sim:
        result = sim.run(stop_time=10.0)

``run`` instantiates every component (each FMU file is extracted once per simulation and shared by its
instances), sets the algorithm up, initializes, steps to the stop time, terminates and frees the
instances. When an FMU call fails or a non-finite value appears, the observers are told where the run
stopped, the instances are freed (without fmi2Terminate, which FMI does not allow after an error) and the
typed error is raised. Leaving the ``with`` block removes the extracted files.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

from .algorithms import ALGORITHMS, NS_PER_S, Algorithm, Profile, option_problems, to_ns
from .errors import FmuCallError, OrchestratorError
from .fmi import Extractions, Instance, make_instance
from .fmi.recorded import RecordedInstance, Recording
from .observers import Observer, RunInfo
from .structure import SystemStructure

_LOG = logging.getLogger("traverse.orchestrator")


@dataclass(frozen=True)
class RunResult:
    """How a completed run went."""

    algorithm: str
    start_time: float
    stop_time: float  # the time reached: the requested stop time, or where an FMU ended the run
    step_size: float
    steps: int  # base steps taken
    order: tuple[str, ...]  # the order the master stepped the components in (its ``order``)
    wall_time: float  # seconds, initialization and stepping
    profile: Profile
    ended_by: tuple[str, ...] = ()  # the instances that asked to end the run there (FMI termination)
    diagnostics: Mapping[str, Any] = field(default_factory=dict)  # the master's (Algorithm.diagnostics)

    @property
    def real_time_factor(self) -> float:
        return self.profile.real_time_factor

    @property
    def stats(self) -> dict[str, object]:
        p = self.profile
        return {
            "steps": self.steps,
            "do_step_calls": dict(p.do_step_calls),
            "do_step_s": dict(p.do_step),
            "exchange_s": p.exchange,
            "master_s": p.master,
            "wall_s": self.wall_time,
            "real_time_factor": self.real_time_factor,
        }


class Simulation:
    """Runs a :class:`SystemStructure` with a master algorithm (a name of ``orchestrator.algorithms.ALGORITHMS``:
    "jacobi", "gauss-seidel", their "-extrapolated" and "-iterative" variants) and observers.

    ``step_size`` is the base communication step in seconds (a whole number of nanoseconds); each
    component steps every ``step_multiple`` base steps. ``algorithm_options`` are keyword arguments of the
    algorithm's class (e.g. ``{"rtol": 1e-8}`` for an iterative one). ``logging_on`` is passed to
    fmi2Instantiate.
    """

    def __init__(
        self,
        structure: SystemStructure,
        step_size: float,
        algorithm: str = "jacobi",
        observers: Sequence[Observer] = (),
        *,
        logging_on: bool = True,
        algorithm_options: Mapping[str, Any] | None = None,
        context: Mapping[str, Any] | None = None,
        recorded: Recording | None = None,
    ):
        if not isinstance(structure, SystemStructure):
            raise OrchestratorError(
                f"Simulation: expected a SystemStructure (see build_structure), got {type(structure).__name__}"
            )
        if algorithm not in ALGORITHMS:
            raise OrchestratorError(
                f"Simulation: unknown algorithm {algorithm!r}; expected one of {sorted(ALGORITHMS)}"
            )
        self.structure = structure
        self.step_size_ns = to_ns(step_size, "step size")
        if self.step_size_ns <= 0:
            raise OrchestratorError(f"step size {step_size!r}: expected a positive number of seconds")
        self.step_size = self.step_size_ns / NS_PER_S
        self.algorithm_name = algorithm
        self.algorithm_options = dict(algorithm_options or {})
        problems = option_problems(algorithm, self.algorithm_options)  # before any FMU is loaded
        if problems:
            raise OrchestratorError("Simulation: " + "; ".join(problems))
        self.observers = tuple(observers)
        self.context = dict(context or {})  # added to the run's record (RunInfo.context)
        self.logging_on = logging_on
        self.recorded = recorded  # components replayed from it (orchestrator.fmi.recorded)
        self._extractions = Extractions()
        self._instances: dict[str, Instance] = {}
        self._attention = [False]  # shared by the instances: one of them logged an error or ended the run
        self.algorithm: Algorithm | None = None

    # --- context ---------------------------------------------------------------------------------------
    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Free any instance still alive and remove the extracted FMU files."""
        self._free()
        self._extractions.close()

    # --- running ---------------------------------------------------------------------------------------
    def _instantiate(self) -> dict[str, Instance]:
        replayed = set(self.recorded.components) if self.recorded is not None else set()
        for c in self.structure.components:
            info = self.structure.fmus[c.name]
            inst: Instance
            if c.name in replayed:
                assert self.recorded is not None
                inst = RecordedInstance(info, c.name, self.recorded)
            else:
                inst = make_instance(
                    info, c.name, self._extractions.for_instance(info), tolerance=c.tolerance, max_step=c.max_step
                )
            inst.attention = self._attention
            inst.instantiate(logging_on=self.logging_on)
            self._instances[c.name] = inst
        return dict(self._instances)

    def _free(self) -> None:
        for name, inst in list(self._instances.items()):
            try:
                inst.free()
            except Exception:  # noqa: BLE001 - freeing the others matters more than this one's complaint
                _LOG.exception("freeing instance %r failed", name)
        self._instances.clear()

    def _grid(self, stop_time: float, start_time: float) -> tuple[int, int, int]:
        start_ns, stop_ns = to_ns(start_time, "start time"), to_ns(stop_time, "stop time")
        span = stop_ns - start_ns
        if span <= 0 or span % self.step_size_ns:
            raise OrchestratorError(
                f"stop time {stop_time!r} s is not start {start_time!r} s plus a positive whole number of base "
                f"steps of {self.step_size!r} s"
            )
        return start_ns, stop_ns, span // self.step_size_ns

    def check(self, stop_time: float, start_time: float = 0.0) -> None:
        """Everything :meth:`run` does before its first step, then stop: instantiate the FMUs, set the master
        up (value references, algebraic loops, step plans), initialize, terminate and free. What
        ``traverse validate`` runs, so that it accepts exactly what ``traverse run`` starts."""
        start_ns, stop_ns, _ = self._grid(stop_time, start_time)
        alg = ALGORITHMS[self.algorithm_name](**self.algorithm_options)
        try:
            alg.setup(self.structure, self._instantiate(), self.step_size_ns, start_ns, stop_ns)
            alg.initialize()
            alg.terminate()
        finally:
            self._free()

    def run(self, stop_time: float, start_time: float = 0.0) -> RunResult:
        """Run from ``start_time`` to ``stop_time`` (start plus a whole number of base steps)."""
        start_ns, stop_ns, n_stop = self._grid(stop_time, start_time)
        alg = ALGORITHMS[self.algorithm_name](**self.algorithm_options)
        self.algorithm = alg
        notified: list[Observer] = []
        wall0 = perf_counter()
        try:
            instances = self._instantiate()
            alg.setup(self.structure, instances, self.step_size_ns, start_ns, stop_ns)
            info = RunInfo(
                structure=self.structure,
                algorithm=alg.name,
                start_time=start_ns / NS_PER_S,
                stop_time=stop_ns / NS_PER_S,
                step_size=self.step_size,
                n_stop=n_stop,
                output_names=alg.output_names,
                reader=alg.reader,
                output_type=alg.output_type,
                context=self.context,
                diagnostics=alg.diagnostics,
            )
            for ob in self.observers:
                ob.on_setup(info)
                notified.append(ob)
            wall0 = perf_counter()
            alg.initialize()
            # every accepted value in its declared range, checked before it is recorded: the results end
            # at the last point where all were
            range_check = alg.range_check()
            logging = tuple(instances.values())

            ended: list[str] = []  # instances that asked to end the run (FMI termination, no error logged)
            attention = self._attention

            def look(n: int) -> None:
                attention[0] = False
                for inst in logging:
                    if inst.error_logged is not None:
                        inst.check_logged(alg.time_of(n))
                    if inst.ended_at is not None:
                        ended.append(inst.name)

            observers = self.observers
            # an observer that does not derive from Observer (duck-typed) is called at every point
            intervals = [getattr(ob, "every", 1) for ob in observers]
            each = tuple(ob.on_step for ob, k in zip(observers, intervals, strict=True) if k == 1)
            sparse = tuple((k, ob.on_step) for ob, k in zip(observers, intervals, strict=True) if k != 1)

            def after_point(n: int, t: float) -> list[str]:  # not empty: the run ends here, all having reached it
                if attention[0]:
                    look(n)
                if range_check is not None:
                    range_check(n)
                for on_step in each:
                    on_step(n, t)
                for k, on_step in sparse:
                    if not n % k:
                        on_step(n, t)
                return ended

            # with no range to check and no observer at every point, a point needs after_point only where a
            # sparse observer is due (the intervals' gcd) or an instance raised the attention flag
            if range_check is None and not each:
                every = math.gcd(*(k for k, _ in sparse)) if sparse else n_stop + 1
            else:
                every = 1
            look(0)
            stopped_at_start = after_point(0, alg.time)
            last = 0 if stopped_at_start else alg.advance_to(n_stop, after_point, every=every, attention=attention)
            alg.terminate()
            wall = perf_counter() - wall0
            for ob in observers:
                if ended:
                    ob.on_ended_by(last, alg.time, tuple(ended))
                ob.on_end(last, alg.time)
        except BaseException as exc:
            if isinstance(exc, FmuCallError) and exc.left_range:
                exc.add_hint(alg.divergence_hint)
            # where it stopped: the error's own step and time when it has them (a non-finite value read
            # during a Gauss-Seidel sweep belongs to t_{n+1}), else the algorithm's current point
            step_of_error = getattr(exc, "step", None)
            n = alg.n if step_of_error is None else int(step_of_error)
            time_of_error = getattr(exc, "time", None)
            if time_of_error is not None:
                t = float(time_of_error)
            else:
                t = alg.time_of(n) if hasattr(alg, "h_ns") else start_ns / NS_PER_S
            for ob in notified:
                try:
                    ob.on_failure(n, t, exc)
                except Exception:  # noqa: BLE001 - the run's own error is the one to raise
                    _LOG.exception("observer %r failed while recording the failure", ob)
            raise
        finally:
            self._free()
        return RunResult(
            algorithm=alg.name,
            start_time=start_ns / NS_PER_S,
            stop_time=alg.time,
            step_size=self.step_size,
            steps=last,
            order=tuple(alg.order),
            wall_time=wall,
            profile=alg.profile(wall),
            ended_by=tuple(ended),
            diagnostics=alg.diagnostics(),
        )
