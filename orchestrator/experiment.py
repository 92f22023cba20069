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
    source: Path | None = None  # the scenario or SSP it was read from
    description: Any = field(default=None, compare=False, repr=False)  # the Scenario or SspSystem read

    @property
    def recording_interval(self) -> int:
        """The output interval in base steps (at least one)."""
        return max(1, round(self.output_interval / self.step))

    def replace(self, **changes: Any) -> Experiment:
        return dataclasses.replace(self, **changes)


def run_experiment(experiment: Experiment, observers: Sequence[Observer] = (), *,
                   logging_on: bool = True) -> RunResult:
    """Run ``experiment`` with ``observers`` (who record at ``experiment.recording_interval``, as they
    were built); raises the run's typed error when it fails, after telling the observers where."""
    with Simulation(experiment.structure, experiment.step, experiment.algorithm, observers,
                    logging_on=logging_on, algorithm_options=experiment.algorithm_options) as sim:
        return sim.run(experiment.stop, experiment.start)
