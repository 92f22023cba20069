"""System structure: validation reports every problem at once with its location; the result is immutable."""

from __future__ import annotations

import dataclasses
import math

import pytest

from orchestrator.errors import StructureError
from orchestrator.structure import Component, Connection, Event, build_structure, describe


@pytest.fixture(scope="session")
def fmus(example_fmus):
    return example_fmus


def test_every_problem_at_once_with_locations_and_suggestions(fmus, tmp_path):
    missing = tmp_path / "nowhere.fmu"
    comps = [
        Component(
            "G",
            fmus["example_gain"],
            parameters={"kk": 1.0, "u": 2.0},
            start_values={"y": 0.0},
            location="s.toml: components.G",
        ),
        Component("G", fmus["example_gain"], location="s.toml: components.G2"),
        Component(
            "I", fmus["example_integrator"], step_multiple=0, parameters={"k": "two"}, location="s.toml: components.I"
        ),
        Component("M", missing, location="s.toml: components.M"),
        Component("R", fmus["example_rpm_source"], location="s.toml: components.R"),
        Component("S", fmus["example_switch"], start_values={"on": 1}, location="s.toml: components.S"),
        Component("Sh", fmus["example_shaft"], location="s.toml: components.Sh"),
    ]
    conns = [
        Connection(("Gx", "y"), ("I", "u"), "s.toml: connections[0]"),
        Connection(("G", "yy"), ("I", "u"), "s.toml: connections[1]"),
        Connection(("R", "speed"), ("G", "u"), "s.toml: connections[2]"),
        Connection(("G", "u"), ("Sh", "speed"), "s.toml: connections[3]"),
        Connection(("G", "y"), ("S", "on"), "s.toml: connections[4]"),
        Connection(("M", "y"), ("S", "a"), "s.toml: connections[5]"),
    ]
    events = [
        Event(0.5, ("I", "initial.x"), 1.0, "s.toml: events[0]"),
        Event(0.5, ("Sh", "angle"), 1.0, "s.toml: events[1]"),
        Event(0.5, ("S", "a"), 1.0, "s.toml: events[2]"),
        Event(math.inf, ("S", "b"), 1.0, "s.toml: events[3]"),
    ]
    with pytest.raises(StructureError) as err:
        build_structure(comps, conns, events)
    problems = err.value.problems
    expected = [
        "s.toml: components.G: example_gain.fmu: parameter 'kk': no such variable (did you mean 'k'?)",
        "s.toml: components.G: example_gain.fmu: parameter 'u': causality is 'input', not 'parameter' "
        "(set inputs under start_values)",
        "s.toml: components.G: example_gain.fmu: start value 'y': causality is 'output', not 'input'",
        "s.toml: components.G2: duplicate component name 'G' (first declared at s.toml: components.G)",
        "s.toml: components.I: step_multiple 0: expected a positive integer",
        "s.toml: components.I: example_integrator.fmu: parameter 'k': Real variable: expected a number, got 'two'",
        f"s.toml: components.M: {missing}: no such file",
        "s.toml: components.S: example_switch.fmu: start value 'on': Boolean variable: expected true or false, got 1",
        "s.toml: connections[0] (Gx.y -> I.u): source Gx.y: no component 'Gx' (did you mean 'G'?)",
        "s.toml: connections[1] (G.yy -> I.u): source G.yy (example_gain.fmu): no variable 'yy' (did you mean 'y'?)",
        "s.toml: connections[1] (G.yy -> I.u): input I.u already has a source: Gx.y -> I.u "
        "(at s.toml: connections[0]); one source per input",
        "s.toml: connections[2] (R.speed -> G.u): incompatible units 'rpm' [s-1.rad] -> '1' [1]",
        "s.toml: connections[3] (G.u -> Sh.speed): source G.u (example_gain.fmu): causality is 'input', "
        "expected output",
        "s.toml: connections[4] (G.y -> S.on): types differ: G.y is Real, S.on is Boolean",
        "s.toml: events[0]: event target I.initial.x (example_integrator.fmu): a fixed parameter cannot change "
        "during a run (only tunable ones)",
        "s.toml: events[1]: event target Sh.angle (example_shaft.fmu): causality is 'output', "
        "expected input or parameter",
        "s.toml: events[2]: event target S.a (example_switch.fmu): the input is connected (M.y -> S.a), so the "
        "connection would overwrite the event's value",
        "s.toml: events[3]: time inf: expected a finite number of seconds",
    ]
    assert sorted(problems) == sorted(expected), "\n".join(problems)
    assert str(err.value).startswith(f"{len(expected)} problem(s) in the system structure:")


def test_a_valid_structure_is_immutable_and_resolved(fmus):
    s = build_structure(
        [
            Component("R", fmus["example_rpm_source"]),
            Component("Sh", fmus["example_shaft"]),
            Component("G", fmus["example_gain"], parameters={"k": 2.0}),
        ],
        [Connection("R.speed", "Sh.speed")],
    )
    assert s.names == ("R", "Sh", "G")
    assert list(s.connections) == [("Sh", "speed")]
    assert s.conversions[("Sh", "speed")] == pytest.approx((2 * math.pi / 60, 0.0), rel=1e-15)
    assert s.unconnected_inputs() == (("G", "u"),)
    assert s.fmus["G"].variables["y"].dependencies == ("u",)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.components = ()
    with pytest.raises(TypeError):
        s.connections[("G", "u")] = None
    with pytest.raises(TypeError):
        s.component("G").parameters["k"] = 3.0


def test_describe_lists_components_connections_conversions_and_open_inputs(fmus):
    s = build_structure(
        [
            Component("R", fmus["example_rpm_source"], parameters={"value": 120.0}, location="s.toml: R"),
            Component("Sh", fmus["example_shaft"], step_multiple=2),
            Component("S", fmus["example_switch"], start_values={"a": 3.0}),
        ],
        [Connection("R.speed", "Sh.speed")],
        [Event(1.0, "S.on", True)],
    )
    text = describe(s)
    assert "R   " in text and "step multiple 2" in text and "[s.toml: R]" in text
    assert "parameters: value = 120.0" in text
    assert "R.speed -> Sh.speed   [rpm -> rad/s]   x 0.10471975511965977" in text
    assert "t = 1.0 s: S.on = True" in text
    assert "S.on: start False" in text and "S.a [1]: start 3.0 (given)" in text


def test_radian_to_dimensionless_is_incompatible(fmus):
    # FMI counts rad as a base unit of its own: an angle does not silently become a pure number
    with pytest.raises(StructureError, match=r"incompatible units 'rad' \[rad\] -> '1' \[1\]"):
        build_structure(
            [Component("Sh", fmus["example_shaft"]), Component("S", fmus["example_switch"])],
            [Connection("Sh.angle", "S.b")],
        )
