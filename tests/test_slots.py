"""Slot contracts (orchestrator/slots.py, orchestrator/slot_contracts.toml): the contracts are the template's
own needs, the project's FMUs fit them, a wrong FMU is rejected with every problem at once (by check_slot,
`traverse check-slot` and the scenario expansion), convertible units are accepted and converted (connections
and the template's parameters), optional variables are left unwired, and swapping one slot changes nothing else.
"""

from __future__ import annotations

import hashlib
import math
import zipfile
from pathlib import Path

import pytest

from components.fmu.build import ALL_FMUS, FMUS, FmuSpec, build_all, build_fmu
from components.models import ComponentModel, Var
from components.tractor import STATE_NAMES
from orchestrator.api import prepare_system
from orchestrator.cli import main
from orchestrator.errors import ScenarioError
from orchestrator.fmi import read_fmu
from orchestrator.slots import check_info, check_slot, contract, contracts, conversions, template_parameter
from orchestrator.vehicles import INTERNAL_WIRING, LEADER_WIRING, driver_parameters, trim_parameters

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "leader_follower.toml"
ROLE = {"leader_driver": "leader_driver", "follower": "follower", "follower_rigid": "follower"}


@pytest.fixture(scope="module")
def fmu_dir(project_fmu_dir):
    return project_fmu_dir


# ------------------------------------------------------------------------------------------------------
# the contracts are the template's needs


def test_contracts_cover_exactly_what_the_template_wires_and_sets():
    used = set()
    for a, av, b, bv in INTERNAL_WIRING:
        src, tgt = contract(a).variable(av, "output"), contract(b).variable(bv, "input")
        assert src is not None and tgt is not None, (a, av, b, bv)
        assert src.type == tgt.type
        assert not src.optional or tgt.optional, f"{a}.{av} is optional but feeds the required {b}.{bv}"
        used |= {(a, av, "output"), (b, bv, "input")}
    for a, av, bv in LEADER_WIRING:
        src, tgt = contract(a).variable(av, "output"), contract("controller", "follower").variable(bv, "input")
        assert src is not None and not src.optional and tgt is not None
        used |= {(a, av, "output"), ("controller", bv, "input")}
    state = dict.fromkeys(STATE_NAMES, 1.0)
    for slot, values in trim_parameters(state, 9).items():
        for name in values:
            assert contract(slot).variable(name, "parameter") is not None, (slot, name)
            used.add((slot, name, "parameter"))
    driver = driver_parameters(
        {
            "schedule_t": [0.0],
            "schedule_throttle": [0.9],
            "schedule_gear": [9],
            "waypoints": [[1.0, 2.0]],
            "switch_times": [],
        }
    )
    for name in driver:
        assert contract("controller", "leader_driver").variable(name, "parameter") is not None
        used.add(("controller", name, "parameter"))
    # nothing is required that the template does not use
    for (slot, role), c in contracts().items():
        for v in c.variables:
            if not v.optional:
                assert (slot, v.name, v.causality) in used, (slot, role, v.name)


@pytest.mark.parametrize("spec", ALL_FMUS, ids=lambda s: s.key)
def test_project_fmus_fit_their_slots(fmu_dir, spec):
    role = ROLE.get(spec.key)
    path = spec.path(fmu_dir)
    assert check_slot(path, spec.slot, role) == []
    if spec in FMUS:  # the paper's FMUs declare the slots' units exactly: nothing to convert
        assert conversions(read_fmu(path), spec.slot, role) == []


def test_the_alternatives_declare_other_units_on_purpose(fmu_dir):
    engine = {line.split(":")[0] for line in conversions(read_fmu(fmu_dir / "engine_table.fmu"), "engine")}
    assert engine == {"input 'transmission_input_speed'", "output 'speed'", "parameter 'initial.speed'"}
    rigid = conversions(read_fmu(fmu_dir / "follower_rigid.fmu"), "controller", "follower")
    assert rigid == [f"output 'steering_angle': rad -> deg (x {180 / math.pi!r})"]


# ------------------------------------------------------------------------------------------------------
# a deliberately wrong FMU


class WrongEngine(ComponentModel):
    """An engine that gets five things wrong (and the rest right)."""

    name = "engine"
    model_name = "TraverseTestWrongEngine"
    description = "Engine with a missing output, a wrong unit, an output where an input belongs, a wrong type"
    INPUTS = (
        Var("throttle", "Real", "input", "1", "Throttle", 0.0),
        Var("pump_torque", "Real", "input", None, "Pump load, declared without a unit", 0.0),
        Var("clutch_locked", "Real", "input", "1", "Declared Real instead of Boolean", 1.0),
        Var("transmission_input_speed", "Real", "input", "m", "A speed declared in metres", 0.0),
    )
    OUTPUTS = (
        Var("speed", "Real", "output", "rpm", "Engine speed (rpm converts: fine)"),
        Var("clutch_torque", "Real", "output", "N.m", "An output where the slot needs an input"),
        Var("speed_rpm", "Real", "output", "W", "Optional, but declared in watts"),
    )  # no "torque"
    EXTRA_PARAMETERS = (Var("initial.speed", "Real", "parameter", "rad/s", "Start speed", 200.0, variability="fixed"),)

    def _build_physics(self, params):
        pass

    def _compute_outputs(self):
        return {"speed": 2000.0, "clutch_torque": 0.0, "speed_rpm": 0.0}


@pytest.fixture(scope="module")
def wrong_engine(tmp_path_factory):
    return build_fmu(FmuSpec("wrong_engine", WrongEngine, "engine"), tmp_path_factory.mktemp("wrong"))


EXPECTED = {
    "clutch_torque": "input 'clutch_torque' is an output, the slot needs an input",
    "clutch_locked": "input 'clutch_locked' is Real, the slot needs Boolean",
    "transmission_input_speed": "input 'transmission_input_speed' unit 'm' [m] is incompatible with the slot's 'rad/s'",
    "pump_torque": "input 'pump_torque' has no unit; the slot needs 'N.m'",
    "torque": "output 'torque' is missing (the slot requires a Real output [N.m]",
    "speed_rpm": "output 'speed_rpm' (optional, but if declared it must fit) unit 'W'",
}


def test_a_wrong_fmu_is_rejected_with_every_problem(wrong_engine):
    problems = check_slot(wrong_engine, "engine")
    assert len(problems) == len(EXPECTED), problems
    for var, text in EXPECTED.items():
        hits = [p for p in problems if text in p]
        assert len(hits) == 1, (var, problems)
        assert hits[0].startswith("slot 'engine': wrong_engine.fmu: ")


def test_check_slot_command_lists_every_problem_and_fails(wrong_engine, fmu_dir, capsys):
    assert main(["check-slot", str(wrong_engine), "engine"]) == 2
    out = capsys.readouterr().out
    assert f"does not fit slot 'engine': {len(EXPECTED)} problem(s)" in out
    assert all(text in out for text in EXPECTED.values())
    assert main(["check-slot", str(fmu_dir / "engine_table.fmu"), "engine"]) == 0
    out = capsys.readouterr().out
    assert "fits slot 'engine'" in out and "output 'speed': rpm -> rad/s" in out
    assert main(["check-slot", str(fmu_dir / "follower.fmu"), "controller", "--role", "leader_driver"]) == 2
    assert "parameter 'driver.schedule' is missing" in capsys.readouterr().out
    assert main(["check-slot", str(fmu_dir / "engine.fmu"), "wheel"]) == 2
    assert "unknown slot 'wheel': expected one of engine, clutch_transmission" in capsys.readouterr().err


def test_a_scenario_with_a_wrong_fmu_in_a_slot_lists_every_problem(wrong_engine, fmu_dir):
    with pytest.raises(ScenarioError) as info:
        prepare_system(
            PAPER,
            fmu_dir=fmu_dir,
            overrides={"vehicles.leader.fmus.engine": str(wrong_engine), "vehicles.follower.fmus.controller": "engine"},
        )
    problems = info.value.problems
    leader = [p for p in problems if "vehicles.leader.fmus.engine: slot 'engine': wrong_engine.fmu" in p]
    assert len(leader) == len(EXPECTED)
    follower = [
        p for p in problems if "vehicles.follower.fmus.controller: slot 'controller' (role 'follower'): engine.fmu" in p
    ]
    # 3 own-pose inputs missing, 'speed' an output and in rad/s (two problems), 'throttle' an input, 3 commands
    # missing, 4 leader inputs missing
    assert len(follower) == 3 + 2 + 1 + 3 + 4
    assert len(problems) == len(leader) + len(follower)


def test_a_unit_without_a_definition_cannot_be_converted(fmu_dir, tmp_path):
    src = fmu_dir / "engine_table.fmu"
    dst = tmp_path / "engine_table_nodefs.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index('<Unit name="rpm">')
                data = (text[:start] + text[text.index("</Unit>", start) + len("</Unit>") :]).encode()
            zout.writestr(item, data)
    problems = [p for p in check_slot(dst, "engine") if "no <Unit> definition" in p]
    assert {p.split("'")[3] for p in problems} == {"transmission_input_speed", "speed", "initial.speed"}


# ------------------------------------------------------------------------------------------------------
# convertible units


class DegreeBody(ComponentModel):
    """A body declaring its heading in deg, driver speeds in rpm, tractions in kN and no unit on a slip."""

    name = "body"
    model_name = "TraverseTestDegreeBody"
    description = "Body interface in other units"
    INPUTS = (
        Var("sprocket_torque_left", "Real", "input", "N.m", "", 0.0),
        Var("sprocket_torque_right", "Real", "input", "N.m", "", 0.0),
    )
    OUTPUTS = tuple(
        Var(n, "Real", "output", u, "")
        for n, u in (
            ("x", "m"),
            ("y", "m"),
            ("heading", "deg"),
            ("speed", "m/s"),
            ("sprocket_speed_left", "rpm"),
            ("sprocket_speed_right", "rpm"),
            ("traction_force_left", "kN"),
            ("traction_force_right", "kN"),
            ("slip_left", None),
        )
    )
    EXTRA_PARAMETERS = tuple(
        Var(n, "Real", "parameter", u, "", 0.0, variability="fixed")
        for n, u in (("initial.x", "m"), ("initial.y", "m"), ("initial.heading", "deg"))
    )

    def _build_physics(self, params):
        pass

    def _compute_outputs(self):
        return {v.name: 0.0 for v in self.OUTPUTS}


def test_convertible_units_fit_and_the_template_values_are_converted(tmp_path):
    path = build_fmu(FmuSpec("degree_body", DegreeBody, "body"), tmp_path)
    assert check_slot(path, "body") == []
    info = read_fmu(path)
    lines = conversions(info, "body")
    assert f"output 'heading': deg -> rad (x {math.pi / 180!r})" in lines
    assert "output 'traction_force_left': kN -> N (x 1000.0)" in lines
    assert f"output 'sprocket_speed_right': rpm -> rad/s (x {math.pi / 30!r})" in lines
    assert len(lines) == 6  # heading, 2 speeds, 2 forces, initial.heading; slip_left ('1') has no unit: fine
    assert template_parameter(info, "body", None, "initial.heading", 0.5) == pytest.approx(28.64788975654116, rel=1e-15)
    assert template_parameter(info, "body", None, "initial.x", 70.0) == 70.0


# ------------------------------------------------------------------------------------------------------
# swapping a slot


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_building_an_alternative_changes_no_other_fmu(tmp_path):
    build_all(tmp_path, specs=FMUS)
    before = {s.key: _sha(s.path(tmp_path)) for s in FMUS}
    spec = next(s for s in ALL_FMUS if s.key == "engine_table")
    build_fmu(spec, tmp_path)
    assert {s.key: _sha(s.path(tmp_path)) for s in FMUS} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"{s.key}.fmu" for s in FMUS] + ["engine_table.fmu"])


def test_swapping_the_engine_changes_only_that_slot(fmu_dir):
    _, base = prepare_system(PAPER, fmu_dir=fmu_dir)
    _, swapped = prepare_system(PAPER, fmu_dir=fmu_dir, overrides={"vehicles.leader.fmus.engine": "engine_table"})
    assert base.names == swapped.names
    for a, b in zip(base.components, swapped.components):
        if a.name == "leader.engine":
            assert (a.fmu.name, b.fmu.name) == ("engine.fmu", "engine_table.fmu")
            assert set(b.parameters) == {"initial.speed"}
            # the trim's 230.56 rad/s arrives in the table engine's rpm
            assert b.parameters["initial.speed"] == pytest.approx(
                a.parameters["initial.speed"] * 30 / math.pi, rel=1e-14
            )
        else:
            assert (a.fmu, dict(a.parameters), a.step_multiple) == (b.fmu, dict(b.parameters), b.step_multiple), a.name
    assert {t: c.source for t, c in base.connections.items()} == {t: c.source for t, c in swapped.connections.items()}
    changed = {t for t in base.conversions if base.conversions[t] != swapped.conversions[t]}
    assert changed == {
        ("leader.clutch_transmission", "engine_speed"),
        ("leader.steering", "engine_speed"),
        ("leader.engine", "transmission_input_speed"),
    }
    assert swapped.conversions[("leader.steering", "engine_speed")] == (math.pi / 30, 0.0)


def test_optional_variables_a_model_lacks_are_not_wired(fmu_dir):
    _, base = prepare_system(PAPER, fmu_dir=fmu_dir)
    _, tanh = prepare_system(
        PAPER, fmu_dir=fmu_dir, overrides={"vehicles.follower.fmus.clutch_transmission": "clutch_tanh"}
    )
    dropped = set(base.connections) - set(tanh.connections)
    assert dropped == {
        ("follower.clutch_transmission", n)
        for n in ("engine_torque", "pump_torque", "traction_force_left", "traction_force_right")
    }
    assert set(tanh.connections) <= set(base.connections)
    params = dict(tanh.component("follower.clutch_transmission").parameters)
    assert params == {"initial.gear": 9, "initial.shift_deviation": 0.0}  # no initial.locked: no stick state
    assert tanh.unconnected_inputs() == ()


def test_expand_reports_the_unit_conversions(tmp_path, capsys):
    scenario = tmp_path / "swapped.toml"
    scenario.write_text(
        PAPER.read_text() + '\n[vehicles.leader.fmus]\nengine = "engine_table"\n\n'
        '[vehicles.follower.fmus]\ncontroller = "follower_rigid"\n'
    )
    assert main(["expand", str(scenario)]) == 0
    out = capsys.readouterr().out
    report = out[out.index("unit conversions (") :].splitlines()
    assert report[0] == "unit conversions (5):"
    assert (
        f"  leader.engine.speed -> leader.clutch_transmission.engine_speed: rpm -> rad/s (x {math.pi / 30!r})" in report
    )
    assert (
        f"  follower.controller.steering_angle -> follower.steering.steering_angle: rad -> deg "
        f"(x {180 / math.pi!r})" in report
    )
    assert any(
        line.startswith("  leader.engine.initial.speed = 2201.7") and line.endswith("rad/s, the slot's unit)")
        for line in report
    )


def test_check_info_on_a_role_the_fmu_does_not_play(fmu_dir):
    info = read_fmu(fmu_dir / "leader_driver.fmu")
    problems = check_info(info, "controller", "follower")
    assert len(problems) == 4 and all("leader_driver.fmu: input 'leader_" in p for p in problems)
    with pytest.raises(
        ScenarioError, match="slot 'controller' has no role 'pilot': expected one of leader_driver, follower"
    ):
        contract("controller", "pilot")


def test_a_broken_contract_file_names_every_bad_key(tmp_path):
    bad = tmp_path / "contracts.toml"
    bad.write_text(
        '[slots.engine.inputs]\nthrottle = { type = "Float", unit = "1" }\n'
        'speed = { type = "Real", unit = "furlong" }\ngear = { type = "Integer", unit = "1", '
        'colour = "red" }\n'
    )
    with pytest.raises(ScenarioError) as info:
        contracts(bad)
    text = "\n".join(info.value.problems)
    assert "slots.engine.inputs.throttle.type: expected one of Real, Integer, Boolean, String, got 'Float'" in text
    assert "slots.engine.inputs.speed.unit: a Real needs a unit of components/units.py, got 'furlong'" in text
    assert (
        "slots.engine.inputs.gear.colour: unknown key 'colour' "
        "(expected one of type, unit, optional, switch_indicator, description)"
    ) in text
    assert "slots.engine.inputs.gear.unit: only a Real has a unit (Integer)" in text
