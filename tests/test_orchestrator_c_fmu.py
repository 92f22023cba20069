"""The master with an FMU that is not ours: a small C co-simulation FMU compiled here with the FMI headers
FMPy ships (skipped without a C compiler).

It differs from the pythonfmu FMUs wherever a master could have leaned on them: sparse value references,
its own UnitDefinitions, a String parameter and output, a Boolean output, errors logged through the
variadic FMI logger with printf arguments, and no FMU-state support.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import textwrap
import zipfile
from pathlib import Path

import fmpy
import pytest

from orchestrator.errors import FmuCallError, OrchestratorError
from orchestrator.fmi import Extractions, Instance, read_fmu
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure

GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"

SOURCE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "fmi2Functions.h"

typedef struct {
    double k, u, time;
    int steps;
    char label[64];
    char name[64];
    const fmi2CallbackFunctions *cb;
} Model;

static void fail(Model *m, const char *what, double value) {
    m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "logStatusError",
                  "%s: %s (got %g)", m->name, what, value);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    if (type != fmi2CoSimulation || strcmp(guid, "GUID") != 0) return NULL;
    Model *m = calloc(1, sizeof(Model));
    m->k = 2.0;
    strcpy(m->label, "c");
    strncpy(m->name, name, sizeof(m->name) - 1);
    m->cb = cb;
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDef, fmi2Real stop) { ((Model *)c)->time = start; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 5: v[i] = m->k; break;
            case 10: v[i] = m->u; break;
            case 11: v[i] = (m->k == -5 && m->steps >= 3) ? NAN : m->k * m->u; break;
            default: fail(m, "no Real with this value reference", vr[i]); return fmi2Error;
        }
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 5) m->k = v[i];
        else if (vr[i] == 10) m->u = v[i];
        else { fail(m, "no settable Real with this value reference", vr[i]); return fmi2Error; }
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 20) { fail(m, "no Integer with this value reference", vr[i]); return fmi2Error; }
        v[i] = m->steps;
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    fail(c, "no settable Integer", n); return fmi2Error;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 21) { fail(m, "no Boolean with this value reference", vr[i]); return fmi2Error; }
        v[i] = m->k * m->u > 0;
    }
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    fail(c, "no settable Boolean", n); return fmi2Error;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 30 && vr[i] != 31) { fail(m, "no String with this value reference", vr[i]); return fmi2Error; }
        v[i] = m->label;
    }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 30) { fail(m, "no settable String with this value reference", vr[i]); return fmi2Error; }
        strncpy(m->label, v[i], sizeof(m->label) - 1);
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model *m = c;
    if (!(h > 0)) { fail(m, "the communication step must be positive", h); return fmi2Error; }
    m->steps += 1;
    m->time = t + h;
    /* faults on demand, at the third step: k = -1 logs an error but reports OK; -2, -3, -4 return
       fmi2Error, fmi2Fatal, fmi2Discard (with a message); -5 makes the output NaN from then on */
    if (m->steps == 3 && m->k < 0 && m->k > -5) {
        m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "logStatusError",
                      "%s: k = %g is negative, the output is garbage", m->name, m->k);
        if (m->k == -2) return fmi2Error;
        if (m->k == -3) return fmi2Fatal;
        if (m->k == -4) return fmi2Discard;
    }
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }

#define UNSUPPORTED { fail(c, "unsupported function", 0); return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) UNSUPPORTED
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) UNSUPPORTED
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) UNSUPPORTED
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) UNSUPPORTED
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) UNSUPPORTED
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) UNSUPPORTED
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
    const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real dz[]) UNSUPPORTED
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer o[], const fmi2Real v[]) UNSUPPORTED
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer o[], fmi2Real v[]) UNSUPPORTED
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) UNSUPPORTED
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) UNSUPPORTED
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) UNSUPPORTED
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) UNSUPPORTED
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) UNSUPPORTED
""".replace('"GUID"', '"' + GUID + '"')

MODEL_DESCRIPTION = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CScaler" guid="{GUID}" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="CScaler" canHandleVariableCommunicationStepSize="true"/>
  <UnitDefinitions>
    <Unit name="rad/s"><BaseUnit s="-1" rad="1"/></Unit>
  </UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="k" valueReference="5" \
causality="parameter" variability="tunable"><Real start="2"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="10" causality="input"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="11" \
causality="output" initial="calculated"><Real unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="steps" valueReference="20" \
causality="output" variability="discrete" initial="calculated"><Integer/></ScalarVariable>
    <ScalarVariable name="positive" valueReference="21" \
causality="output" variability="discrete" initial="calculated"><Boolean/></ScalarVariable>
    <ScalarVariable name="label" valueReference="30" \
causality="parameter" variability="fixed"><String start="c"/></ScalarVariable>
    <ScalarVariable name="label_out" valueReference="31" \
causality="output" variability="discrete" initial="calculated"><String/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3" dependencies="1 2" dependenciesKind="dependent dependent"/>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies="1 2" dependenciesKind="dependent dependent"/>
      <Unknown index="7" dependencies="6" dependenciesKind="dependent"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="3" dependencies="1 2"/>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies="1 2"/>
      <Unknown index="7" dependencies="6"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def c_fmu(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None or fmpy.platform != "linux64":
        pytest.skip("needs a C compiler on linux64")
    d = tmp_path_factory.mktemp("c_fmu")
    src = d / "cscaler.c"
    src.write_text(textwrap.dedent(SOURCE))
    lib = d / "CScaler.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O1", f"-I{headers}", "-o", str(lib), str(src)], check=True, capture_output=True
    )
    fmu = d / "cscaler.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MODEL_DESCRIPTION)
        z.write(lib, "binaries/linux64/CScaler.so")
    return fmu


@pytest.fixture(scope="module")
def rpm_fmu(example_fmus):
    return example_fmus["example_rpm_source"]


def test_c_fmu_passes_fmpy_validation_and_reads(c_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(c_fmu)) == []
    info = read_fmu(c_fmu)
    assert {n: v.value_reference for n, v in info.variables.items()} == {
        "k": 5,
        "u": 10,
        "y": 11,
        "steps": 20,
        "positive": 21,
        "label": 30,
        "label_out": 31,
    }
    assert info.feedthrough("y") == ("u",) and info.feedthrough("steps") == ()
    assert not info.can_get_and_set_state


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_c_fmu_runs_with_units_strings_and_booleans(c_fmu, rpm_fmu, algorithm):
    structure = build_structure(
        [
            Component("C", c_fmu, parameters={"k": 3.0, "label": "tractor"}),
            Component("src", rpm_fmu, parameters={"value": 30.0}),
        ],
        [Connection("src.speed", "C.u")],
    )
    rec = MemoryRecorder()
    with Simulation(structure, 0.25, algorithm, [rec]) as sim:
        result = sim.run(1.0)
    assert result.order == (("src", "C") if algorithm == "gauss-seidel" else ("C", "src"))
    assert list(rec["C.y"]) == pytest.approx([3.0 * math.pi] * 5, rel=1e-15)  # 30 rpm = pi rad/s, times k
    assert list(rec["C.steps"]) == [0, 1, 2, 3, 4]
    assert list(rec["C.positive"]) == [True] * 5
    assert list(rec["C.label_out"]) == ["tractor"] * 5


def test_c_fmu_error_message_formatted_from_the_variadic_logger(c_fmu):
    info = read_fmu(c_fmu)
    ex = Extractions()
    inst = Instance(info, "cinst", ex.directory(info))
    try:
        inst.instantiate()
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        with pytest.raises(FmuCallError) as err:
            inst.do_step(0.5, -0.125)
        assert (err.value.call, err.value.status_name, err.value.time) == ("fmi2DoStep", "error", 0.5)
        assert err.value.message == "cinst: the communication step must be positive (got -0.125)"
        with pytest.raises(OrchestratorError, match="does not declare canGetAndSetFMUstate"):
            inst.get_state()
    finally:
        inst.free()
        ex.close()


def test_a_step_that_logged_an_error_is_a_failure_whatever_status_carried_it(c_fmu, tmp_path):
    """The convention (orchestrator/fmi/instance.py, Instance.error_logged): the C FMU logs an error in its
    third doStep and still returns fmi2OK; the run stops at that communication point as a failed step."""
    from orchestrator.observers import CsvRecorder

    structure = build_structure([Component("C", c_fmu, parameters={"k": -1.0})], [])
    csv = tmp_path / "out.csv"
    with Simulation(structure, 0.25, "jacobi", [CsvRecorder(csv, ["C.steps"])]) as sim:
        with pytest.raises(FmuCallError) as err:
            sim.run(2.0)
    assert (err.value.instance, err.value.time) == ("C", 0.75)
    assert "logged an error although its calls returned OK: C: k = -1 is negative" in str(err.value)
    lines = csv.read_text().splitlines()
    assert lines[1:4] == ["0.0,0", "0.25,1", "0.5,2"] and lines[-1].startswith("# run stopped at t = 0.75 s")


@pytest.mark.parametrize(
    ("k", "status", "says"),
    [(-2.0, "error", "k = -2 is negative"), (-3.0, "fatal", "k = -3 is negative"), (-4.0, "discard", "k = -4")],
)
def test_an_fmu_failing_mid_run_leaves_a_marked_csv_and_a_status(c_fmu, rpm_fmu, tmp_path, k, status, says):
    """Fault injection: the C FMU returns fmi2Error, fmi2Fatal or fmi2Discard in its third step."""
    import json

    from orchestrator.observers import CsvRecorder

    structure = build_structure(
        [Component("C", c_fmu, parameters={"k": k}), Component("src", rpm_fmu, parameters={"value": 30.0})],
        [Connection("src.speed", "C.u")],
    )
    csv = tmp_path / "out.csv"
    with Simulation(structure, 0.25, "jacobi", [CsvRecorder(csv, ["C.steps"])]) as sim:
        with pytest.raises(FmuCallError) as err:
            sim.run(2.0)
    assert (err.value.instance, err.value.call, err.value.status_name) == ("C", "fmi2DoStep", status)
    assert says in str(err.value)
    lines = csv.read_text().splitlines()
    assert lines[1:4] == ["0.0,0", "0.25,1", "0.5,2"] and lines[-1].startswith("# run stopped at t = 0.5 s")
    state = json.loads((tmp_path / "out.csv.status.json").read_text())
    assert state["completed"] is False and state["stopped_at"] == 0.5 and says in state["reason"]


def test_an_fmu_output_turning_nan_stops_the_run_where_it_appears(c_fmu, rpm_fmu, tmp_path):
    from orchestrator.errors import NonFiniteValueError
    from orchestrator.observers import CsvRecorder

    structure = build_structure(
        [
            Component("src", rpm_fmu, parameters={"value": 30.0}),
            Component("C", c_fmu, parameters={"k": -5.0}),
            Component("D", c_fmu, parameters={"k": 1.0}),
        ],
        [Connection("src.speed", "C.u"), Connection("C.y", "D.u")],
    )
    csv = tmp_path / "out.csv"
    with Simulation(structure, 0.25, "jacobi", [CsvRecorder(csv, ["C.y"])]) as sim:
        with pytest.raises(NonFiniteValueError) as err:
            sim.run(2.0)
    assert (err.value.variable, err.value.target, err.value.time) == ("C.y", "D.u", 0.75)
    lines = csv.read_text().splitlines()
    assert lines[-1].startswith("# run stopped at t = 0.75 s") and all("nan" not in line for line in lines[1:-1])
