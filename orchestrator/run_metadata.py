"""The run's metadata, written by one module beside every result: what ran, with what, on what.

``run_metadata(info)`` describes a run from what its observers learn at set-up (:class:`RunInfo`): the
master, start, stop and step, every component's FMU (path, GUID, model, FMI version, generating tool) with
the parameter and start values the run set, and the versions of Python, FMPy, pythonfmu and Traverse.
The CSV recorder's status file (``<csv>.status.json``) carries it under ``"run"``, beside how the run ended;
a later addition (an interruption, an error estimate, a replay) extends this record instead of adding a
file of its own. ``FORMAT`` is its version: bump it when a key changes meaning or goes away.
"""
from __future__ import annotations

import json
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

FORMAT = "traverse-run/1"
_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: the process's umask, to give the status file the CSV's permissions


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def run_metadata(info: Any) -> dict[str, Any]:
    """The record of a run from its :class:`~orchestrator.observers.RunInfo`."""
    return describe_run(info.structure, info.algorithm, info.start_time, info.stop_time, info.step_size,
                        info.n_stop)


def describe_run(s: Any, algorithm: str, start: float, stop: float, step: float, steps: int) -> dict[str, Any]:
    """The record of a run of structure ``s`` with master ``algorithm`` from ``start`` to ``stop``."""
    components = {}
    for c in s.components:
        fmu = s.fmus[c.name]
        components[c.name] = {
            "fmu": str(c.fmu), "guid": fmu.guid, "model": fmu.model_name, "fmi_version": fmu.fmi_version,
            "generation_tool": fmu.generation_tool, "step_multiple": c.step_multiple,
            "parameters": dict(c.parameters), "start_values": dict(c.start_values),
        }
    return {
        "format": FORMAT, "algorithm": algorithm, "start": start, "stop": stop, "step": step, "steps": steps,
        "components": components,
        "connections": [f"{'.'.join(cn.source)} -> {'.'.join(cn.target)}" for cn in s.connections.values()],
        "versions": {"python": platform.python_version(), "fmpy": _version("fmpy"),
                     "pythonfmu": _version("pythonfmu"), "traverse": _version("traverse")},
    }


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
