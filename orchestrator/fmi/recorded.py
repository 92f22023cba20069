"""Components replayed from a recording: an FMU's outputs as an earlier run of its subsystem gave them.

A sweep whose cases share an upstream subsystem (the leader's tractor, when only the follower's gains or
the follower's payload change) runs that subsystem once and replays it into every case
(:mod:`orchestrator.upstream`). The replayed components keep their names, model descriptions and places
in the master's order; what stands behind them is a :class:`RecordedSlave`: at each communication point it
answers every get of an output with the value the recording holds for that point, and takes every set
(its parameters and start values, whose effect the recording holds already) without a word.

It is the seam of :class:`.direct.DirectInstance` (the FMI calls of a pythonfmu slave in this interpreter)
with another slave behind it, so the masters, the value batches, the status checks and the state store are
the ones every FMU goes through.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import OrchestratorError
from .description import FmuInfo
from .direct import DirectInstance, Slave

# the FMI 2.0 types a recording holds (every output of the components it covers is one of them)
RECORDED_KINDS = ("Real", "Integer", "Boolean", "String")


@dataclass(frozen=True)
class Recording:
    """Every output of some components at every communication point of one run.

    ``series["<component>.<variable>"]`` is the tuple of the output's values at the points 0, 1, ...,
    ``points - 1`` of the grid ``start + k step``; ``fingerprint`` names the subsystem and experiment it
    was recorded from (:func:`orchestrator.upstream.fingerprint`), ``components`` the components covered.
    """

    fingerprint: str
    components: tuple[str, ...]
    start: float
    step: float
    points: int
    series: Mapping[str, tuple]

    def __post_init__(self) -> None:
        short = [name for name, values in self.series.items() if len(values) != self.points]
        if short:
            raise OrchestratorError(
                f"recording {self.fingerprint[:12]}: {', '.join(short[:3])} hold(s) other than {self.points} values"
            )


class RecordedSlave:
    """What stands behind a replayed component: the pythonfmu slave methods the direct calls make."""

    def __init__(self, info: FmuInfo, component: str, recording: Recording):
        self.component, self.recording = component, recording
        self._series: dict[int, tuple] = {}
        missing = []
        for v in info.outputs:
            values = recording.series.get(f"{component}.{v.name}")
            if values is None:
                missing.append(v.name)
                continue
            self._series[v.value_reference] = values
        if missing:
            raise OrchestratorError(
                f"recording {recording.fingerprint[:12]} has no values of {component}'s output(s) {', '.join(missing)}"
            )
        self.k = 0  # the communication point the outputs are at
        self._queue: list = []

    # --- what the direct calls use -----------------------------------------------------------------------
    def _get_log_queue(self) -> list:
        return self._queue

    def setup_experiment(self, start: float, stop: float | None, tolerance: float | None) -> None:
        if abs(start - self.recording.start) > 1e-9 * max(1.0, abs(start)):
            raise OrchestratorError(
                f"{self.component}: the run starts at {start!r} s, its recording at {self.recording.start!r} s"
            )

    def enter_initialization_mode(self) -> None:
        pass

    def exit_initialization_mode(self) -> None:
        pass

    def terminate(self) -> None:
        pass

    def do_step(self, t: float, h: float) -> bool:
        r = self.recording
        k = round((t + h - r.start) / r.step)
        if not 0 <= k < r.points:
            raise OrchestratorError(
                f"{self.component}: a step to t = {t + h!r} s, past its recording's last point "
                f"(t = {r.start + (r.points - 1) * r.step!r} s)"
            )
        self.k = k
        return True

    def _values(self, vrs: Sequence[int]) -> list:
        try:
            return [self._series[vr][self.k] for vr in vrs]
        except KeyError:
            bad = [vr for vr in vrs if vr not in self._series]
            raise OrchestratorError(
                f"{self.component}: value reference(s) {bad} are not outputs, which is all a recording holds"
            ) from None

    def get_real(self, vrs: Sequence[int]) -> list:
        return self._values(vrs)

    get_integer = get_boolean = get_string = get_real

    def set_real(self, vrs: Sequence[int], values: Sequence[Any]) -> None:
        """Parameters and start values: the recording holds their effect (connected inputs it has none)."""

    set_integer = set_boolean = set_string = set_real

    def bound_get(self, kind: str, vrs: Sequence[int]) -> Callable[[], list]:
        columns = [self._series[vr] for vr in vrs] if all(vr in self._series for vr in vrs) else None
        if columns is None:
            return lambda: self._values(vrs)
        return lambda: [c[self.k] for c in columns]

    def bound_set(self, kind: str, vrs: Sequence[int]) -> Callable[[list], None]:
        return lambda values: None

    def _get_fmu_state(self) -> int:
        return self.k

    def _set_fmu_state(self, state: int) -> None:
        self.k = state


class RecordedInstance(DirectInstance):
    """An instance whose outputs come from ``recording`` (the component's FMU is not loaded)."""

    def __init__(self, info: FmuInfo, name: str, recording: Recording):
        super().__init__(info, name, ".")
        self.recording = recording

    def instantiate(self, *, visible: bool = False, logging_on: bool = True) -> None:
        self.component = Slave(self, self._construct(), logging_on)

    def _construct(self) -> Any:
        return RecordedSlave(self.info, self.name, self.recording)
