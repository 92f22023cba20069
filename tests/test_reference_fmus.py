"""The master on FMUs we did not write: the Modelica Association's Reference FMUs, FMI 2.0 and 3.0.

Each scalar model alone equals FMPy's own run of it at the same step (``simulate_fmu`` for co-simulation,
or FMPy's FMU classes driven call by call where ``simulate_fmu`` steps differently); connected systems
mixing both versions pass every connectable type through unchanged, and each component's outputs equal
FMPy's run of that FMU alone fed with the inputs it received; Stair ends the run at 9 s in both versions;
arrays (StateSpace) and clocks (Clocks) are refused with a message naming them.

The corpus lives outside the repository (`../shared/reference-fmus`, or TRAVERSE_REFERENCE_FMUS): without it
these tests skip, except under CI=true, where they fail.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from orchestrator.cli import main
from orchestrator.errors import FmuLoadError
from orchestrator.fmi import read_fmu
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure

ROOT = Path(__file__).resolve().parents[1]


def _corpus() -> Path | None:
    # TRAVERSE_REFERENCE_FMUS, else beside the repository or one of its parents (a clone elsewhere on the
    # same machine: the workplace's shared folder)
    candidates = [os.environ.get("TRAVERSE_REFERENCE_FMUS")]
    candidates += [p / "shared" / "reference-fmus" for p in ROOT.parents]
    candidates.append("/work/shared/reference-fmus")
    for c in candidates:
        if c and (Path(c) / "fmi3" / "Feedthrough.fmu").is_file():
            return Path(c)
    return None


CORPUS = _corpus()


@pytest.fixture(scope="module")
def ref():
    if CORPUS is None:
        if os.environ.get("CI") == "true":
            pytest.fail("the Reference FMUs are missing (../shared/reference-fmus or TRAVERSE_REFERENCE_FMUS)")
        pytest.skip("the Reference FMUs are not on this machine (../shared/reference-fmus)")
    return lambda version, model: CORPUS / version / f"{model}.fmu"


def run_alone(fmu: Path, step: float, stop: float, **component) -> tuple[MemoryRecorder, object]:
    structure = build_structure([Component("m", fmu, **component)], [])
    rec = MemoryRecorder()
    with Simulation(structure, step, "jacobi", [rec]) as sim:
        result = sim.run(stop)
    return rec, result


# (model, step, stop): the default experiments' steps, and windows that hold their events
ALONE = [
    ("BouncingBall", 0.01, 3.0),
    ("Dahlquist", 0.1, 10.0),
    ("Feedthrough", 0.1, 2.0),
    ("Stair", 0.2, 10.0),
    ("VanDerPol", 0.01, 20.0),
]


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
@pytest.mark.parametrize(("model", "step", "stop"), ALONE, ids=[m for m, _, _ in ALONE])
def test_each_model_alone_equals_fmpys_run_at_the_same_step(ref, version, model, step, stop):
    fmu = ref(version, model)
    rec, result = run_alone(fmu, step, stop)
    theirs = simulate_fmu(str(fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=stop, output_interval=step)
    assert len(rec) == len(theirs)
    np.testing.assert_allclose(rec.time, theirs["time"], rtol=0, atol=1e-12)
    for name in theirs.dtype.names[1:]:
        ours = rec[f"m.{name}"]
        if ours.dtype.kind in "fc":
            np.testing.assert_allclose(ours, theirs[name], rtol=1e-12, atol=1e-12, err_msg=name)
        else:
            assert list(ours) == list(theirs[name]), name


def test_stair_ends_the_run_itself_at_9_s_in_both_versions(ref):
    """Stair requests termination at t = 9 s (FMI 2.0: fmi2Discard with fmi2Terminated; FMI 3.0: the
    terminateSimulation flag of fmi3DoStep): the run ends there normally, as FMPy's does."""
    for version in ("fmi2", "fmi3"):
        rec, result = run_alone(ref(version, "Stair"), 0.5, 12.0)
        assert (result.stop_time, result.ended_by, result.steps) == (9.0, ("m",), 18)
        assert rec.time[-1] == 9.0 and rec["m.counter"][-1] == 10


def test_roberts_equals_fmpy_driven_on_the_same_grid(ref):
    """Roberts (FMI 3.0 only, stiff, with an internal fixed-step solver) is sensitive to the last bit of the
    step: FMPy's simulate_fmu steps (n + 1) * h - n * h, which differs from h by rounding, so it is compared
    with FMPy's FMU3Slave stepped exactly as the master steps (t_n = n h, h) to 1e-12, and with
    simulate_fmu within 1e-7 (the rounding's effect)."""
    fmu = ref("fmi3", "Roberts")
    rec, _ = run_alone(fmu, 0.01, 1.0)
    md = read_model_description(str(fmu))
    unzipped = extract(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    names = ["y1", "y2", "y3"]
    slave = FMU3Slave(
        guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="r"
    )
    slave.instantiate()
    slave.enterInitializationMode(tolerance=float(md.defaultExperiment.tolerance), startTime=0.0, stopTime=1.0)
    slave.exitInitializationMode()
    rows = [slave.getFloat64([vr[n] for n in names])]
    for n in range(100):
        slave.doStep(n * 10_000_000 / 1e9, 0.01)
        rows.append(slave.getFloat64([vr[n] for n in names]))
    slave.terminate()
    slave.freeInstance()
    theirs = np.array(rows)
    simulated = simulate_fmu(str(fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=1.0, output_interval=0.01)
    for j, name in enumerate(names):
        np.testing.assert_allclose(rec[f"m.{name}"], theirs[:, j], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rec[f"m.{name}"], simulated[name], rtol=0, atol=1e-7)


def test_resource_reads_its_resources_folder(ref):
    fmu = ref("fmi2", "Resource")
    rec, _ = run_alone(fmu, 0.1, 1.0)
    theirs = simulate_fmu(str(fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=1.0, output_interval=0.1)
    assert list(rec["m.y"]) == list(theirs["y"]) and rec["m.y"][0] == ord("a")  # resources/y.txt holds "a"


def test_bouncing_balls_events_in_fmi3_event_mode(ref):
    """FMI 3.0 BouncingBall offers event mode: the master instantiates it with eventModeUsed and answers
    eventHandlingNeeded (enter event mode, update discrete states, back to step mode); its bounces equal
    FMPy's run in event mode and without it."""
    fmu = ref("fmi3", "BouncingBall")
    structure = build_structure([Component("m", fmu)], [])
    rec = MemoryRecorder()
    with Simulation(structure, 0.01, "jacobi", [rec]) as sim:
        sim.run(3.0)
        assert sim.algorithm.instances[0].event_mode
    for event_mode in (True, False):
        theirs = simulate_fmu(
            str(fmu),
            fmi_type="CoSimulation",
            start_time=0.0,
            stop_time=3.0,
            output_interval=0.01,
            use_event_mode=event_mode,
        )
        # in event mode FMPy records a point with an event twice, before and after it: the master
        # publishes the values after it
        after = np.append(theirs["time"][1:] != theirs["time"][:-1], True)
        assert after.sum() == len(rec) and (not event_mode or (~after).sum() >= 1)
        np.testing.assert_allclose(rec["m.h"], theirs["h"][after], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rec["m.v"], theirs["v"][after], rtol=1e-12, atol=1e-12)
    v = rec["m.v"]
    bounces = int(np.sum((v[:-1] < 0) & (v[1:] > 0)))
    assert bounces >= 3 and rec["m.h"].min() >= -1e-9  # up after each impact, never below the floor


# every type of the FMI 3.0 Feedthrough, with a value that is not its start value
VALUES3 = {
    "Float32_continuous": 0.25,  # exact in a Float32
    "Float32_discrete": -1.5,
    "Float64_continuous": math.pi,
    "Float64_discrete": -math.e,
    "Int8": -128,
    "UInt8": 255,
    "Int16": -32768,
    "UInt16": 65535,
    "Int32": -(2**31),
    "UInt32": 2**32 - 1,
    "Int64": -(2**63),
    "UInt64": 2**64 - 1,
    "Boolean": True,
    "String": "a string \u00e9",
    "Binary": b"\x00\xffbinary",
    "Enumeration": 2,
}


def test_every_type_passes_through_feedthroughs_of_both_versions_unchanged(ref):
    """FMI 2.0 Feedthrough -> FMI 3.0 Feedthrough -> FMI 3.0 Feedthrough: the FMI 2.0 types into their FMI
    3.0 counterparts (Real -> Float64, Integer -> Int32 and Int64, Enumeration -> Enumeration), and every
    FMI 3.0 type on to the last, each arriving as it left, extremes included."""
    f2, f3 = ref("fmi2", "Feedthrough"), ref("fmi3", "Feedthrough")
    start2 = {
        "Float64_continuous_input": 1.0 / 3.0,
        "Float64_discrete_input": -7.25,
        "Int32_input": 2**31 - 1,
        "Boolean_input": True,
        "String_input": "from FMI 2.0",
        "Enumeration_input": 2,
    }
    from_2 = {
        "Float64_continuous": "Float64_continuous",
        "Float64_discrete": "Float64_discrete",
        "Int32": "Int32",
        "Boolean": "Boolean",
        "String": "String",
        "Enumeration": "Enumeration",
    }
    own = {k: v for k, v in VALUES3.items() if k not in from_2}
    own["Int64"] = -(2**63)
    connections = [Connection(f"a.{k}_output", f"b.{v}_input") for k, v in from_2.items()]
    connections.append(Connection("a.Int32_output", "b.Int64_input"))
    own.pop("Int64")
    connections += [Connection(f"b.{k}_output", f"c.{k}_input") for k in VALUES3]
    structure = build_structure(
        [
            Component("a", f2, start_values=start2),
            Component("b", f3, start_values={f"{k}_input": v for k, v in own.items()}),
            Component("c", f3),
        ],
        connections,
    )
    rec = MemoryRecorder()
    with Simulation(structure, 0.1, "gauss-seidel", [rec]) as sim:
        sim.run(0.3)
    expected_b = {**{k: v for k, v in own.items()}, "Int64": 2**31 - 1}
    expected_b.update({v: start2[f"{k}_input"] for k, v in from_2.items()})
    for k, value in expected_b.items():
        assert list(rec[f"b.{k}_output"]) == [value] * 4, k
        assert list(rec[f"c.{k}_output"]) == [value] * 4, k


def test_a_narrowing_connection_is_a_problem_naming_both_ends(ref):
    from orchestrator.errors import StructureError

    f2, f3 = ref("fmi2", "Feedthrough"), ref("fmi3", "Feedthrough")
    with pytest.raises(StructureError) as err:
        build_structure(
            [Component("a", f2), Component("b", f3)],
            [
                Connection("a.Float64_continuous_output", "b.Float32_continuous_input"),
                Connection("a.Int32_output", "b.Int16_input"),
                Connection("a.Int32_output", "b.UInt32_input"),
                Connection("a.String_output", "b.Binary_input"),
            ],
        )
    text = str(err.value)
    assert "a.Float64_continuous_output is Real, b.Float32_continuous_input is Float32 (a Float32 cannot hold" in text
    assert "a.Int32_output is Integer, b.Int16_input is Int16 (a Int16 cannot hold every Integer value)" in text
    assert "b.UInt32_input is UInt32 (a UInt32 cannot hold every Integer value)" in text
    assert "a.String_output is String, b.Binary_input is Binary" in text


def fmpy_alone(fmu: Path, inputs: dict[str, list], outputs: list[str], step: float, n: int) -> dict[str, list]:
    """FMPy's run of ``fmu`` alone (its FMU classes, call by call) fed with ``inputs`` (one value per
    communication point, held over the step that follows it)."""
    md = read_model_description(str(fmu))
    unzipped = extract(str(fmu))
    var = {v.name: v for v in md.modelVariables}
    fmi3 = md.fmiVersion.startswith("3")
    cls = FMU3Slave if fmi3 else FMU2Slave
    slave = cls(
        guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x"
    )
    slave.instantiate()
    if fmi3:
        slave.enterInitializationMode(startTime=0.0, stopTime=n * step)
    else:
        slave.setupExperiment(startTime=0.0, stopTime=n * step)
        slave.enterInitializationMode()

    def set_inputs(k):
        for name, series in inputs.items():
            (slave.setFloat64 if fmi3 else slave.setReal)([var[name].valueReference], [series[k]])

    def get():
        return [(slave.getFloat64 if fmi3 else slave.getReal)([var[o].valueReference])[0] for o in outputs]

    set_inputs(0)
    slave.exitInitializationMode()
    rows = [get()]
    for k in range(n):  # as a master does: step with the inputs of t_k, then set those of t_k+1 and read
        slave.doStep(k * round(step * 1e9) / 1e9, step)
        set_inputs(k + 1)
        rows.append(get())
    slave.terminate()
    slave.freeInstance()
    return {o: [r[j] for r in rows] for j, o in enumerate(outputs)}


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_each_component_of_a_mixed_system_equals_fmpys_run_of_it_fed_its_inputs(ref, algorithm):
    """VanDerPol (FMI 3.0) -> Feedthrough (FMI 2.0) -> Feedthrough (FMI 3.0): each component's recorded
    outputs equal FMPy's run of that FMU alone fed, step-held, with the inputs it received in the run."""
    vdp, f2, f3 = ref("fmi3", "VanDerPol"), ref("fmi2", "Feedthrough"), ref("fmi3", "Feedthrough")
    structure = build_structure(
        [Component("vdp", vdp), Component("f2", f2), Component("f3", f3)],
        [
            Connection("vdp.x0", "f2.Float64_continuous_input"),
            Connection("vdp.x1", "f2.Float64_discrete_input"),
            Connection("f2.Float64_continuous_output", "f3.Float64_continuous_input"),
            Connection("f2.Float64_discrete_output", "f3.Float64_discrete_input"),
        ],
    )
    step, n = 0.01, 300
    rec = MemoryRecorder()
    with Simulation(structure, step, algorithm, [rec]) as sim:
        sim.run(n * step)
    alone = fmpy_alone(vdp, {}, ["x0", "x1"], step, n)
    for o in ("x0", "x1"):
        np.testing.assert_allclose(rec[f"vdp.{o}"], alone[o], rtol=1e-12, atol=1e-12)
    for name, src in (("f2", "vdp"), ("f3", "f2")):
        src_out = ("x0", "x1") if src == "vdp" else ("Float64_continuous_output", "Float64_discrete_output")
        inputs = {
            "Float64_continuous_input": list(rec[f"{src}.{src_out[0]}"]),
            "Float64_discrete_input": list(rec[f"{src}.{src_out[1]}"]),
        }
        fmu = f2 if name == "f2" else f3
        theirs = fmpy_alone(fmu, inputs, ["Float64_continuous_output", "Float64_discrete_output"], step, n)
        for o, series in theirs.items():
            np.testing.assert_allclose(rec[f"{name}.{o}"], series, rtol=1e-12, atol=1e-12, err_msg=f"{name}.{o}")


@pytest.mark.parametrize(
    ("model", "says"),
    [
        ("StateSpace", "variable 'A' is an array (FMI 3.0 <Dimension>): arrays are not supported"),
        ("Clocks", "a scheduled execution FMU without <CoSimulation> or <ModelExchange>: only co-simulation and"),
    ],
)
def test_arrays_and_clocks_are_refused_naming_them(ref, model, says, capsys):
    with pytest.raises(FmuLoadError, match=says.replace("(", r"\(").replace(")", r"\)")):
        read_fmu(ref("fmi3", model))
    assert main(["inspect", str(ref("fmi3", model))]) == 2
    assert says in capsys.readouterr().err


def ssd_document(system: str, stop: float) -> str:
    """An SSD around one ``<ssd:System>`` element, with its default experiment's stop time."""
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
        'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="mixed">\n'
        f'{system}  <ssd:DefaultExperiment startTime="0" stopTime="{stop:g}"/>\n'
        "</ssd:SystemStructureDescription>\n"
    )


MIXED = """  <ssd:System name="mixed">
    <ssd:Elements>
      <ssd:Component name="vdp" source="{vdp}"><ssd:Connectors>
        <ssd:Connector name="x0" kind="output"><ssc:Real/></ssd:Connector>
      </ssd:Connectors></ssd:Component>
      <ssd:Component name="through" source="{f2}"><ssd:Connectors>
        <ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Real/></ssd:Connector>
        <ssd:Connector name="Float64_continuous_output" kind="output"><ssc:Real/></ssd:Connector>
      </ssd:Connectors></ssd:Component>
      <ssd:Component name="stair" source="{stair}"><ssd:Connectors>
        <ssd:Connector name="counter" kind="output"><ssc:Integer/></ssd:Connector>
      </ssd:Connectors></ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="vdp" startConnector="x0" endElement="through"
                      endConnector="Float64_continuous_input"/>
    </ssd:Connections>
  </ssd:System>
"""


def test_an_ssp_of_both_versions_runs_validates_and_ends_where_stair_ends_it(ref, tmp_path, capsys):
    ssd = tmp_path / "mixed" / "SystemStructure.ssd"
    ssd.parent.mkdir()
    system = MIXED.format(vdp=ref("fmi3", "VanDerPol"), f2=ref("fmi2", "Feedthrough"), stair=ref("fmi3", "Stair"))
    ssd.write_text(ssd_document(system, 12))
    assert main(["validate", str(ssd), "--no-build", "--step", "0.1"]) == 0
    assert "valid (3 components, 1 connections" in capsys.readouterr().out
    out = tmp_path / "out"
    assert main(["run", str(ssd), "--step", "0.1", "--out", str(out), "-q"]) == 0
    lines = (out / "results.csv").read_text().splitlines()
    assert lines[-1] == "# run ended at t = 9.0 s (step 90): instance 'stair' requested termination"
    assert lines[-2].startswith("9.0,")
    status = json.loads((out / "results.csv.status.json").read_text())
    assert (status["completed"], status["stopped_at"], status["ended_by"]) == (True, 9.0, ["stair"])
    assert {c["fmi_version"] for c in status["run"]["components"].values()} == {"2.0", "3.0"}
    assert main(["inspect", str(ref("fmi3", "Feedthrough"))]) == 0
    text = capsys.readouterr().out
    assert "(FMI 3.0 co-simulation" in text and "Binary_input" in text and "UInt64" in text


SCENARIO = """
[simulation]
stop = 12.0
step = 0.1
algorithm = "gauss-seidel"

[components.vdp]
fmu = "{vdp}"
parameters = {{ mu = 1.5 }}

[components.ft]
fmu = "{ft}"
start_values = {{ Int8_input = -3, Binary_input = "0a0b" }}

[components.stair]
fmu = "{stair}"

[components.ball]
fmu = "{ball}"
implementation = "ModelExchange"

[[connections]]
from = "vdp.x0"
to = "ft.Float64_continuous_input"

[[events]]
time = 1.0
set = "ft.UInt16_input"
value = 7
"""


@pytest.mark.slow
def test_a_scenario_file_takes_fmi3_fmus_and_its_ssp_export_runs_the_same(ref, tmp_path, capsys):
    """FMI 3.0 components in a TOML scenario (a Binary start value as hexadecimal digits, an event on a
    UInt16, the output interval following a 0.1 s step) and a Model Exchange one, exported to SSP and run
    from there: the same CSV columns and values but the event's; FMI 2.0 Stair ends both runs at 9 s."""
    import pandas as pd

    toml = tmp_path / "s.toml"
    toml.write_text(
        SCENARIO.format(
            vdp=ref("fmi3", "VanDerPol"),
            ft=ref("fmi3", "Feedthrough"),
            stair=ref("fmi2", "Stair"),
            ball=ref("fmi2", "BouncingBall"),
        )
    )
    assert main(["run", str(toml), "--out", str(tmp_path / "a"), "-q"]) == 0
    assert main(["export-ssp", str(toml), str(tmp_path / "s.ssp")]) == 0
    assert main(["run", str(tmp_path / "s.ssp"), "--out", str(tmp_path / "b"), "-q"]) == 0
    capsys.readouterr()
    a, b = (pd.read_csv(tmp_path / d / "results.csv", comment="#", dtype=str) for d in "ab")
    assert list(a.columns) == list(b.columns)
    # a timed event cannot travel in SSP (export-ssp warns, and lists it in its annotation): the rest is equal
    assert list(a["ft.UInt16_output"].iloc[[0, 9, 10, -1]]) == ["0", "0", "7", "7"]  # the event at 1 s
    assert set(b.pop("ft.UInt16_output")) == {"0"} and a.drop(columns="ft.UInt16_output").equals(b)
    assert a["time"].iloc[-1] == "9.0" and set(a["ft.Binary_output"]) == {"0a0b"}
    ball = fmpy_me(ref("fmi2", "BouncingBall"), 0.1, 9.0)  # the Model Exchange ball, integrated here
    np.testing.assert_allclose(a["ball.h"].astype(float), ball["h"], atol=1e-4)
    assert list(a["ft.Int8_output"].unique()) == ["-3"] and len(a) == 91  # a row every 0.1 s step
    for system in (toml, tmp_path / "s.ssp"):  # inspect takes what run takes: every component's FMU
        assert main(["inspect", str(system), "--causality", "input"]) == 0
        out = capsys.readouterr().out
        assert "component ft:" in out and "(FMI 3.0 co-simulation" in out and "(FMI 2.0 co-simulation" in out
        assert "Binary_input" in out and "666f6f" in out and "counter" not in out


# --- Model Exchange: the master integrates the FMU (CVODE) between communication points ---------------------


def run_me(fmu: Path, step: float, stop: float, tolerance: float = 1e-8, **component):
    structure = build_structure(
        [Component("m", fmu, implementation="ModelExchange", tolerance=tolerance, **component)], []
    )
    rec = MemoryRecorder()
    with Simulation(structure, step, "jacobi", [rec]) as sim:
        result = sim.run(stop)
    return rec, result


def fmpy_me(fmu: Path, step: float, stop: float):
    return simulate_fmu(
        str(fmu),
        fmi_type="ModelExchange",
        start_time=0.0,
        stop_time=stop,
        output_interval=step,
        relative_tolerance=1e-8,
        record_events=False,
    )


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_model_exchange_dahlquist_and_van_der_pol_against_exact_solutions_and_fmpy(ref, version):
    """Integrated at relative tolerance 1e-8: Dahlquist (x' = -k x, k = 1) against exp(-t), VanDerPol
    against scipy's DOP853 at 1e-11, both against FMPy's own Model Exchange run (CVode at 1e-8)."""
    from scipy.integrate import solve_ivp

    rec, _ = run_me(ref(version, "Dahlquist"), 0.1, 10.0)
    np.testing.assert_allclose(rec["m.x"], np.exp(-rec.time), rtol=0, atol=1e-6)
    np.testing.assert_allclose(rec["m.x"], fmpy_me(ref(version, "Dahlquist"), 0.1, 10.0)["x"], rtol=0, atol=1e-6)
    rec, _ = run_me(ref(version, "VanDerPol"), 0.01, 20.0)
    exact = solve_ivp(
        lambda t, x: [x[1], (1 - x[0] ** 2) * x[1] - x[0]],
        (0, 20),
        [2.0, 0.0],
        t_eval=rec.time,
        rtol=1e-11,
        atol=1e-12,
        method="DOP853",
    )
    for j, name in enumerate(("x0", "x1")):
        np.testing.assert_allclose(rec[f"m.{name}"], exact.y[j], rtol=0, atol=1e-5)
        np.testing.assert_allclose(rec[f"m.{name}"], fmpy_me(ref(version, "VanDerPol"), 0.01, 20.0)[name], atol=2e-5)


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_model_exchange_bouncing_ball_handles_its_state_events(ref, version):
    """The ball's impacts are state events (roots of its event indicator h): located by the solver inside
    the communication steps, answered by the event iteration (v -> -e v), the solver restarted; the same
    bounces as FMPy's Model Exchange run, and the ball never below the floor."""
    rec, _ = run_me(ref(version, "BouncingBall"), 0.01, 3.0)
    theirs = fmpy_me(ref(version, "BouncingBall"), 0.01, 3.0)
    np.testing.assert_allclose(rec["m.h"], theirs["h"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rec["m.v"], theirs["v"], rtol=0, atol=1e-5)
    v = rec["m.v"]
    assert int(np.sum((v[:-1] < 0) & (v[1:] > 0))) >= 3 and rec["m.h"].min() >= -1e-9
    # the first impact where free fall from 1 m puts it: t = sqrt(2 / g)
    first = int(np.argmax(v[1:] > 0)) + 1
    assert rec.time[first - 1] < math.sqrt(2 / 9.81) <= rec.time[first]


def test_model_exchange_roberts_a_stiff_system_against_fmpy(ref):
    rec, _ = run_me(ref("fmi3", "Roberts"), 0.01, 1.0)
    theirs = fmpy_me(ref("fmi3", "Roberts"), 0.01, 1.0)
    for name in ("y1", "y2", "y3"):
        scale = float(np.max(np.abs(theirs[name])))
        np.testing.assert_allclose(rec[f"m.{name}"], theirs[name], rtol=0, atol=1e-5 * scale, err_msg=name)


def test_model_exchange_feedthrough_takes_its_inputs_in_event_mode_and_passes_them_on(ref):
    """Inputs set between steps (continuous and discrete alike) are taken as an event (FMI allows
    discrete inputs only in event mode): a Model Exchange Feedthrough (FMI 3.0) fed by a co-simulated
    VanDerPol and a co-simulated Stair passes each value on unchanged, at every communication point."""
    structure = build_structure(
        [
            Component("vdp", ref("fmi2", "VanDerPol")),
            Component("stair", ref("fmi3", "Stair")),
            Component("me", ref("fmi3", "Feedthrough"), implementation="ModelExchange"),
        ],
        [
            Connection("vdp.x0", "me.Float64_continuous_input"),
            Connection("stair.counter", "me.Int32_input"),
        ],
    )
    rec = MemoryRecorder()
    with Simulation(structure, 0.1, "gauss-seidel", [rec]) as sim:
        result = sim.run(5.0)
    assert result.ended_by == ()
    assert list(rec["me.Float64_continuous_output"]) == list(rec["vdp.x0"])
    assert list(rec["me.Int32_output"]) == list(rec["stair.counter"]) and rec["stair.counter"][-1] == 6


def stepped_twice_from_a_saved_state(info) -> list[list]:
    """VanDerPol's (x0, x1) over ten steps of 0.1 s after t = 1 s, twice: from the state saved at 1 s, and
    again after restoring it (through the instance's StateStore, as an iterated master does)."""
    from orchestrator.fmi import Extractions, make_instance

    ex = Extractions()
    inst = make_instance(info, "vdp", ex.directory(info), tolerance=1e-8)
    try:
        inst.instantiate()
        inst.setup_experiment(0.0, 10.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        for k in range(10):
            inst.do_step(k * 0.1, 0.1)
        store = inst.state_store()
        saved = store.save(1.0)
        step = inst.step_call(0.1)
        runs = []
        for _ in range(2):
            values = []
            for k in range(10, 20):
                inst.check_step(step.fn(step.component, k * 0.1, 0.1, 0), k * 0.1)
                values.append(inst.get(["x0", "x1"]))
            runs.append(values)
            store.restore(saved, 1.0)
        store.free(saved)
        return runs
    finally:
        inst.free()
        ex.close()


def test_a_model_exchange_state_restored_steps_again_to_the_same_values(ref):
    """What an iterated master does with a component: save its state, step, restore, step again. The
    restored Model Exchange FMU restarts its solver from the restored states: bit-identical values."""
    runs = stepped_twice_from_a_saved_state(read_fmu(ref("fmi2", "VanDerPol")).with_interface("ModelExchange"))
    assert runs[0] == runs[1] and runs[0][-1] != runs[0][0]


MIXED_ME = """  <ssd:System name="mixed">
    <ssd:Elements>
      <ssd:Component name="vdp" source="{vdp}" implementation="ModelExchange"><ssd:Connectors>
        <ssd:Connector name="x0" kind="output"><ssc:Real/></ssd:Connector>
      </ssd:Connectors></ssd:Component>
      <ssd:Component name="through" source="{f3}" implementation="CoSimulation"><ssd:Connectors>
        <ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Real/></ssd:Connector>
      </ssd:Connectors></ssd:Component>
      <ssd:Component name="ball" source="{ball}" implementation="ModelExchange"/>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="vdp" startConnector="x0" endElement="through"
                      endConnector="Float64_continuous_input"/>
    </ssd:Connections>
  </ssd:System>
"""


def test_an_ssp_mixing_versions_and_interfaces_runs_and_matches_fmpy(ref, tmp_path, capsys):
    """The issue's system: FMI 2.0 and 3.0, co-simulation and Model Exchange, connected, run with
    `traverse run`; each component equals FMPy's run of it alone (Model Exchange within the solvers'
    tolerance); export-ssp writes the interfaces back as given."""
    import pandas as pd

    ssd = tmp_path / "mixed" / "SystemStructure.ssd"
    ssd.parent.mkdir()
    vdp, f3, ball = ref("fmi2", "VanDerPol"), ref("fmi3", "Feedthrough"), ref("fmi3", "BouncingBall")
    ssd.write_text(ssd_document(MIXED_ME.format(vdp=vdp, f3=f3, ball=ball), 3))
    out = tmp_path / "out"
    assert main(["run", str(ssd), "--step", "0.01", "--out", str(out), "-q"]) == 0
    capsys.readouterr()
    rec = pd.read_csv(out / "results.csv", comment="#")  # a row every 20 ms (the SSP gives no interval)
    theirs = simulate_fmu(
        str(vdp),
        fmi_type="ModelExchange",
        start_time=0.0,
        stop_time=3.0,
        output_interval=0.02,
        relative_tolerance=1e-6,
        record_events=False,
    )
    np.testing.assert_allclose(rec["time"], theirs["time"], atol=1e-12)
    np.testing.assert_allclose(rec["vdp.x0"], theirs["x0"], atol=1e-4)
    assert list(rec["through.Float64_continuous_output"]) == list(rec["vdp.x0"])
    ball_theirs = fmpy_me(ball, 0.02, 3.0)
    np.testing.assert_allclose(rec["ball.h"], ball_theirs["h"], atol=1e-4)
    from orchestrator.ssp import export_ssp, import_ssp

    system, structure = import_ssp(ssd, step=0.01)
    assert {n: structure.fmus[n].interface for n in structure.names} == {
        "vdp": "ModelExchange",
        "through": "CoSimulation",
        "ball": "ModelExchange",
    }
    export_ssp(structure, tmp_path / "again.ssp", stop=3.0, step=0.01)
    again_system, again = import_ssp(tmp_path / "again.ssp")
    again_system.close()  # the archive's extraction (the structure's descriptions are read already)
    assert {n: again.fmus[n].interface for n in again.names} == {
        n: structure.fmus[n].interface for n in structure.names
    }
    # a Model Exchange component's solver settings travel in an org.traverse annotation
    from dataclasses import replace

    tuned = [replace(c, tolerance=1e-9, max_step=0.005) if c.name == "vdp" else c for c in structure.components]
    tuned_structure = build_structure(tuned, list(structure.connections.values()))
    export_ssp(tuned_structure, tmp_path / "tuned.ssp", stop=3.0, step=0.01)
    back_system, back = import_ssp(tmp_path / "tuned.ssp")
    back_system.close()
    assert (back.component("vdp").tolerance, back.component("vdp").max_step) == (1e-9, 0.005)
    assert back.component("ball").tolerance is None


def test_an_interface_the_fmu_does_not_offer_is_a_problem_naming_what_it_offers(ref, project_fmu_dir):
    from orchestrator.errors import StructureError

    with pytest.raises(StructureError) as err:
        build_structure(
            [
                Component("engine", project_fmu_dir / "engine.fmu", implementation="ModelExchange"),
                Component("ball", ref("fmi3", "BouncingBall"), implementation="Scheduled"),
                Component("vdp", ref("fmi3", "VanDerPol"), implementation="ModelExchange", tolerance=-1.0),
            ],
            [],
        )
    text = str(err.value)
    assert "engine.fmu: no ModelExchange interface (the FMU offers CoSimulation)" in text
    assert "implementation 'Scheduled': expected 'CoSimulation' or 'ModelExchange'" in text
    assert "tolerance -1.0: expected a positive number" in text


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_model_exchange_stair_steps_at_its_time_events_and_ends_the_run_at_9_s(ref, version):
    """Stair as Model Exchange: its counter steps at time events (nextEventTime, every second, between
    communication points of 0.3 s), and it requests termination in its event iteration at 9 s: the run
    ends at the communication point after, like the co-simulated Stair's counts."""
    rec, result = run_me(ref(version, "Stair"), 0.25, 12.0)
    assert result.ended_by == ("m",) and result.stop_time == 9.0
    cs, _ = run_alone(ref(version, "Stair"), 0.25, 12.0)
    assert list(rec["m.counter"]) == list(cs["m.counter"])
    assert [int(c) for c in rec["m.counter"][::4]] == list(range(1, 11))  # one more each second


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_a_co_simulation_state_restored_steps_again_to_the_same_values(ref, version):
    """The iterated masters' use of FMU state (fmi2GetFMUstate / fmi3GetFMUState ...) on FMUs we did not
    write: save, step, restore, step again: bit-identical, and different from where it was saved."""
    runs = stepped_twice_from_a_saved_state(read_fmu(ref(version, "VanDerPol")))
    assert runs[0] == runs[1] and runs[0][-1] != runs[0][0]
