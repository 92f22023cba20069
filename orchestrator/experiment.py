"""One experiment, one way to run it: the frozen description of a co-simulation and ``run_experiment``.

An :class:`Experiment` is everything a run needs: the validated structure, start, stop, base step, output
interval, the controllers' sample time, the master and its options. Readers make one (a TOML scenario via
``orchestrator.api.load_experiment``, an SSP system via the same call); the command line, the Python API,
sweeps, the step study and the follower comparison run it with :func:`run_experiment`, so the recording
interval and the master's set-up are computed in one place.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from components.problems import Problems

from .errors import OrchestratorError, ScenarioError
from .observers import Observer
from .simulation import RunResult, Simulation
from .structure import SystemStructure


@dataclass(frozen=True)
class Experiment:
    """A co-simulation as it will be run. Times in seconds; ``step`` is the base communication step."""

    structure: SystemStructure
    start: float
    stop: float
    step: float
    output_interval: float
    algorithm: str
    algorithm_options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    sample_time: float | None = None  # the controllers' sample period Ts, None without controllers
    # the largest error estimate asked for, a fraction of the budget (orchestrator.estimated; None: trust the step)
    tolerance: float | None = None
    source: Path | None = None  # the scenario or SSP it was read from
    description: Any = field(default=None, compare=False, repr=False)  # the Scenario or SspSystem read
    # components replayed from a recording of their subsystem (orchestrator.upstream; None: every FMU runs)
    recorded: Any = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        """Every problem of the timing and the master at once, before anything runs (ScenarioError)."""
        from .algorithms import ALGORITHMS, option_problems
        from .algorithms.base import to_ns

        problems = Problems()
        ns: dict[str, int] = {}
        for what, value in (
            ("start time", self.start),
            ("stop time", self.stop),
            ("step", self.step),
            ("output interval", self.output_interval),
        ):
            try:
                ns[what] = to_ns(value, what)
            except OrchestratorError as exc:
                problems.add(str(exc))
        if ns.get("step", 1) <= 0:
            problems.add(f"step {self.step!r} s: expected a positive number of seconds")
        elif "step" in ns:
            h = ns["step"]
            if "start time" in ns and "stop time" in ns:
                span = ns["stop time"] - ns["start time"]
                if span <= 0 or span % h:
                    problems.add(
                        f"stop time {self.stop!r} s is not start {self.start!r} s plus a positive whole number of "
                        f"base steps of {self.step!r} s"
                    )
            oi = ns.get("output interval")
            if oi is not None and (oi <= 0 or oi % h):
                k = max(1, oi // h)
                nearest = sorted({k * self.step, (k + 1) * self.step})
                problems.add(
                    f"output interval {self.output_interval!r} s is not a whole multiple of the step {self.step!r} "
                    f"s: use {' or '.join(f'{v:g}' for v in nearest)} s (simulation.output_interval; traverse run "
                    f"--output-interval)"
                )
        if self.tolerance is not None and not (0 < self.tolerance < float("inf")):
            problems.add(f"tolerance {self.tolerance!r}: expected a positive fraction of the error budget")
        if self.algorithm not in ALGORITHMS:
            problems.unknown("simulation.algorithm", self.algorithm, ALGORITHMS, what="master")
        else:
            for problem in option_problems(self.algorithm, self.algorithm_options):
                problems.add(problem)
        problems.raise_if_any(ScenarioError, self.source or "experiment")

    @property
    def warnings(self) -> list[str]:
        """What the run would silently ignore, said before it starts: events outside its time span."""
        out = []
        for ev in self.structure.events:
            if not self.start <= ev.time <= self.stop:
                where = f"{ev.location}: " if ev.location else ""
                out.append(
                    f"{where}the event setting {'.'.join(ev.target)} = {ev.value!r} at t = {ev.time:g} s is outside "
                    f"the run ({self.start:g} to {self.stop:g} s) and never happens"
                )
        return out

    @property
    def recording_interval(self) -> int:
        """The output interval in base steps (at least one)."""
        return max(1, round(self.output_interval / self.step))

    def replace(self, **changes: Any) -> Experiment:
        return dataclasses.replace(self, **changes)


def run_experiment(experiment: Experiment, observers: Sequence[Observer] = (), *, logging_on: bool = True) -> RunResult:
    """Run ``experiment`` with ``observers`` (who record at ``experiment.recording_interval``, as they
    were built); raises the run's typed error when it fails, after telling the observers where."""
    from .interrupt import STOP_REQUEST, StopOnRequest
    from .run_metadata import experiment_record

    if STOP_REQUEST.armed:  # under the command line's signal handlers: stop at the next point after a signal
        observers = [*observers, StopOnRequest()]
    with Simulation(
        experiment.structure,
        experiment.step,
        experiment.algorithm,
        observers,
        logging_on=logging_on,
        algorithm_options=experiment.algorithm_options,
        context=experiment_record(experiment),
        recorded=experiment.recorded,
    ) as sim:
        return sim.run(experiment.stop, experiment.start)


def check_experiment(experiment: Experiment) -> None:
    """Everything ``run_experiment`` does before the first step (see :meth:`Simulation.check`), then stop."""
    with Simulation(
        experiment.structure, experiment.step, experiment.algorithm, algorithm_options=experiment.algorithm_options
    ) as sim:
        sim.check(experiment.stop, experiment.start)


class ExperimentRun(tuple):
    """What ``orchestrator.api.run_scenario`` returns: it unpacks as ``(result, recorder)`` (a RunResult and
    the MemoryRecorder), and for a notebook also gives the recorded series as a pandas DataFrame indexed by
    time (``series``, values in the FMUs' own units, ``units`` names them), the ``experiment`` as run and
    its ``metadata``."""

    experiment: Experiment
    estimate: Any  # orchestrator.estimate.ErrorEstimate, with run_scenario(estimate=True)
    estimate_note: str | None  # why there is no estimate, or why it covers less than the run

    def __new__(cls, result: RunResult, recorder: Any, experiment: Experiment) -> ExperimentRun:
        self = super().__new__(cls, (result, recorder))
        self.experiment = experiment
        self.estimate, self.estimate_note = None, None
        return self

    @property
    def result(self) -> RunResult:
        return self[0]

    @property
    def recorder(self) -> Any:
        return self[1]

    @property
    def series(self) -> Any:
        import pandas as pd

        rec = self.recorder
        return pd.DataFrame({name: rec[name] for name in rec.columns}, index=pd.Index(rec.time, name="time"))

    @property
    def units(self) -> dict[str, str | None]:
        """The unit of every recorded column, as its FMU declares it (None: dimensionless or undeclared)."""
        s = self.experiment.structure
        by_name = {f"{c}.{o.name}": o.unit for c in s.names for o in s.fmus[c].outputs}
        return {name: by_name.get(name) for name in self.recorder.columns}

    @property
    def metadata(self) -> dict[str, Any]:
        """The run's record (:func:`orchestrator.run_metadata.describe_run`, as in the status file) and what
        only the caller knows: the source, the master's options, the output interval, the sample time, the
        stepping order, the wall time and the FMU of each component by name."""
        from .run_metadata import describe_run, experiment_record

        e, r = self.experiment, self.result
        record = describe_run(e.structure, e.algorithm, e.start, r.stop_time, e.step, r.steps)
        record.update(
            experiment_record(e),
            order=list(r.order),
            wall_time=r.wall_time,
            real_time_factor=r.real_time_factor,
            fmus={name: c["fmu"] for name, c in record["components"].items()},
        )
        return record
