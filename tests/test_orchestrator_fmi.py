"""FMU loading: what read_fmu reports, one-line reasons for unusable files, checked instance calls."""

from __future__ import annotations

import textwrap
import zipfile

import pytest

from orchestrator.algorithms import algebraic_loops
from orchestrator.errors import AlgebraicLoopError, FmuCallError, FmuLoadError, StructureError
from orchestrator.fmi import Extractions, Instance, read_fmu
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure


@pytest.fixture(scope="session")
def fmus(example_fmus):
    return example_fmus


def test_read_fmu_variables_units_dependencies(fmus):
    info = read_fmu(fmus["example_gain"])
    assert info.fmi_version == "2.0" and info.model_identifier == "TraverseExampleGain"
    u, y, k = info.variables["u"], info.variables["y"], info.variables["k"]
    assert (u.causality, u.type, u.unit, u.start) == ("input", "Real", "1", 0.0)
    assert (y.causality, y.dependencies, y.initial_dependencies) == ("output", ("u",), ("u",))
    assert (k.causality, k.variability, k.start) == ("parameter", "tunable", 1.0)
    assert [v.name for v in info.inputs] == ["u"] and [v.name for v in info.outputs] == ["y"]
    assert info.feedthrough("y") == ("u",)
    assert "linux64" in info.platforms and info.can_get_and_set_state
    rpm = read_fmu(fmus["example_rpm_source"]).units["rpm"]
    assert rpm.base_text() == "s-1.rad" and rpm.factor == pytest.approx(0.10471975511965977, rel=1e-15)
    integ = read_fmu(fmus["example_integrator"])
    assert integ.variables["y"].dependencies == ()  # a state: no direct feedthrough


def _fake_fmu(path, xml: str | None, extra: dict | None = None):
    with zipfile.ZipFile(path, "w") as z:
        if xml is not None:
            z.writestr("modelDescription.xml", textwrap.dedent(xml).strip())
        for name, data in (extra or {}).items():
            z.writestr(name, data)
    return path


FMI1 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="1.0" modelName="Old" modelIdentifier="Old" guid="{1}" numberOfContinuousStates="0"
  numberOfEventIndicators="0"><ModelVariables/></fmiModelDescription>"""
FMI3_SE = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="New" instantiationToken="{3}">
  <ScheduledExecution modelIdentifier="New"/><ModelVariables/><ModelStructure/></fmiModelDescription>"""
FMI3_ARRAY = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="New" instantiationToken="{3}">
  <CoSimulation modelIdentifier="New"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="u" valueReference="1" causality="input" start="0 0"><Dimension start="2"/></Float64>
  </ModelVariables>
  <ModelStructure/></fmiModelDescription>"""
ME_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Me" guid="{2}">
  <ModelExchange modelIdentifier="Me"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous" initial="exact">
      <Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>"""
NO_BINARY = ME_ONLY.replace('<ModelExchange modelIdentifier="Me"/>', '<CoSimulation modelIdentifier="Me"/>')


@pytest.mark.parametrize(
    "case, expected",
    [
        ("missing", "no such file"),
        ("directory", "is a directory, not an FMU file"),
        ("broken_zip", "not an FMU: not a zip archive"),
        ("no_description", "not an FMU: the archive has no modelDescription.xml"),
        ("bad_xml", "modelDescription.xml is not well-formed XML"),
        ("fmi1", 'an FMI 1.0 FMU (fmiVersion="1.0"): FMI 2.0 and 3.0 FMUs are supported'),
        ("fmi3_se", "a scheduled execution FMU without <CoSimulation> or <ModelExchange>: only co-simulation"),
        ("fmi3_array", "variable 'u' is an array (FMI 3.0 <Dimension>): arrays are not supported"),
    ],
)
def test_unusable_files_get_a_one_line_reason_naming_the_file(tmp_path, case, expected):
    path = tmp_path / f"{case}.fmu"
    if case == "directory":
        path.mkdir()
    elif case == "broken_zip":
        path.write_bytes(b"PK\x03\x04 this is not really a zip archive")
    elif case == "no_description":
        _fake_fmu(path, None, {"resources/readme.txt": "hello"})
    elif case == "bad_xml":
        _fake_fmu(path, "<fmiModelDescription fmiVersion='2.0'")
    elif case != "missing":
        _fake_fmu(path, {"fmi1": FMI1, "fmi3_se": FMI3_SE, "fmi3_array": FMI3_ARRAY}[case])
    with pytest.raises(FmuLoadError) as err:
        read_fmu(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ") and expected in message, message
    assert err.value.path == path


def test_fmu_without_a_binary_for_this_platform(tmp_path):
    path = _fake_fmu(tmp_path / "nobin.fmu", NO_BINARY, {"binaries/win64/Me.dll": b"MZ"})
    info = read_fmu(path)
    assert info.platforms == ("win64",)
    with pytest.raises(StructureError) as err:
        build_structure([Component("A", path, location="s.toml: A")])
    assert "s.toml: A: nobin.fmu: no binary for platform linux64 (has: win64)" in err.value.problems


@pytest.fixture(scope="module")
def raw_pythonfmu(tmp_path_factory):
    """A pythonfmu FMU as pythonfmu itself writes it: no units, no dependencies, Integer left 'continuous'."""
    from pythonfmu.builder import FmuBuilder

    d = tmp_path_factory.mktemp("raw")
    script = d / "traverse_test_raw_doubler.py"  # pythonfmu imports it by this name: keep it unique
    script.write_text(
        textwrap.dedent("""
        from pythonfmu import Fmi2Causality, Fmi2Slave, Integer, Real

        class RawDoubler(Fmi2Slave):
            def __init__(self, **kwargs):
                super().__init__(**kwargs)
                self.u = 0.0
                self.y = 0.0
                self.steps = 0
                self.register_variable(Real("u", causality=Fmi2Causality.input))
                self.register_variable(Real("y", causality=Fmi2Causality.output))
                self.register_variable(Integer("steps", causality=Fmi2Causality.output))

            def do_step(self, t, h):
                self.y = 2.0 * self.u
                self.steps += 1
                return True
    """)
    )
    return FmuBuilder.build_FMU(script, dest=d)


def test_invalid_model_description_strict_and_lenient(fmus, raw_pythonfmu):
    with pytest.raises(FmuLoadError, match="modelDescription.xml is not valid FMI 2.0: .*steps"):
        read_fmu(raw_pythonfmu)
    info = read_fmu(raw_pythonfmu, strict=False)
    assert info.problems and info.variables["steps"].variability == "discrete"
    assert info.variables["y"].dependencies is None and info.feedthrough("y") == ("u",)
    structure = build_structure(
        [Component("R", fmus["example_ramp"]), Component("D", raw_pythonfmu)], [Connection("R.y", "D.u")], strict=False
    )
    rec = MemoryRecorder()
    with Simulation(structure, 0.5, observers=[rec]) as sim:
        sim.run(2.0)
    assert list(rec["D.steps"]) == [0, 1, 2, 3, 4]
    assert list(rec["D.y"]) == [0.0, 0.0, 1.0, 2.0, 3.0]  # it doubles the input it stepped with


def test_a_description_is_parsed_once_however_it_is_read(fmus, raw_pythonfmu, monkeypatch, caplog):
    """Strict and lenient reads share one parse per file version (a scenario reads each FMU both ways); an
    invalid one still fails every strict read, and the lenient reads warn once."""
    import orchestrator.fmi.description as description

    parsed = []
    real = description.read_model_description
    monkeypatch.setattr(
        description, "read_model_description", lambda path, **kw: parsed.append(path) or real(path, **kw)
    )
    description.DESCRIPTIONS.clear()
    description.ACCEPTED.clear()
    for strict in (True, False, True, False):
        assert read_fmu(fmus["example_gain"], strict=strict) is read_fmu(fmus["example_gain"])
    assert parsed == [str(fmus["example_gain"])]
    with caplog.at_level("WARNING", logger="traverse.orchestrator"):
        for _ in range(2):
            with pytest.raises(FmuLoadError, match="is not valid FMI 2.0: .*steps"):
                read_fmu(raw_pythonfmu)
            assert read_fmu(raw_pythonfmu, strict=False).problems
    assert parsed.count(str(raw_pythonfmu)) == 2  # validated, then read without validation: once each
    assert [r.getMessage().count("accepted despite") for r in caplog.records] == [1]


def test_undeclared_dependencies_make_a_feedback_an_algebraic_loop(fmus, raw_pythonfmu):
    structure = build_structure(
        [Component("D", raw_pythonfmu), Component("G", fmus["example_gain"])],
        [Connection("D.y", "G.u"), Connection("G.y", "D.u")],
        strict=False,
    )
    assert algebraic_loops(structure) == [["D.u", "D.y", "G.u", "G.y", "D.u"]]
    with (
        Simulation(structure, 0.1) as sim,
        pytest.raises(AlgebraicLoopError, match="D.y: the FMU declares no dependencies"),
    ):
        sim.run(1.0)


def test_instance_values_state_and_serialization(fmus):
    info = read_fmu(fmus["example_integrator"])
    ex = Extractions()
    inst = Instance(info, "I", ex.directory(info))
    try:
        inst.instantiate()
        inst.set({"k": 2.0, "initial.x": 1.0})
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        inst.set({"u": 1.5})
        inst.do_step(0.0, 0.5)
        assert inst.get(["y", "u", "k"]) == [pytest.approx(2.5), 1.5, 2.0]
        state = inst.get_state()
        blob = inst.serialize_state(state)
        inst.do_step(0.5, 0.5)
        assert inst.get(["y"]) == [pytest.approx(4.0)]
        inst.set_state(state)
        assert inst.get(["y"]) == [pytest.approx(2.5)]
        restored = inst.deserialize_state(blob)
        inst.do_step(0.5, 1.0)
        inst.set_state(restored)
        assert inst.get(["y"]) == [pytest.approx(2.5)]
        inst.free_state(state)
        inst.free_state(restored)
        batch = inst.batch("get", "Real", [info.variables["y"].value_reference])
        batch(0.5)
        assert batch.values[0] == pytest.approx(2.5)
        inst.terminate()
    finally:
        inst.free()
        inst.free()  # idempotent
        ex.close()


def test_failed_call_names_instance_call_status_time(fmus):
    info = read_fmu(fmus["example_gain"])
    ex = Extractions()
    inst = Instance(info, "G", ex.directory(info))
    try:
        inst.instantiate()
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        with pytest.raises(FmuCallError) as err:
            inst.do_step(0.25, -1.0)  # a negative step: the model refuses it
        e = err.value
        assert (e.instance, e.call, e.status_name, e.time) == ("G", "fmi2DoStep", "discard", 0.25)
        assert "communication step must be finite and >= 0" in e.message
        assert str(e).startswith("instance 'G' (example_gain.fmu): fmi2DoStep returned discard at t = 0.25 s: ")
    finally:
        inst.free()
        ex.close()
