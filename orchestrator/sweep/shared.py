"""Cases that share an upstream subsystem: the subsystem run once, replayed into each of them.

In the client, before any case runs, :func:`plan` loads every case's experiment and finds, for each, the
largest subsystem closed upstream (:func:`orchestrator.upstream.upstream_sets`) that another case of the
sweep has too, with the same fingerprint (:func:`orchestrator.upstream.fingerprint`: the same FMU files,
parameters, connections, events, time grid and master), and that can be replayed
(:func:`orchestrator.upstream.shareable`). Such cases get one recording task between them
(:func:`record_task`, the subsystem alone on a worker), and each replays it (:func:`replay_into`, called by
``run_case``), which gives the floats the whole case gives (``tests/test_upstream.py``).

A recording that fails (the subsystem diverged, or ran past the sweep's ``timeout``) is None, and its
cases then run whole, failing as they would have. A worker re-derives the fingerprint from its own files
and replays only when it is the recording's: a worker with other files than the client's runs the case
whole.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .spec import _LOG, Case, Sweep


@dataclass(frozen=True)
class Shared:
    """The subsystem a group of cases shares: its members and fingerprint, the case that records it."""

    members: tuple[str, ...]
    fingerprint: str
    recorder: str  # the case id whose spec the recording task loads

    @property
    def key(self) -> str:
        return f"traverse-upstream-{self.fingerprint[:16]}"


def plan(sweep: Sweep, cases: Sequence[Case], fmu_dir: str | Path | None = None) -> dict[str, Shared]:
    """Case id -> the subsystem it shares with at least one other case (cases sharing nothing are left out)."""
    from orchestrator.api import load_experiment
    from orchestrator.upstream import fingerprint, shareable, upstream_sets

    candidates: dict[str, list[tuple[tuple[str, ...], str]]] = {}
    for case in cases:
        try:
            experiment = load_experiment(case.scenario, build_stale=False, overrides=case.overrides, fmu_dir=fmu_dir)
        except Exception as exc:  # noqa: BLE001 - the case itself will say what is wrong with it
            _LOG.debug("case %s: not planned for sharing (%s)", case.case_id, exc)
            continue
        names = experiment.structure.names
        found = []
        for members in reversed(upstream_sets(experiment.structure)):  # the largest first
            ordered = tuple(n for n in names if n in members)
            if not shareable(experiment, ordered):
                found.append((ordered, fingerprint(experiment, ordered)))
        candidates[case.case_id] = found
    counts = Counter(fp for found in candidates.values() for _, fp in found)
    out: dict[str, Shared] = {}
    first: dict[str, str] = {}
    for case in cases:
        for subsystem, fp in candidates.get(case.case_id, ()):
            if counts[fp] > 1:
                out[case.case_id] = Shared(subsystem, fp, first.setdefault(fp, case.case_id))
                break
    return out


def record_task(spec: Mapping[str, Any], members: Sequence[str], expected: str):
    """On a worker: the recording of ``members`` in the case ``spec`` describes, or None where it cannot
    be made (the subsystem fails, the worker's files give another fingerprint). Never raises."""
    from orchestrator.api import load_experiment
    from orchestrator.upstream import fingerprint, record

    from .case import _Deadline, _resolve_ref

    try:
        experiment = load_experiment(
            _resolve_ref(spec["scenario"]), build_stale=False, overrides=spec["overrides"], fmu_dir=spec.get("fmu_dir")
        )
        got = fingerprint(experiment, members)
        if got != expected:
            _LOG.warning(
                "upstream %s: this worker's files give fingerprint %s: its cases run whole", expected[:12], got[:12]
            )
            return None
        # the sweep's timeout holds for the recording too: a leader that hangs must not keep its cases waiting
        deadline = [_Deadline(spec["timeout"])] if spec.get("timeout") else []
        return record(experiment, members, got, deadline)
    except Exception as exc:  # noqa: BLE001 - the cases then run whole and report their own failure
        _LOG.info("upstream %s not recorded (%s): its cases run whole", expected[:12], exc)
        return None


def replay_into(experiment, recording) -> tuple[Any, str]:
    """``experiment`` with the recording replayed, and the row's ``replayed`` text; or ``experiment``
    unchanged and '' where the recording is not of this experiment's subsystem."""
    from orchestrator.upstream import fingerprint, replayed, shareable

    members = recording.components
    if not set(members) <= set(experiment.structure.names) or shareable(experiment, members):
        return experiment, ""
    if fingerprint(experiment, members) != recording.fingerprint:
        return experiment, ""
    return replayed(experiment, recording), f"{', '.join(members)} from recording {recording.fingerprint[:12]}"
