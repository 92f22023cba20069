"""The master with an FMU that is not ours: the small C co-simulation FMU of tests/c_fmu.py (skipped
without a C compiler), its reading, running and injected faults, among them a segfault and a step that
never returns, which ``traverse run`` survives by supervising the simulation in a process of its own
(orchestrator/supervise.py).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from c_fmu import fault_system

from orchestrator.errors import FmuCallError, OrchestratorError
from orchestrator.fmi import Extractions, Instance, read_fmu
from orchestrator.observers import MemoryRecorder
from orchestrator.simulation import Simulation
from orchestrator.structure import Component, Connection, build_structure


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


def test_a_logged_error_stops_the_run_where_it_happened_between_sparse_recordings(c_fmu):
    """With only a recorder every 4 points and no declared range, the loop skips the points in between, but
    the flag the instance raises when it logs an error makes the run look at that point: it stops at 0.75 s
    (step 3), not at the next recorded point (1.0 s)."""
    structure = build_structure([Component("C", c_fmu, parameters={"k": -1.0})], [])
    rec = MemoryRecorder(["C.steps"], interval=4)
    with Simulation(structure, 0.25, "jacobi", [rec]) as sim:
        with pytest.raises(FmuCallError) as err:
            sim.run(2.0)
        assert sim.algorithm is not None and sim.algorithm.n == 3
    assert (err.value.instance, err.value.time) == ("C", 0.75)
    assert list(rec.time) == [0.0] and rec.error is err.value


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


def run_cli(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.entry", *argv], capture_output=True, text=True, timeout=timeout
    )


def ended(out: Path) -> tuple[list[str], dict]:
    """The CSV's lines as ``time,C.steps`` (comments as they are) and the status file."""
    lines = (out / "results.csv").read_text().splitlines()
    j = lines[0].split(",").index("C.steps")
    short = [line if line.startswith("#") else ",".join(line.split(",")[0 : j + 1 : j]) for line in lines]
    return short, json.loads((out / "results.csv.status.json").read_text())


def test_an_fmu_that_segfaults_leaves_a_marked_csv_and_a_status_naming_the_signal(c_fmu, tmp_path):
    out = tmp_path / "out"
    proc = run_cli("run", str(fault_system(c_fmu, tmp_path / "sys", -6)), "--step", "0.25", "--out", str(out), "-q")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert (
        "simulation failed: the simulation process died of SIGSEGV after its communication point at t = 0.5 s (step 2)"
        in (proc.stderr)
    )
    lines, status = ended(out)
    # the steps before the crash are kept: the recorder flushes every row as it writes it
    assert lines[1:4] == ["0.0,0", "0.25,1", "0.5,2"]
    assert lines[-1].startswith("# run stopped at t = 0.5 s (step 2): the simulation process died of SIGSEGV")
    assert (status["completed"], status["running"], status["stopped_at"], status["step"], status["rows"]) == (
        False,
        False,
        0.5,
        2,
        3,
    )
    assert "SIGSEGV" in status["reason"] and status["files"] == ["results.csv", "results.csv.status.json"]
    assert not (out / ".traverse.lock").exists()


def test_the_same_segfault_in_process_kills_the_command_and_leaves_a_status_still_running(c_fmu, tmp_path):
    """Why the supervision exists: with --in-process the crash takes the command with it, before any
    marker; the status written at set-up never says complete."""
    out = tmp_path / "out"
    proc = run_cli(
        "run", str(fault_system(c_fmu, tmp_path / "sys", -6)), "--step", "0.25", "--out", str(out), "-q", "--in-process"
    )
    assert proc.returncode == -signal.SIGSEGV
    lines, status = ended(out)
    assert lines[-1] == "0.5,2" and status["running"] is True and status["completed"] is False


def test_a_step_that_never_returns_is_killed_at_the_timeout_and_marked(c_fmu, tmp_path, monkeypatch, capsys):
    from orchestrator import supervise
    from orchestrator.cli import main

    monkeypatch.setattr(supervise, "GRACE", 0.2)
    out = tmp_path / "out"
    ssd = fault_system(c_fmu, tmp_path / "sys", -7)
    code = main(["run", str(ssd), "--step", "0.25", "--out", str(out), "-q", "--timeout", "0.5"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert "passed --timeout 0.5 s of wall time in the step from t = 0.5 s (step 2)" in err
    assert "the simulation process was killed" in err
    lines, status = ended(out)
    assert lines[1:4] == ["0.0,0", "0.25,1", "0.5,2"] and lines[-1].startswith("# run stopped at t = 0.5 s (step 2)")
    assert status["stopped_at"] == 0.5 and "--timeout" in status["reason"] and status["interrupted"] is None


def start_hung_run(c_fmu: Path, tmp_path: Path, out: Path) -> subprocess.Popen:
    """`traverse run` of a system whose FMU never returns from its third step, started in a process of its
    own; returned once that step hangs (the CSV has its first three rows)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.entry", "run", str(fault_system(c_fmu, tmp_path / "sys", -7))]
        + ["--step", "0.25", "--out", str(out), "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    csv = out / "results.csv"
    deadline = time.monotonic() + 60
    while not (csv.exists() and len(csv.read_text().splitlines()) >= 4):  # hung in its third step
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return proc


@pytest.mark.slow
def test_a_signal_to_a_run_hung_in_an_fmu_kills_it_after_the_grace_and_marks_it_interrupted(c_fmu, tmp_path):
    out = tmp_path / "out"
    proc = start_hung_run(c_fmu, tmp_path, out)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "run interrupted by SIGTERM at t = 0.5 s (step 2)" in err
    lines, status = ended(out)
    assert lines[-1] == "# run interrupted by SIGTERM at t = 0.5 s (step 2)" and status["interrupted"] == "SIGTERM"


@pytest.mark.slow
def test_a_run_hung_in_an_fmu_whose_supervisor_is_killed_marks_its_results_itself_and_exits(c_fmu, tmp_path):
    """SIGKILL of the supervisor while the simulation hangs inside fmi2DoStep: nobody is left to kill it.
    Its watchdog thread sees the supervisor gone, waits GRACE for a communication point that never comes,
    marks the results at the last point reached (as interrupted by SIGHUP, like a run that stops at its
    next point) and ends the process: no orphan hangs on."""
    from orchestrator.supervise import GRACE

    out = tmp_path / "out"
    proc = start_hung_run(c_fmu, tmp_path, out)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert len(children) == 1, children
    child = int(children[0])
    proc.kill()
    proc.communicate(timeout=60)
    deadline = time.monotonic() + GRACE + 10
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    if Path(f"/proc/{child}").exists():
        os.kill(child, signal.SIGKILL)  # not left spinning on the machine
        raise AssertionError("the hung simulation outlived its supervisor")
    lines, status = ended(out)
    assert lines[-1] == "# run interrupted by SIGHUP at t = 0.5 s (step 2)"
    assert status["completed"] is False and status["running"] is False and status["interrupted"] == "SIGHUP"
    assert "did not reach its next communication point" in status["reason"]


def test_an_fmu_that_ends_normally_under_supervision_gives_the_same_csv_as_in_process(c_fmu, tmp_path, capsys):
    from orchestrator.cli import main

    ssd = fault_system(c_fmu, tmp_path / "sys", 2.0)
    outputs = {}
    for mode in ((), ("--in-process",)):
        out = tmp_path / ("in" if mode else "sup")
        assert main(["run", str(ssd), "--step", "0.25", "--out", str(out), "-q", *mode]) == 0
        outputs[mode] = capsys.readouterr().out, (out / "results.csv").read_text()
    (sup_out, sup_csv), (in_out, in_csv) = outputs.values()
    assert sup_csv == in_csv and sup_csv.splitlines()[-1].startswith("2.0,0.0,8,")
    # the child's messages come back through the supervisor's stdout
    assert sup_out.replace("sup", "in").split(" simulated in ")[0] == in_out.split(" simulated in ")[0]


def _with_description(c_fmu: Path, dst: Path, xml: str) -> Path:
    import zipfile

    with zipfile.ZipFile(c_fmu) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, xml if name == "modelDescription.xml" else zin.read(name))
    return dst


def test_a_unit_without_base_units_connects_to_a_unit_of_the_same_name_and_expand_notes_it(c_fmu, tmp_path):
    """Some exporters write a dimensionless unit as <Unit name="1"/>, with no base units: connected to a
    '1' that has them (<BaseUnit/>), it is the same unit by name, not "incompatible"; a different name
    stays refused, since nothing says how they relate."""
    from types import SimpleNamespace

    from c_fmu import MODEL_DESCRIPTION

    from orchestrator.errors import StructureError
    from orchestrator.slots import conversion_report

    def variant(name: str, definition: str, unit: str) -> Path:
        xml = MODEL_DESCRIPTION.replace('<Unit name="rad/s"><BaseUnit s="-1" rad="1"/></Unit>', definition)
        return _with_description(c_fmu, tmp_path / name, xml.replace('unit="rad/s"', f'unit="{unit}"'))

    with_base = variant("with_base.fmu", '<Unit name="1"><BaseUnit/></Unit>', "1")
    bare = variant("bare.fmu", '<Unit name="1"/>', "1")
    other = variant("other.fmu", '<Unit name="-"/>', "-")
    structure = build_structure(
        [Component("A", with_base, parameters={"k": 2.0}), Component("B", bare, parameters={"k": 3.0})],
        [Connection("A.y", "B.u")],
    )
    assert structure.conversions[("B", "u")] == (1.0, 0.0)
    assert conversion_report(SimpleNamespace(vehicles=()), structure) == [
        "A.y -> B.u: '1' connected to '1' by name (no base units defined in bare.fmu)"
    ]
    rec = MemoryRecorder()
    with Simulation(structure, 0.25, "jacobi", [rec]) as sim:
        sim.run(0.5)
    assert list(rec["B.y"]) == [0.0, 0.0, 0.0]  # A.y = 2 * 0 with nothing on A.u; the run goes
    with pytest.raises(StructureError, match=r"incompatible units '1' \[1\] -> '-' \[\?\]"):
        build_structure([Component("A", with_base), Component("B", other)], [Connection("A.y", "B.u")])


def test_a_simulation_process_ending_before_its_results_exist_is_exit_1_with_a_status(tmp_path, capsys):
    """Regression (found by the damaged-library fuzz test): the dynamic loader refusing a corrupt FMU binary
    ends the process with exit code 127 ("Inconsistency detected by ld.so"), which passed through as the
    command's exit code, and a process dying before its CSV existed left no status file."""
    from orchestrator.supervise import run_supervised

    csv_path = tmp_path / "out" / "results.csv"
    says = "exited with code 127, not one of Traverse's,"
    code = run_supervised(lambda: os._exit(127), csv_path=csv_path, name="traverse run")
    assert code == 1
    err = capsys.readouterr().err
    assert f"simulation failed: the simulation process {says} before its first communication point" in err, err
    assert "Traceback" not in err and not csv_path.exists()
    status = json.loads((tmp_path / "out" / "results.csv.status.json").read_text())
    assert (status["completed"], status["running"], status["rows"], status["stopped_at"]) == (False, False, 0, None)
    assert says in status["reason"]
