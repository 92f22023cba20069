"""The run's metadata, written by one module beside every result: what ran, with what, on what.

``run_metadata(info)`` describes a run from what its observers learn at set-up (:class:`RunInfo`): the
master, start, stop and step, every component's FMU (path, SHA-256, GUID, model, FMI version, generating
tool) with the parameter and start values the run set and every parameter's value in the run
(``parameter_values``: the value set, else the FMU's start value; what a replay draws the vehicles
with, so that it never guesses from the defaults of today's FMUs), the experiment's source file and the
files it is built on (``base``), each with its SHA-256,
the master's options, output interval and sample time (:func:`experiment_record`), and the versions of
Python, FMPy, pythonfmu and Traverse (:func:`environment`). The CSV recorder's status file
(``<csv>.status.json``) carries it under ``"run"``, beside how the run ended; the monolithic reference's
CSV has the same kind of status file, and the step study's and a sweep's JSON carry :func:`environment`.
A later addition (an interruption, an error estimate, a replay) extends this record instead of adding a
file of its own. ``FORMAT`` is its version: bump it when a key changes meaning or goes away.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

from components.file_cache import FileCache

from .fmi.direct import called_directly

FORMAT = "traverse-run/1"
_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: the process's umask, to give the status file the CSV's permissions


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


SHA256: FileCache[str] = FileCache("SHA-256 of files")


def file_sha256(path: str | Path) -> str | None:
    """The SHA-256 of a file (remembered while it is unchanged), None for a directory or a missing file."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        return SHA256.get(p, _sha256)
    except OSError:
        return None


def fmu_hash(path: str | Path) -> str:
    """The build hash of a project FMU (components.fmu.build.built_hash), else the sha256 of the file."""
    from components.fmu.build import built_hash

    h = built_hash(Path(path))
    return f"build:{h}" if h else "sha256:" + str(file_sha256(path))


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def environment() -> dict[str, Any]:
    """The record's format and the versions of what ran."""
    return {
        "format": FORMAT,
        "versions": {
            "python": platform.python_version(),
            "fmpy": _version("fmpy"),
            "pythonfmu": _version("pythonfmu"),
            "traverse": _version("traverse"),
        },
    }


def source_record(source: str | Path | None, bases: Any = None) -> dict[str, Any]:
    """The file a run was read from and its SHA-256, and the files it is built on (a scenario's ``base``
    chain, its own base first), each with its SHA-256: together they are what was run. ``bases`` None: the
    chain is read from the scenario file (``orchestrator.scenario_base``)."""
    if bases is None:
        from .scenario_base import base_chain

        bases = base_chain(source) if source and Path(source).suffix == ".toml" else ()
    return {
        "source": str(source) if source else None,
        "source_sha256": file_sha256(source) if source else None,
        "source_bases": [{"path": str(b), "sha256": file_sha256(b)} for b in bases],
    }


def experiment_record(experiment: Any) -> dict[str, Any]:
    """What only the experiment knows: its source file (and the files it is built on), the master's
    options, the output interval, the controllers' sample time and the tolerance asked for."""
    return {
        **source_record(experiment.source, getattr(experiment.description, "bases", ())),
        "algorithm_options": dict(experiment.algorithm_options),
        "output_interval": experiment.output_interval,
        "sample_time": experiment.sample_time,
        "tolerance": getattr(experiment, "tolerance", None),
    }


def run_metadata(info: Any) -> dict[str, Any]:
    """The record of a run from its :class:`~orchestrator.observers.RunInfo` (and the experiment's part
    of it, ``info.context``, when the run came from one)."""
    record = describe_run(info.structure, info.algorithm, info.start_time, info.stop_time, info.step_size, info.n_stop)
    record.update(info.context or {})
    return record


def describe_run(s: Any, algorithm: str, start: float, stop: float, step: float, steps: int) -> dict[str, Any]:
    """The record of a run of structure ``s`` with master ``algorithm`` from ``start`` to ``stop``."""
    components = {}
    for c in s.components:
        fmu = s.fmus[c.name]
        components[c.name] = {
            "fmu": str(c.fmu),
            "guid": fmu.guid,
            "model": fmu.model_name,
            "fmi_version": fmu.fmi_version,
            "sha256": file_sha256(c.fmu),
            "generation_tool": fmu.generation_tool,
            # a pythonfmu FMU's slave class called in this interpreter, or any FMU through its binary
            "called": "direct" if called_directly(fmu) else "binary",
            "step_multiple": c.step_multiple,
            "parameters": dict(c.parameters),
            "start_values": dict(c.start_values),
            "parameter_values": parameter_values(fmu, c.parameters),
        }
    return {
        **environment(),
        "algorithm": algorithm,
        "start": start,
        "stop": stop,
        "step": step,
        "steps": steps,
        "components": components,
        "connections": [f"{'.'.join(cn.source)} -> {'.'.join(cn.target)}" for cn in s.connections.values()],
    }


def parameter_values(fmu: Any, set_values: dict[str, Any]) -> dict[str, Any]:
    """Every parameter of ``fmu`` with the value a run used: the one it set, else the FMU's start value."""
    values = {}
    for v in fmu.variables.values():
        if v.causality in ("parameter", "structuralParameter"):
            value = set_values.get(v.name, v.start)
            values[v.name] = value.hex() if isinstance(value, bytes) else value
    return values


def write_json(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` atomically: a reader sees the old file or the new one, never half of one."""
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(record, indent=1, default=str) + "\n")
        os.chmod(tmp, 0o644 & ~_UMASK)  # mkstemp makes it private; a result file is as readable as the CSV
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def status_path(csv_path: str | Path) -> Path:
    """Where the status file of a results CSV is: ``<csv>.status.json`` beside it."""
    p = Path(csv_path)
    return p.with_name(p.name + ".status.json")


def add_to_status(csv_path: str | Path, **items: Any) -> None:
    """Add ``items`` to the status file of a results CSV (what is known only after its run ended: the
    error estimate), atomically like every write of it."""
    path = status_path(csv_path)
    status = json.loads(path.read_text(encoding="utf-8"))
    status.update(items)
    write_json(path, status)


def estimate_path(csv_path: str | Path) -> Path:
    """Where the error estimate of a results CSV is written per compared point: ``<csv>.estimate.csv``."""
    p = Path(csv_path)
    return p.with_name(p.name + ".estimate.csv")


def reference_record(scenario_path: str | Path, result: Any, *, stop: float, rtol: float) -> dict[str, Any]:
    """The record of a monolithic reference run (``traverse reference``)."""
    return {
        **environment(),
        "kind": "monolithic reference",
        **source_record(scenario_path),
        "start": 0.0,
        "stop": stop,
        "rtol": rtol,
        "rows": len(result.time),
        "wall_time": result.wall_time,
        "stats": dict(result.stats),
    }
