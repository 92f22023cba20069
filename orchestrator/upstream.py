"""Upstream subsystems shared between runs: recorded once, replayed into each run that has the same one.

In a convoy the leader never waits for a follower: the leader's tractor takes no input from outside itself.
Of a sweep over the follower's look-ahead, every case with the same terrain has the same leader, computed
again each time. Here such a part is found, named and replayed:

* :func:`upstream_sets`: the subsystems closed upstream (every input of a member is fed by a member or by
  nothing), the ancestors of each component, smallest first, the whole system left out;
* :func:`fingerprint`: a hash of everything a subsystem's run depends on: each member's FMU file (its
  build hash or sha256), parameters, start values, step multiple and the rest of its component entry, the
  connections and events into it, its members' order and coupling groups in the master's plan of the whole
  system, the time grid, the master and its options. Equal fingerprints: the same run, value for value;
* :func:`shareable`: whether a subsystem can be replayed: every output read outside it has no direct
  feedthrough between the points (what a sweep reads after the member stepped is then the point's value;
  initial dependencies do not matter, an exchange reads after it set them), every member an FMI 2.0
  co-simulation FMU, and a master whose decisions about the part do not depend on the rest;
* :func:`record`: the subsystem run alone, every output of every member kept at every communication point
  (a :class:`.fmi.recorded.Recording`);
* :func:`replayed`: the experiment with the subsystem's members replayed from a recording
  (:class:`.fmi.recorded.RecordedInstance`), the connections and events into them dropped.

Why a replay gives the same floats: a master steps, reads and sets a component that takes no input from
the rest in the same order at the same times whatever the rest is (its coupling groups are its own; the
order of the units keeps the members' places); the values the rest reads from it are those the recording holds
(above). ``tests/test_upstream.py`` checks it bit for bit on every master that allows it, on the paper's
scenario and on convoy_8's first tractors.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .experiment import Experiment, run_experiment
from .fmi.recorded import RECORDED_KINDS, Recording
from .observers import Observer
from .run_metadata import fmu_hash
from .structure import SystemStructure

FINGERPRINT_FORMAT = "traverse-upstream-1"


def upstream_sets(structure: SystemStructure) -> list[frozenset[str]]:
    """The distinct ancestor sets (a component and every component its inputs come from, transitively)
    that are not the whole system, smallest first (ties in structure order)."""
    feeds: dict[str, set[str]] = {n: set() for n in structure.names}
    for (target, _), cn in structure.connections.items():
        if cn.source[0] != target:
            feeds[target].add(cn.source[0])
    everything = frozenset(structure.names)
    seen: list[frozenset[str]] = []
    for name in structure.names:
        closed, todo = {name}, [name]
        while todo:
            for src in feeds[todo.pop()]:
                if src not in closed:
                    closed.add(src)
                    todo.append(src)
        found = frozenset(closed)
        if found != everything and found not in seen:
            seen.append(found)
    position = {n: i for i, n in enumerate(structure.names)}
    return sorted(seen, key=lambda s: (len(s), min(position[n] for n in s)))


def boundary(structure: SystemStructure, members: Iterable[str]) -> list[tuple[str, str]]:
    """The outputs of ``members`` that feed a component outside them."""
    inside = set(members)
    return sorted(
        {
            cn.source
            for (target, _), cn in structure.connections.items()
            if cn.source[0] in inside and target not in inside
        }
    )


def shareable(experiment: Experiment, members: Iterable[str]) -> str:
    """'' when ``members`` can be replayed in ``experiment``, else why not."""
    from .algorithms import ALGORITHMS

    structure = experiment.structure
    inside = set(members)
    master = ALGORITHMS[experiment.algorithm](**experiment.algorithm_options)
    if master.hold.system_wide:
        return f"the master {experiment.algorithm!r} holds inputs by what happens anywhere in the system"
    for name in sorted(inside):
        info = structure.fmus[name]
        if not info.fmi_version.startswith("2") or info.interface != "CoSimulation":
            return f"{name} is not an FMI 2.0 co-simulation FMU"
        odd = [v.name for v in info.outputs if v.kind not in RECORDED_KINDS]
        if odd:
            return f"{name}'s output {odd[0]} is of a type a recording does not hold"
    # Inside an exchange (a communication point, the initialization) an output is read after every input
    # it depends on was set there, and none of those is set again in it: the value read for the rest is
    # the one recorded after it, whatever the dependencies (so the initial ones do not matter). Between
    # the points, a Gauss-Seidel sweep reads an output after its component stepped, from the inputs the
    # component held for the step: the recorded value only when the output does not depend on them.
    for comp, var in boundary(structure, inside):
        if structure.fmus[comp].feedthrough(var):
            return f"{comp}.{var} is read outside and depends directly on an input"
    for (target, _), cn in structure.connections.items():
        if target in inside and cn.source[0] not in inside:
            return f"{target} takes an input from outside ({'.'.join(cn.source)})"
    return ""


def fingerprint(experiment: Experiment, members: Iterable[str]) -> str:
    """The hash of everything the run of ``members`` inside ``experiment`` depends on (module docstring)."""
    from .algorithms.graph import coupling_groups, unit_order

    s = experiment.structure
    inside = set(members)
    groups = coupling_groups(s)
    order = [[n for n in unit if n in inside] for unit in unit_order(s, groups)]
    doc: dict[str, Any] = {
        "format": FINGERPRINT_FORMAT,
        "grid": [repr(experiment.start), repr(experiment.stop), repr(experiment.step)],
        "algorithm": experiment.algorithm,
        "options": sorted((k, repr(v)) for k, v in experiment.algorithm_options.items()),
        "order": [u for u in order if u],
        "groups": [[n for n in g if n in inside] for g in groups if set(g) & inside],
        "components": [],
        "connections": sorted(
            [".".join(t), ".".join(cn.source), repr(s.conversions.get(t))]
            for t, cn in s.connections.items()
            if t[0] in inside
        ),
        "events": [[repr(ev.time), ".".join(ev.target), repr(ev.value)] for ev in s.events if ev.target[0] in inside],
    }
    for c in s.components:
        if c.name not in inside:
            continue
        fields = {f.name: getattr(c, f.name) for f in dataclasses.fields(c) if f.name not in ("fmu", "location")}
        doc["components"].append(
            {
                "fmu": fmu_hash(Path(c.fmu)),
                "interface": s.fmus[c.name].interface,
                **{
                    k: sorted((str(a), repr(b)) for a, b in v.items()) if hasattr(v, "items") else repr(v)
                    for k, v in fields.items()
                },
            }
        )
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def restricted(structure: SystemStructure, members: Iterable[str]) -> SystemStructure:
    """The subsystem ``members`` (closed upstream) as a structure of its own."""
    inside = set(members)
    return dataclasses.replace(
        structure,
        components=tuple(c for c in structure.components if c.name in inside),
        connections=MappingProxyType({t: cn for t, cn in structure.connections.items() if t[0] in inside}),
        events=tuple(ev for ev in structure.events if ev.target[0] in inside),
        conversions=MappingProxyType({t: v for t, v in structure.conversions.items() if t[0] in inside}),
        fmus=MappingProxyType({n: info for n, info in structure.fmus.items() if n in inside}),
    )


class _Everything(Observer):
    """Every output of the run at every communication point, as the run's reader gives it."""

    def on_setup(self, run) -> None:
        self.names = list(run.output_names)
        self._read = run.reader(self.names)
        self.rows: list[list] = []

    def on_step(self, n: int, t: float) -> None:
        self.rows.append(self._read())

    def on_end(self, n: int, t: float) -> None:
        pass

    def on_failure(self, n: int, t: float, error: BaseException) -> None:
        pass


def record(
    experiment: Experiment,
    members: Sequence[str],
    known_fingerprint: str | None = None,
    observers: Sequence[Observer] = (),
) -> Recording:
    """Run the subsystem ``members`` of ``experiment`` alone and keep every output of it at every
    communication point (``observers`` watch that run too: a deadline). Raises what the run raises (the
    subsystem fails as it would inside the system)."""
    members = tuple(n for n in experiment.structure.names if n in set(members))
    sub = experiment.replace(structure=restricted(experiment.structure, members), tolerance=None)
    everything = _Everything()
    run_experiment(sub, [everything, *observers])
    points = round((experiment.stop - experiment.start) / experiment.step) + 1
    if len(everything.rows) != points:
        raise RuntimeError(f"the recording run gave {len(everything.rows)} points, not {points}")
    columns = list(zip(*everything.rows))  # at least one point: checked above
    return Recording(
        fingerprint=known_fingerprint or fingerprint(experiment, members),
        components=members,
        start=experiment.start,
        step=experiment.step,
        points=points,
        series=MappingProxyType(dict(zip(everything.names, map(tuple, columns)))),
    )


def replayed(experiment: Experiment, recording: Recording) -> Experiment:
    """``experiment`` with the recording's components replayed from it (the caller has checked that the
    recording's fingerprint is the one of these components in this experiment)."""
    inside = set(recording.components)
    s = experiment.structure
    # the connections into them go (they would couple them into groups again); their events stay, so that
    # the master stops at the same points (the replay takes the values as it takes its parameters)
    structure = dataclasses.replace(
        s,
        connections=MappingProxyType({t: cn for t, cn in s.connections.items() if t[0] not in inside}),
        conversions=MappingProxyType({t: v for t, v in s.conversions.items() if t[0] not in inside}),
    )
    return experiment.replace(structure=structure, recorded=recording)
