"""SSP export and import (orchestrator/ssp/): names, schema validity, what other readers see, round trips,
what cannot travel, unit conversions, step multiples, the hand-written SSPs of scenarios/ssp/, errors.

The runs in libcosim and ecos of the exported paper scenario are in test_cross_tool.py; here the
hand-written SSPs run in the tool whose conventions they follow (in a subprocess, see there).
"""

from __future__ import annotations

import math
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import test_cross_tool as cross
from lxml import etree

from components.errors import TraverseError
from components.examples import build_examples
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.ssp import (
    NS,
    PARAMETER_SET,
    SspError,
    export_scenario,
    export_ssp,
    import_ssp,
    instance_name,
    ssp_name,
    validate_ssp,
)
from orchestrator.structure import Component, Connection, Event, build_structure

ROOT = Path(__file__).resolve().parents[1]
HAND = ROOT / "scenarios" / "ssp"
SCENARIO = ROOT / "scenarios" / "leader_follower.toml"
# Pinned to Jacobi at 1 ms, the step and master these export/import checks were written for.
OVERRIDES = {
    "simulation.stop": 2.0,
    "simulation.step": 1e-3,
    "simulation.algorithm": "jacobi",
    "vehicles.leader.driver.waypoint_switch_times": [1.0],
}
C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _run(structure, stop, step=1e-3, variables=None, interval=1):
    memory = MemoryRecorder(variables, interval=interval)
    with Simulation(structure, step, "jacobi", [memory]) as sim:
        sim.run(stop)
    return memory


def _ssd(archive: Path):
    with zipfile.ZipFile(archive) as zf:
        return etree.fromstring(zf.read("SystemStructure.ssd"))


# ------------------------------------------------------------------------------------------------------
# names


@pytest.mark.parametrize(
    "name", ["leader.engine", "follower.clutch_transmission", "tractor_2.body", "Engine", "a.b.c", "x1.y2_z3"]
)
def test_element_names_are_c_identifiers_and_map_back(name):
    element = ssp_name(name)
    assert C_IDENTIFIER.fullmatch(element)
    assert instance_name(element) == name


@pytest.mark.parametrize(
    "name",
    [
        "tractor-1.body",
        "_leader.engine",
        "leader_.engine",
        "lead__er.body",
        "2nd.body",
        "leader..engine",
        "leader.engine ",
        "ä.body",
    ],
)
def test_names_outside_the_mapping_are_refused_by_name(name):
    with pytest.raises(SspError, match=re.escape(repr(name))):
        ssp_name(name)


def test_foreign_element_names_are_kept_unless_they_decode():
    assert instance_name("Engine_1") == "Engine_1"
    assert instance_name("a___b") == "a___b"  # would decode to "a._b", which does not encode back
    assert instance_name("leader__body") == "leader.body"


# ------------------------------------------------------------------------------------------------------
# the exported paper scenario


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from orchestrator.api import prepare_system

    scenario, structure = prepare_system(SCENARIO, overrides=OVERRIDES)
    path = tmp_path_factory.mktemp("ssp") / "lf.ssp"
    result = export_scenario(SCENARIO, path, overrides=OVERRIDES)
    return scenario, structure, result


def test_an_archive_path_that_cannot_be_written_is_named_as_given(tmp_path):
    """Once the error named the temporary file beside it ("x.ssp.part: Is a directory"); nothing is left."""
    with pytest.raises(SspError, match="a directory; expected the path of the archive to write"):
        export_scenario(SCENARIO, tmp_path, overrides=OVERRIDES)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    target = blocker / "lf.ssp"  # under a file: no directory can be made there
    with pytest.raises(SspError) as caught:
        export_scenario(SCENARIO, target, overrides=OVERRIDES)
    assert caught.value.problems[0].startswith(f"{target}: cannot be written (")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_export_is_valid_against_the_ssp_schemas(exported, tmp_path):
    _, _, result = exported
    assert validate_ssp(result.path) == []
    # the check can fail: an .ssv whose value is not a number, an SSD without its required name
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(result.path) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/leader__engine.ssv":
                data = data.replace(b'value="230.', b'value="fast', 1)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b' name="leader_follower"', b"", 1)
            dst.writestr(item, data)
    problems = validate_ssp(broken)
    assert any("leader__engine.ssv" in p and "fast" in p for p in problems), problems
    assert any("SystemStructure.ssd" in p and "'name' is required" in p for p in problems), problems


def test_export_keeps_to_what_libcosim_ecos_and_fmpy_read(exported):
    _, structure, result = exported
    root = _ssd(result.path)
    system = root.find("ssd:System", NS)
    assert system.find("ssd:Connectors", NS) is None  # libcosim and ecos reject system-level connectors
    connections = system.findall("ssd:Connections/ssd:Connection", NS)
    assert len(connections) == len(structure.connections) == 56
    assert all(c.get("startElement") and c.get("endElement") for c in connections)
    components = system.findall("ssd:Elements/ssd:Component", NS)
    assert [c.get("name") for c in components] == [ssp_name(n) for n in structure.names]
    assert all(C_IDENTIFIER.fullmatch(c.get("name")) for c in components)
    for c in components:  # parameters only in referenced .ssv files (FMPy ignores inline ones)
        assert c.find("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues", NS) is None
        assert (
            c.find("ssd:ParameterBindings/ssd:ParameterBinding", NS).get("source") == f"resources/{c.get('name')}.ssv"
        )
    exp = root.find("ssd:DefaultExperiment", NS)
    assert (float(exp.get("startTime")), float(exp.get("stopTime"))) == (0.0, 2.0)
    fsa = exp.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    assert float(fsa.get("baseStepSize")) == 1e-3 and fsa.get("numWorkerThreads") == "1"
    assert result.warnings == ()


def test_fmpy_reads_every_parameter_value_of_every_instance(exported):
    """FMPy's SSP reader (schema-validating) sees, for each instance, the values the run uses: the scenario's
    (trim, schedule, way points with the overridden switch time) and the FMU defaults for the rest."""
    from fmpy.ssp.ssd import read_ssd

    _, structure, result = exported
    ssd = read_ssd(str(result.path), validate=True)
    by_name = {c.name: c for c in ssd.system.elements}
    for comp in structure.components:
        info = structure.fmus[comp.name]
        (binding,) = by_name[ssp_name(comp.name)].parameterBindings
        (pset,) = binding.parameterValues
        assert pset.name == PARAMETER_SET
        values = {p.name: p.value for p in pset.parameters}
        expected = {v.name for v in info.parameters if v.variability != "constant" and v.start is not None}
        assert set(values) == expected, comp.name
        for name, value in comp.parameters.items():
            var = info.variables[name]
            if var.type == "Real":
                assert float(values[name]) == value, (comp.name, name)
            elif var.type == "Boolean":
                assert values[name] == ("true" if value else "false")
            else:
                assert values[name] == str(value)
    leader = {p.name: p.value for p in by_name["leader__controller"].parameterBindings[0].parameterValues[0].parameters}
    assert leader["driver.waypoints"] == "0.0 1000.0 210.0; 1.0 1000.0 20.0"
    assert leader["driver.schedule"].startswith("0.0 0.9 9.0; 3.0 0.9 10.0")
    body = {p.name: p.value for p in by_name["follower__body"].parameterBindings[0].parameterValues[0].parameters}
    assert (float(body["initial.x"]), float(body["initial.y"])) == (70.0, 209.0)


@pytest.mark.slow
def test_import_of_the_export_is_the_same_system_and_runs_the_same(exported):
    _, structure, result = exported
    with import_ssp(result.path)[0] as system:
        pass  # the archive's folder is gone after close; the structure below is from a second import
    system, imported = import_ssp(result.path)
    try:
        assert (system.start, system.stop, system.step, system.output_interval) == (0.0, 2.0, 1e-3, 0.02)
        assert imported.names == structure.names
        for ours, theirs in zip(structure.components, imported.components):
            info = structure.fmus[ours.name]
            assert theirs.step_multiple == ours.step_multiple
            for name, value in theirs.parameters.items():
                assert value == ours.parameters.get(name, info.variables[name].start), (ours.name, name)
            assert dict(theirs.start_values) == dict(ours.start_values)
            # the outputs marking a switch travel in the org.traverse annotation (the clutch's indicator)
            assert theirs.switch_indicators == ours.switch_indicators
        assert imported.component("leader.clutch_transmission").switch_indicators == ("switch_indicator",)
        assert {t: c.source for t, c in imported.connections.items()} == {
            t: c.source for t, c in structure.connections.items()
        }
        assert dict(imported.conversions) == dict(structure.conversions)
        names = [f"leader.body.{v}" for v in ("x", "y", "heading")] + ["follower.engine.speed"]
        a = _run(structure, 1.2, variables=names, interval=100)
        b = _run(imported, 1.2, variables=names, interval=100)
        for n in names:
            np.testing.assert_array_equal(a[n], b[n], err_msg=n)
        assert a["leader.body.heading"][-1] < -1e-3  # the overridden turn at 1 s travelled
    finally:
        system.close()


def test_a_switch_indicator_without_a_name_or_naming_no_real_output_is_a_problem(exported, tmp_path):
    _, _, result = exported
    indicator = b'urn:traverse:ssp:1" name="switch_indicator"'
    for new, says in (
        (b'urn:traverse:ssp:1"', "SwitchIndicator without a name"),
        (b'urn:traverse:ssp:1" name="locked"', "switch indicator 'locked': expected a Real output"),
    ):
        tampered = tmp_path / f"t{len(says)}.ssp"
        with zipfile.ZipFile(result.path) as src, zipfile.ZipFile(tampered, "w") as dst:
            for item in src.infolist():
                data = src.read(item)
                if item.filename == "SystemStructure.ssd":
                    assert indicator in data
                    data = data.replace(indicator, new, 1)
                dst.writestr(item, data)
        with pytest.raises(TraverseError) as info:
            import_ssp(tampered)[0].close()
        assert says in str(info.value), str(info.value)


# ------------------------------------------------------------------------------------------------------
# small systems of the example FMUs


@pytest.fixture(scope="module")
def examples(tmp_path_factory):
    return build_examples(
        tmp_path_factory.mktemp("example_fmus"), ["example_ramp", "example_gain", "example_rpm_source", "example_shaft"]
    )


def test_events_cannot_travel_the_export_says_so_and_the_import_applies_none(examples, tmp_path, caplog):
    s = build_structure(
        [
            Component("src", examples["example_ramp"], parameters={"slope": 1.0}),
            Component("amp", examples["example_gain"], parameters={"k": 2.0}),
        ],
        [Connection(("src", "y"), ("amp", "u"))],
        [Event(0.5, ("amp", "k"), 3.0)],
    )
    with caplog.at_level("WARNING", logger="traverse.ssp"):
        result = export_ssp(s, tmp_path / "ev.ssp", stop=1.0, step=1e-3)
    assert any("1 timed event(s) cannot travel" in w for w in result.warnings)
    assert any("cannot travel" in r.getMessage() for r in caplog.records)
    dropped = _ssd(result.path).find("ssd:Annotations/ssc:Annotation[@type='org.traverse']/*/*", NS)
    assert (dropped.get("time"), dropped.get("target"), dropped.get("value")) == ("0.5", "amp.k", "3.0")
    system, imported = import_ssp(result.path)
    try:
        assert imported.events == ()
        assert any("not applied" in w and "amp.k = 3.0" in w for w in system.warnings)
        y = _run(imported, 1.0, variables=["amp.y"], interval=1000)["amp.y"]
        assert y[-1] == pytest.approx(2.0 * 1.0)  # gain 2 to the end: the event did not travel
    finally:
        system.close()


def test_a_unit_conversion_travels_as_linear_transformation(examples, tmp_path):
    s = build_structure(
        [
            Component("src", examples["example_rpm_source"], parameters={"value": 600.0}),
            Component("shaft", examples["example_shaft"]),
        ],
        [Connection(("src", "speed"), ("shaft", "speed"))],
    )
    result = export_ssp(s, tmp_path / "rpm.ssp", stop=0.1, step=1e-3)
    root = _ssd(result.path)
    lt = root.find("ssd:System/ssd:Connections/ssd:Connection/ssc:LinearTransformation", NS)
    assert float(lt.get("factor")) == pytest.approx(2 * math.pi / 60, rel=1e-15) and float(lt.get("offset")) == 0.0
    units = {u.get("name"): u.find("ssc:BaseUnit", NS).attrib for u in root.iterfind("ssd:Units/ssc:Unit", NS)}
    assert units["rad/s"] == {"s": "-1", "rad": "1"}
    assert float(units["rpm"]["factor"]) == pytest.approx(2 * math.pi / 60)
    system, imported = import_ssp(result.path)
    try:
        seen = _run(imported, 0.1, variables=["shaft.speed_seen"], interval=100)["shaft.speed_seen"]
        assert seen[-1] == pytest.approx(600.0 * 2 * math.pi / 60, rel=1e-12)
    finally:
        system.close()
    # a transformation that is not the unit conversion cannot be represented here: named, with both values
    tampered = tmp_path / "rpm2.ssp"
    with zipfile.ZipFile(result.path) as src, zipfile.ZipFile(tampered, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "SystemStructure.ssd":
                data = re.sub(rb'factor="[^"]+"', b'factor="2.0"', data)
            dst.writestr(item, data)
    with pytest.raises(SspError, match=r"LinearTransformation factor=2\.0 .*not supported.*factor=0\.1047"):
        import_ssp(tampered)


def test_a_slower_component_travels_as_osp_step_size_hint(examples, tmp_path):
    s = build_structure(
        [Component("src", examples["example_ramp"], step_multiple=4), Component("amp", examples["example_gain"])],
        [Connection(("src", "y"), ("amp", "u"))],
    )
    result = export_ssp(s, tmp_path / "mr.ssp", stop=0.1, step=1e-3)
    hint = _ssd(result.path).find(".//ssd:Component[@name='src']/ssd:Annotations/ssc:Annotation/osp:StepSizeHint", NS)
    assert float(hint.get("value")) == pytest.approx(4e-3)
    assert any("ecos ignores" in w for w in result.warnings)
    system, imported = import_ssp(result.path)
    system.close()
    assert [c.step_multiple for c in imported.components] == [4, 1]
    with pytest.raises(SspError, match="not a whole multiple of the base step"):
        import_ssp(result.path, step=3e-3)


# ------------------------------------------------------------------------------------------------------
# the hand-written SSPs of scenarios/ssp/


@pytest.fixture(scope="module")
def project_fmus():
    from components.fmu.build import DEFAULT_FMU_DIR, build_all

    build_all(DEFAULT_FMU_DIR, only_stale=True)  # the hand-written SSPs reference fmus/ relative to themselves
    return DEFAULT_FMU_DIR


@pytest.mark.parametrize(
    "name", ["osp_single_tractor", "ecos_engine_bench", "standard_engine_bench", "standard_nested_unsupported"]
)
def test_hand_written_ssps_are_schema_valid(name):
    assert validate_ssp(HAND / name) == []


@pytest.mark.slow
@pytest.mark.cross_tool
def test_osp_style_tractor_runs_here_and_in_libcosim(project_fmus, tmp_path):
    system, s = import_ssp(HAND / "osp_single_tractor")
    assert (system.stop, system.step) == (4.0, 1e-3) and s.names == (
        "Engine",
        "Transmission",
        "Steering",
        "Body",
        "Driver",
    )
    assert s.component("Driver").parameters["driver.waypoints"] == "0 1000 210; 2 1000 150"
    probes = [
        ("Body", "x", "Real"),
        ("Body", "y", "Real"),
        ("Body", "heading", "Real"),
        ("Transmission", "gear", "Integer"),
    ]
    missing = cross._tool_available("libcosimpy")
    proc = (
        None
        if missing
        else cross.start_tool(
            "libcosim", HAND / "osp_single_tractor", tmp_path / "lc.json", probes, system.stop, system.step, 20
        )
    )
    ours = _run(s, system.stop, variables=[f"{i}.{v}" for i, v, _ in probes], interval=20)
    t, x, heading = ours.time, ours["Body.x"], ours["Body.heading"]
    vx = s.component("Body").parameters["initial.vx"]
    assert x[t <= 2.0][-1] - 120.0 == pytest.approx(vx * 2.0, abs=0.02)  # straight-line steady state until 2 s
    assert abs(heading[t <= 2.0]).max() < 1e-6 and heading[-1] < -0.01  # then the right turn
    assert ours["Transmission.gear"][0] == 9 and ours["Transmission.gear"][-1] == 10  # shift at 3 s
    if proc is None:
        pytest.skip(f"libcosimpy cannot be imported here ({missing})")
    got = cross.finish_tool("libcosim", proc, tmp_path / "lc.json")
    if isinstance(got, str):
        pytest.fail(got)
    times, rows = got
    for j, (inst, var, _) in enumerate(probes):
        mine = np.interp(times, t, ours[f"{inst}.{var}"])
        tol = 0 if var == "gear" else cross.SMOOTH[f"body.{var}"]
        assert abs(rows[:, j] - mine).max() <= tol, var


@pytest.mark.slow
@pytest.mark.cross_tool
def test_ecos_style_engine_bench_runs_here_and_in_ecos(project_fmus, tmp_path):
    system, s = import_ssp(HAND / "ecos_engine_bench")
    assert dict(s.component("engine").parameters) == {"initial.speed": 200.0}
    assert dict(s.component("engine").start_values) == {
        "throttle": 0.9,
        "clutch_locked": False,
        "clutch_torque": 1000.0,
    }
    probes = [("engine", "speed", "Real"), ("engine", "torque", "Real")]
    missing = cross._tool_available("ecospy")
    proc = (
        None
        if missing
        else cross.start_tool(
            "ecos", HAND / "ecos_engine_bench", tmp_path / "ec.json", probes, system.stop, system.step, 10
        )
    )
    ours = _run(s, system.stop, variables=["engine.speed", "engine.torque", "pump.pump_torque"], interval=10)
    w, tau, t = ours["engine.speed"], ours["engine.torque"], ours.time
    info = s.fmus["engine"]
    J, zeta = info.variables["engine.J_e"].start, info.variables["engine.zeta_e"].start
    # the shaft's balance J dw/dt = tau_e - clutch drag - damping - pump, checked on the recorded series
    dwdt = np.gradient(w, t)
    resid = J * dwdt - (tau - 1000.0 - zeta * w - ours["pump.pump_torque"])
    assert abs(resid[5:-5]).max() < 0.02 * abs(tau).max()
    assert abs(J * dwdt[-1]) < 5.0 and w[-1] > w[0]  # settled near tau_e(w) = 1000 + zeta w
    if proc is None:
        pytest.skip(f"ecospy cannot be imported here ({missing})")
    got = cross.finish_tool("ecos", proc, tmp_path / "ec.json")
    if isinstance(got, str):
        pytest.fail(got)
    times, rows = got
    assert abs(rows[:, 0] - np.interp(times, t, w)).max() < 1e-3
    assert abs(rows[:, 1] - np.interp(times, t, tau)).max() < 0.1


def test_standard_style_bench_is_the_ecos_bench_in_other_words(project_fmus):
    """Dotted names, units, system-level hierarchical parameters and a prefixed binding give the same system."""
    with pytest.raises(SspError, match="no base step"):
        import_ssp(HAND / "standard_engine_bench" / "SystemStructure.ssd")
    system, std = import_ssp(HAND / "standard_engine_bench" / "SystemStructure.ssd", step=1e-3)
    _, eco = import_ssp(HAND / "ecos_engine_bench")
    assert std.names == ("bench.engine", "bench.pump")
    for a, b in zip(std.components, eco.components):
        assert (dict(a.parameters), dict(a.start_values)) == (dict(b.parameters), dict(b.start_values))
    x = _run(std, system.stop, variables=["bench.engine.speed"], interval=100)["bench.engine.speed"]
    y = _run(eco, system.stop, variables=["engine.speed"], interval=100)["engine.speed"]
    np.testing.assert_array_equal(x, y)


def test_unsupported_standard_features_are_each_named_with_their_line():
    ssd = HAND / "standard_nested_unsupported" / "SystemStructure.ssd"
    with pytest.raises(SspError) as err:
        import_ssp(ssd.parent, step=1e-3)
    text = "\n".join(err.value.problems)
    for line, what in (
        (15, "system-level connectors are not supported"),
        (15, "SignalDictionaries are not supported"),
        (21, "nested systems are not supported"),
        (32, "a referenced SSD/SSP is not supported"),
        (33, "only relative paths and file: URIs are supported (not proxyfmu:)"),
        (36, "ParameterMapping is not supported"),
        (54, "connections to system-level connectors are not supported"),
        (55, "connections to system-level connectors are not supported"),
    ):
        assert f"{ssd}:{line}: " in text and what in text, (line, what, text)
    assert len(err.value.problems) == 8


# ------------------------------------------------------------------------------------------------------
# bad input


def test_import_errors_name_the_file_and_what_is_wrong(project_fmus, tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(HAND / "ecos_engine_bench", bench)
    ssd = bench / "SystemStructure.ssd"
    text = ssd.read_text().replace("../../../fmus/engine.fmu", str(project_fmus / "engine.fmu"))
    text = text.replace("../../../fmus/steering.fmu", str(project_fmus / "steering.fmu"))
    ssd.write_text(text.replace('name="speed" kind="output"', 'name="speed" kind="input"'))
    (bench / "ssv" / "initialValues_pump.ssv").write_text(
        (HAND / "ecos_engine_bench" / "ssv" / "initialValues_pump.ssv")
        .read_text()
        .replace('<ssv:Real value="0"/>', '<ssv:String value="straight"/>')
    )
    with pytest.raises(SspError) as err:
        import_ssp(bench)
    text = "\n".join(err.value.problems)
    assert "connector engine.speed: kind 'input', but the FMU variable's causality is 'output'" in text
    assert "initialValues_pump.ssv" in text and "a String value for steering_angle, which is Real" in text
    # no FMU
    ssd.write_text(ssd.read_text().replace(str(project_fmus / "engine.fmu"), "missing/engine.fmu"))
    with pytest.raises(SspError, match=r"FMU 'missing/engine.fmu' not found"):
        import_ssp(bench)
    # not an SSP; an archive whose member climbs out of it
    (tmp_path / "x.ssp").write_text("no zip")
    with pytest.raises(SspError, match="not an SSP"):
        import_ssp(tmp_path / "x.ssp")
    with zipfile.ZipFile(tmp_path / "slip.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", "<x/>")
        zf.writestr("../evil.txt", "x")
    with pytest.raises(SspError, match="points outside the archive"):
        import_ssp(tmp_path / "slip.ssp")
    with pytest.raises(SspError, match="no such file"):
        import_ssp(tmp_path / "nothing.ssp")


def test_errors_inside_an_archive_name_the_member_and_line(exported, tmp_path):
    _, _, result = exported
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(result.path) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/leader__engine.ssv":
                data = re.sub(rb'<ssv:Real value="424400.0"/>', b'<ssv:String value="big"/>', data)
            dst.writestr(item, data)
    with pytest.raises(
        SspError,
        match=re.escape(
            f"{bad}!resources/leader__engine.ssv:4: parameter 'engine.P_max': "
            f"a String value for engine.P_max, which is Real"
        ),
    ):
        import_ssp(bad)


@pytest.mark.slow
def test_cli_exports_a_scenario_and_runs_ssps(project_fmus, tmp_path, capsys):
    from orchestrator.cli import main

    out = tmp_path / "lf.ssp"
    # the scenario steps at 20 ms: a stop between two steps is refused at export, the archive not written
    assert main(["export-ssp", str(SCENARIO), str(out), "--stop", "0.05"]) == 2
    assert "whole number of base steps of 0.02 s" in capsys.readouterr().err and not out.exists()
    assert main(["export-ssp", str(SCENARIO), str(out), "--stop", "0.06"]) == 0  # 3 steps of 20 ms
    assert "10 components" in capsys.readouterr().out
    assert main(["run", str(out), "--out", str(tmp_path / "r1"), "--no-plots", "-q"]) == 0
    header = (tmp_path / "r1" / "results.csv").read_text().splitlines()[0].split(",")
    assert "leader.body.x" in header and "follower.engine.speed" in header  # our names again
    assert main(["run", str(HAND / "ecos_engine_bench"), "--out", str(tmp_path / "r2"), "-q"]) == 0
    assert main(["run", str(HAND / "standard_nested_unsupported"), "--out", str(tmp_path / "r3"), "-q"]) == 2
    assert "nested systems are not supported" in capsys.readouterr().err


def test_an_archives_extraction_lives_as_long_as_its_system_and_goes_without_a_warning(examples, tmp_path):
    """Removed by close() (a second close is nothing), and by the collector for a system nobody closes
    (an experiment loaded through the API), with no ResourceWarning either way."""
    import gc
    import warnings

    s = build_structure([Component("src", examples["example_rpm_source"])], [])
    archive = export_ssp(s, tmp_path / "one.ssp", stop=0.1, step=1e-3).path
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        system, _ = import_ssp(archive)
        where = Path(system._workdir.name)
        assert (where / "SystemStructure.ssd").is_file()
        system.close()
        system.close()
        assert not where.exists()
        system, _ = import_ssp(archive)
        where = Path(system._workdir.name)
        del system
        gc.collect()
        assert not where.exists()
    assert [w for w in caught if issubclass(w.category, ResourceWarning)] == []
