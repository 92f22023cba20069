"""The exchange's call order (``orchestrator.algorithms.plan.schedule``) on random systems.

``schedule`` keeps counters (unmet needs per variable, blocked variables per call key) so that a convoy of
32 tractors is ordered in milliseconds. Its calls must be those of the plain definition it replaced,
written out below as ``rescan``: every pass over the keys rescans every remaining variable. Both are held
to the invariants an exchange needs, independently of either: each variable called exactly once, in a call
of its own component, direction and type; a set after the get of its source; a get after the sets of the
inputs it depends on.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.algorithms.plan import Call, Exchange, schedule
from orchestrator.errors import OrchestratorError
from orchestrator.fmi import ALL_CALL_TYPES


def rescan(structure, names, ex, feedthrough):
    """The definition: the previous implementation, verbatim but for its docstring."""
    s = structure
    gets, sets = set(ex.outputs), set(ex.inputs)
    needs = {}
    for node in ex.inputs:
        src = s.connections[node].source
        needs[("set", node)] = [("get", src)] if src in gets else []
    for node in ex.outputs:
        needs[("get", node)] = [("set", (node[0], u)) for u in feedthrough[node] if (node[0], u) in sets]
    groups = {}
    for direction, nodes in (("get", ex.outputs), ("set", ex.inputs)):
        for node in nodes:
            kind = s.variable(*node).call_type
            groups.setdefault((node[0], direction, kind), []).append((direction, node))
    pos = {n: i for i, n in enumerate(names)}
    keys = sorted(groups, key=lambda k: (pos[k[0]], k[1], ALL_CALL_TYPES.index(k[2])))
    done = set()
    remaining = {key: list(nodes) for key, nodes in groups.items()}
    calls = []

    def emit(key, nodes):
        calls.append(Call(key[0], key[1], key[2], [node[1][1] for node in nodes]))
        done.update(nodes)
        remaining[key] = [x for x in remaining[key] if x not in done]

    def unblocks(part, pending):
        after = done | set(part)
        return any(set(needs[x]) & set(part) and all(p in after for p in needs[x]) for x in pending)

    while any(remaining.values()):
        progressed = False
        for key in keys:
            left = remaining[key]
            if left and all(p in done for x in left for p in needs[x]):
                emit(key, list(left))
                progressed = True
        if progressed:
            continue
        pending = [x for key in keys for x in remaining[key]]
        waited = {p for x in pending for p in needs[x]}
        for rule in ("unblocks", "waited", "any"):
            for key in sorted(keys, key=lambda k: k[1] != "get"):
                ready = [
                    x for x in remaining[key] if all(p in done for p in needs[x]) and (rule == "any" or x in waited)
                ]
                if ready and (rule != "unblocks" or unblocks(ready, pending)):
                    emit(key, ready)
                    break
            else:
                continue
            break
        else:
            raise OrchestratorError("exchange cannot be ordered: cyclic dependencies")
    return calls


@st.composite
def systems(draw, acyclic: bool = True):
    """(structure, names, exchange, feedthrough): components with ranked variables. Acyclic: a connection
    reads an output of lower rank than its input, an output depends on inputs of lower rank than itself."""
    n = draw(st.integers(1, 5))
    names = [f"c{i}" for i in range(n)]
    draw(st.randoms()).shuffle(names)  # the components' order is not their numbering
    types = st.sampled_from(["Real", "Integer", "Boolean", "String"])
    rank, call_type = {}, {}
    outputs, inputs = [], []
    for c in names:
        for j in range(draw(st.integers(0, 5))):
            node = (c, f"y{j}")
            outputs.append(node)
            rank[node], call_type[node] = draw(st.integers(0, 12)), draw(types)
        for j in range(draw(st.integers(0, 5))):
            node = (c, f"u{j}")
            inputs.append(node)
            rank[node], call_type[node] = draw(st.integers(0, 12)), draw(types)
    connections = {}
    for u in inputs:
        sources = [y for y in outputs if (not acyclic or rank[y] < rank[u])]
        if sources and draw(st.integers(0, 4)):
            connections[u] = SimpleNamespace(source=draw(st.sampled_from(sources)))
    feedthrough = {}
    for y in outputs:
        own = [u[1] for u in inputs if u[0] == y[0] and (not acyclic or rank[u] < rank[y])]
        feedthrough[y] = tuple(draw(st.lists(st.sampled_from(own), unique=True))) if own else ()
    # most of the system's variables in the exchange (as in a master's), in an order of their own
    rng = draw(st.randoms())
    ex_inputs = [u for u in connections if rng.random() < 0.9]
    ex_outputs = [y for y in outputs if rng.random() < 0.9]
    rng.shuffle(ex_inputs)
    rng.shuffle(ex_outputs)
    structure = SimpleNamespace(
        connections=connections, variable=lambda c, v: SimpleNamespace(call_type=call_type[(c, v)])
    )
    return structure, names, Exchange(tuple(ex_inputs), tuple(ex_outputs)), feedthrough


def _check_order(structure, ex, feedthrough, calls):
    """The invariants of an exchange's calls, from the exchange itself."""
    position = {}
    for i, call in enumerate(calls):
        assert call.variables, "an empty call"
        for v in call.variables:
            node = (call.component, v)
            assert structure.variable(*node).call_type == call.type
            assert (call.direction, node) not in position, f"{node} called twice"
            position[(call.direction, node)] = i
    assert set(position) == {("get", y) for y in ex.outputs} | {("set", u) for u in ex.inputs}
    for u in ex.inputs:
        src = structure.connections[u].source
        if src in ex.outputs:
            assert position[("get", src)] < position[("set", u)], f"{u} set before its source {src} was read"
    for y in ex.outputs:
        for u in feedthrough[y]:
            if (y[0], u) in ex.inputs:
                assert position[("set", (y[0], u))] < position[("get", y)], f"{y} read before its input {u}"


@settings(max_examples=100, deadline=None)
@given(systems())
def test_the_calls_are_the_rescans_and_keep_every_dependency(system):
    structure, names, ex, feedthrough = system
    calls = schedule(structure, names, ex, feedthrough)
    assert calls == rescan(structure, names, ex, feedthrough)
    _check_order(structure, ex, feedthrough, calls)


@settings(max_examples=60, deadline=None)
@given(systems(acyclic=False))
def test_with_loops_both_order_the_same_calls_or_both_refuse(system):
    structure, names, ex, feedthrough = system
    try:
        expected = rescan(structure, names, ex, feedthrough)
    except OrchestratorError:
        with pytest.raises(OrchestratorError, match="cyclic dependencies"):
            schedule(structure, names, ex, feedthrough)
        return
    calls = schedule(structure, names, ex, feedthrough)
    assert calls == expected
    _check_order(structure, ex, feedthrough, calls)


def _system(names, inputs, outputs, feedthrough, connections):
    """A structure of Real variables, the exchange and feedthrough for ``schedule``."""
    structure = SimpleNamespace(
        connections={u: SimpleNamespace(source=y) for u, y in connections.items()},
        variable=lambda c, v: SimpleNamespace(call_type="Real"),
    )
    return structure, names, Exchange(tuple(inputs), tuple(outputs)), feedthrough


def test_a_partial_write_unblocks_only_a_read_with_all_its_inputs_written():
    # c0 and c2 feed each other: c0.y0 -> c2.u4 -> c2.y1 -> c0.u1 -> c0.y2. After the partial read of
    # c0.y0, writing c0.u0 (ready, feeding c0.y2) would not make c0.y2 ready, which waits for c0.u1 too;
    # writing c2.u4 makes c2.y1 ready. Found by hypothesis against a version that took "makes a reader
    # ready" as "is read by one".
    system = _system(
        ["c0", "c1", "c2", "c3"],
        [("c0", "u0"), ("c0", "u1"), ("c2", "u1"), ("c2", "u4")],
        [("c0", "y0"), ("c0", "y1"), ("c0", "y2"), ("c2", "y0"), ("c2", "y1"), ("c2", "y2"), ("c2", "y3")],
        {("c0", "y0"): (), ("c0", "y1"): (), ("c0", "y2"): ("u0", "u1"), ("c2", "y0"): (), ("c2", "y1"): ("u4",)}
        | {("c2", "y2"): (), ("c2", "y3"): ()},
        {
            ("c0", "u0"): ("c0", "y0"),
            ("c0", "u1"): ("c2", "y1"),
            ("c2", "u1"): ("c2", "y1"),
            ("c2", "u4"): ("c0", "y0"),
        },
    )
    calls = schedule(*system)
    assert [(c.component, c.direction, c.variables) for c in calls] == [
        ("c0", "get", ["y0"]),
        ("c2", "set", ["u4"]),
        ("c2", "get", ["y0", "y1", "y2", "y3"]),
        ("c2", "set", ["u1"]),
        ("c0", "set", ["u0", "u1"]),
        ("c0", "get", ["y1", "y2"]),
    ]
    assert calls == rescan(*system)
    _check_order(system[0], system[2], system[3], calls)
