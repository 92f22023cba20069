"""One case, run in a worker process: its experiment, its metrics, its row (never raises)."""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import os
import socket
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import ParameterError, TraverseError

from ..errors import ScenarioError
from ..observers import Observer
from ..run_metadata import fmu_hash
from .spec import (
    _LOG,
    STATUS_ERROR,
    STATUS_FAILED,
    STATUS_INVALID,
    STATUS_OK,
    Case,
    CaseTimeout,
    Metric,
    Sweep,
    SweepError,
    scenario_hash,
)

# ---------------------------------------------------------------------------------------------------------
# one case (runs in a worker process)


def structure_fmu_hashes(structure) -> dict[str, str]:
    """FMU file name -> hash, for every FMU file a system structure uses."""
    paths = sorted({Path(info.path) for info in structure.fmus.values()})
    names = [p.name for p in paths]
    return {(p.name if names.count(p.name) == 1 else str(p)): fmu_hash(p) for p in paths}


def output_names(structure) -> list[str]:
    return [f"{c.name}.{v.name}" for c in structure.components for v in structure.fmus[c.name].outputs]


PROJECT_DIR = Path(__file__).resolve().parents[2]  # orchestrator/sweep/case.py -> the project


def _scenario_ref(path: Path):
    """A project scenario travels as a project-relative path, so workers installed elsewhere find theirs."""
    try:
        return ("project", Path(path).resolve().relative_to(PROJECT_DIR).as_posix())
    except ValueError:
        return ("absolute", str(path))


def _resolve_ref(ref) -> Path:
    kind, p = ref
    return PROJECT_DIR / p if kind == "project" else Path(p)


def _check_imports() -> None:
    import components

    where = Path(components.__file__).resolve().parents[1]
    if where != PROJECT_DIR:
        raise RuntimeError(
            f"this worker imports 'components' from {where}, not from the project at {PROJECT_DIR} "
            f"(an FMU's resources folder on sys.path?)"
        )


class _Deadline(Observer):
    """Observer that stops a case after ``timeout`` wall seconds (checked every 256 base steps)."""

    def __init__(self, timeout: float):
        self.timeout = timeout

    def on_setup(self, run) -> None:
        self.t0 = time.perf_counter()

    def on_step(self, n: int, t: float) -> None:
        if n & 255 == 0 and time.perf_counter() - self.t0 > self.timeout:
            raise CaseTimeout(
                f"case stopped at t = {t:g} s: longer than the sweep's timeout of {self.timeout:g} s wall"
            )

    def on_end(self, n, t) -> None:
        pass

    def on_failure(self, n, t, error) -> None:
        pass


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: " + " ".join(str(exc).split())


def case_spec(sweep: Sweep, case: Case, fmu_dir: str | Path | None = None) -> dict:
    """What a worker needs to run a case: plain data, so any cluster can unpickle it."""
    return {
        "case_id": case.case_id,
        "index": case.index,
        "scenario": _scenario_ref(case.scenario),
        "overrides": dict(case.overrides),
        "metrics": [dataclasses.asdict(m) for m in sweep.metrics],
        "timeseries": sweep.timeseries,
        "timeout": sweep.timeout,
        "fmu_dir": None if fmu_dir is None else str(fmu_dir),
    }


def run_case(spec: Mapping[str, Any], recording: Any = None) -> dict:
    """Run one case: ``{"row": {...}, "timeseries": {...} | None}``. Never raises for a failing case.

    The row has ``status`` (``ok``; ``failed``: the simulation or a metric failed; ``invalid``: the case's
    overrides or scenario are invalid; ``error``: any other exception), ``error`` (the reason), each metric,
    wall times, the worker and the hashes of the scenario file and FMUs the case really used.
    ``recording`` (:mod:`.shared`): the case's upstream subsystem as recorded once for the cases that share
    it, replayed here if this case's fingerprint of it is the recording's (``replayed`` says which);
    otherwise, or without one, every component runs.
    """
    from orchestrator.api import load_experiment
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import MemoryRecorder

    t0 = time.perf_counter()
    metrics = [Metric(**m) for m in spec["metrics"]]
    row: dict[str, Any] = {
        "case_id": spec["case_id"],
        "status": STATUS_OK,
        "error": "",
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "sim_wall_time": math.nan,
        "fmu_hashes": {},
        "scenario_hash": "",
        "replayed": "",
    }
    row.update({m.name: math.nan for m in metrics})
    series = None
    # every pythonfmu instantiation prepends its extraction folder to sys.path and never removes it; the
    # simulation's Extractions take those entries out when it closes, so a worker's path does not grow
    try:
        _check_imports()
        scenario_path = _resolve_ref(spec["scenario"])
        row["scenario_hash"] = scenario_hash(scenario_path, "scenario file on the worker")
        # never build here: workers building the same FMUs at once would overwrite each other's files
        experiment = load_experiment(
            scenario_path, build_stale=False, overrides=spec["overrides"], fmu_dir=spec.get("fmu_dir")
        )
        structure = experiment.structure
        row["fmu_hashes"] = structure_fmu_hashes(structure)
        if recording is not None:
            from .shared import replay_into

            experiment, row["replayed"] = replay_into(experiment, recording)
        outputs = output_names(structure)
        matched, problems = {}, []
        for m in metrics:
            matched[m.name] = m.columns(outputs)
            if not matched[m.name]:
                problems.append(f"metric {m.name!r}: no output matches {m.variable!r}")
        ts = spec.get("timeseries") or False
        ts_cols: list[str] = []
        if ts is True:
            ts_cols = sorted({c for cols in matched.values() for c in cols})
        elif ts:
            ts_cols = [o for o in outputs if any(fnmatch.fnmatchcase(o, p) for p in ts)]
        if problems:
            raise ScenarioError("; ".join(problems))
        needed = sorted({c for cols in matched.values() for c in cols} | set(ts_cols))
        recorder = MemoryRecorder(needed, interval=experiment.recording_interval)
        observers: list[Observer] = [recorder]
        if spec.get("timeout"):
            observers.append(_Deadline(spec["timeout"]))
        result = run_experiment(experiment, observers)
        row["sim_wall_time"] = result.wall_time
        t, data = recorder.time, recorder.data
        bad = []
        for m in metrics:
            v = m.compute(t, {c: data[c] for c in matched[m.name]})
            row[m.name] = v
            if not isinstance(v, bool) and not math.isfinite(v):
                bad.append(f"metric {m.name!r} is {v}")
        if bad:
            row["status"], row["error"] = STATUS_FAILED, "; ".join(bad)
        if ts_cols:
            series = {"time": t.tolist(), **{c: np.asarray(data[c], dtype=float).tolist() for c in ts_cols}}
    except (ScenarioError, ParameterError, SweepError) as exc:
        row["status"], row["error"] = STATUS_INVALID, _one_line(exc)
    except (TraverseError, ArithmeticError, np.linalg.LinAlgError) as exc:
        from orchestrator.errors import FmuLoadError, StructureError

        invalid = isinstance(exc, (FmuLoadError, StructureError))
        row["status"], row["error"] = (STATUS_INVALID if invalid else STATUS_FAILED), _one_line(exc)
    except Exception as exc:  # noqa: BLE001 - one case's trouble is that case's row, not the sweep's end
        # not a property of the case (a bug, a missing file on the worker, memory): rerun next time
        row["status"], row["error"] = STATUS_ERROR, _one_line(exc)
        _LOG.exception("case %s raised", spec["case_id"])
    row["wall_time"] = time.perf_counter() - t0
    return {"row": row, "timeseries": series}
