"""pythonfmu FMUs called directly (orchestrator/fmi/direct.py) against the same FMUs through their binary.

The binary is the yardstick: every call of a scripted session (values of every type, steps, states and
their serialization, out-of-range inputs, a failing model, a slave that ends the run, one that raises, one
that returns integers for Reals) must give the same statuses, values and log messages both ways, and the
paper scenario the same bytes in its results.
"""

from __future__ import annotations

import logging
import textwrap
from pathlib import Path

import pytest

from orchestrator.errors import FmuCallError
from orchestrator.fmi import Extractions, Instance, make_instance, read_fmu
from orchestrator.fmi.direct import ENVIRONMENT, FUNCTIONS, DirectInstance, is_pythonfmu, python_fmus_mode

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fmus(example_fmus):
    return example_fmus


def _session(inst: Instance, script) -> list:
    """Run ``script(inst, say)`` and return what it said, every FMI failure and log message included."""
    said: list = []
    log = inst._log

    def logged(status, category, message):
        said.append(("log", status, category, message))
        log(status, category, message)

    inst._log = logged  # type: ignore[method-assign]

    def say(what, fn):
        try:
            said.append((what, fn()))
        except FmuCallError as e:
            said.append((what, "failed", e.call, e.status_name))
            return False
        return True

    script(inst, say)
    return said


def _both(path: Path, script, monkeypatch) -> tuple[list, list]:
    """The session through the binary and directly, each with an instance of its own."""
    out = []
    for mode in ("binary", "direct"):
        monkeypatch.setenv(ENVIRONMENT, mode)
        info = read_fmu(path, strict=False)
        ex = Extractions()
        inst = make_instance(info, "X", ex.directory(info))
        assert isinstance(inst, DirectInstance) == (mode == "direct")
        try:
            out.append(_session(inst, script))
        finally:
            if not getattr(inst, "_fatal", False):  # the binary has dropped its slave after a fatal
                inst.free()
            ex.close()
    return out[0], out[1]


def _start(inst: Instance, say, params: dict | None = None) -> None:
    inst.instantiate()
    if params:
        say("params", lambda: inst.set(params))
    say("setup", lambda: inst.setup_experiment(0.0))
    say("enter", inst.enter_initialization_mode)
    say("exit", inst.exit_initialization_mode)


def _outputs(inst: Instance) -> list[str]:
    return [v.name for v in inst.info.variables.values() if v.causality == "output"]


def _values(inst: Instance, names) -> list:
    """Values by name, with their Python types (a float and an equal int must not pass for each other)."""
    return [(v, type(v).__name__) for v in inst.get(names)]


def test_every_call_of_a_model_session_agrees_with_the_binary(fmus, monkeypatch):
    def script(inst, say):
        _start(inst, say, {"k": 2.0, "initial.x": 1.0})
        t = 0.0
        for u in (1.5, -0.25, 3.0):
            say("set", lambda u=u: inst.set({"u": u}))
            say("step", lambda t=t: inst.do_step(t, 0.5))
            t += 0.5
            say("get", lambda: _values(inst, ["y", "u", "k"]))
        state = inst.get_state()
        blob = inst.serialize_state(state)
        said_blob = ("blob", blob)
        say("step", lambda: inst.do_step(t, 0.5))
        say("get", lambda: _values(inst, ["y"]))
        inst.set_state(state)
        say("restored", lambda: _values(inst, ["y", "u"]))
        inst.set_state(inst.deserialize_state(blob))
        say("deserialized", lambda: _values(inst, ["y", "u"]))
        say("blob", lambda: said_blob[1])
        say("negative step", lambda: inst.do_step(t, -1.0))
        say("terminate", inst.terminate)

    binary, direct = _both(fmus["example_integrator"], script, monkeypatch)
    assert direct == binary
    assert ("negative step", "failed", "fmi2DoStep", "discard") in direct
    assert any(e[0] == "log" and b"communication step must be finite" in e[3] for e in direct)


@pytest.mark.parametrize("key", ["example_switch", "example_relay"])
def test_booleans_and_indicators_agree_with_the_binary(fmus, monkeypatch, key):
    def script(inst, say):
        _start(inst, say)
        ins = [v for v in inst.info.variables.values() if v.causality == "input"]
        t = 0.0
        for i in range(6):
            for v in ins:
                value = (i % 2 == 0) if v.call_type == "Boolean" else 0.7 * (i - 2)
                say("set " + v.name, lambda v=v, value=value: inst.set({v.name: value}))
            say("step", lambda t=t: inst.do_step(t, 0.25))
            t += 0.25
            say("get", lambda: _values(inst, [v.name for v in ins] + _outputs(inst)))

    binary, direct = _both(fmus[key], script, monkeypatch)
    assert direct == binary
    assert any(type(v[0]).__name__ == "bool" for e in direct if e[0] == "get" for v in e[1])


def test_a_failing_model_and_an_out_of_range_input_fail_alike(fmus, monkeypatch):
    def script(inst, say):
        _start(inst, say, {"fail_time": 0.6})
        for n in range(4):
            if not say("step", lambda n=n: inst.do_step(0.25 * n, 0.25)):
                break
            say("get", lambda: _values(inst, ["y"]))
        say("after the failure", lambda: inst.do_step(1.0, 0.25))

    binary, direct = _both(fmus["example_faulty"], script, monkeypatch)
    assert direct == binary
    assert ("step", "failed", "fmi2DoStep", "discard") in direct  # the skin logs an error, returns false
    assert any(e[0] == "log" and b"deliberate failure" in e[3] for e in direct)


def test_a_list_bound_once_fails_at_its_call_as_the_binary_does(fmus, monkeypatch):
    """The skin binds a direct batch's list of value references once (``bound_get``/``bound_set``): a
    Real get of a Boolean variable still fails at each call, not at the bind, with the binary's log and
    NaN, and the step after it fails; an outputs-only list and an inputs-only one give the binary's."""

    def script(inst, say):
        _start(inst, say)
        variables = inst.info.variables.values()
        boolean = next(v for v in variables if v.call_type == "Boolean")
        outputs = [v for v in variables if v.causality == "output" and v.call_type == "Real"]
        inputs = [v for v in variables if v.causality == "input" and v.call_type == "Real"]
        get = inst.batch("get", "Real", [v.value_reference for v in outputs])
        put = inst.batch("set", "Real", [v.value_reference for v in inputs])
        if isinstance(inst, DirectInstance):  # bound, not the call that passes the list each time
            assert get.fn is not FUNCTIONS["fmi2GetReal"] and put.fn is not FUNCTIONS["fmi2SetReal"]
        for i in range(3):
            put.values[:] = [0.4 * (i - 1)] * len(inputs)
            say("set", lambda: put(0.0))
            say("step", lambda i=i: inst.do_step(0.25 * i, 0.25))
            say("get", lambda: (get(0.0), list(get.values))[1])
        wrong = inst.batch("get", "Real", [boolean.value_reference])
        say("wrong type", lambda: (wrong(0.75), [repr(v) for v in wrong.values])[1])
        say("step after it", lambda: inst.do_step(0.75, 0.25))

    binary, direct = _both(fmus["example_relay"], script, monkeypatch)
    assert direct == binary
    assert ("wrong type", ["nan"]) in direct and ("step after it", "failed", "fmi2DoStep", "discard") in direct


@pytest.mark.parametrize("name", ["engine", "clutch_transmission", "steering", "body", "leader_driver", "follower"])
def test_the_paper_fmus_agree_with_the_binary_values_states_and_a_refused_input(monkeypatch, name):
    def script(inst, say):
        _start(inst, say)
        names = _outputs(inst)
        for n in range(3):
            say("step", lambda n=n: inst.do_step(0.02 * n, 0.02))
            say("get", lambda: _values(inst, names))
        s = inst.get_state()
        say("step", lambda: inst.do_step(0.06, 0.02))
        inst.set_state(s)
        say("restored", lambda: _values(inst, names))
        for v in inst.info.inputs:
            if v.call_type == "Real" and v.min is not None:
                say("too low", lambda v=v: inst.set({v.name: v.min - 1.0}))
                say("refused", lambda: inst.do_step(0.06, 0.02))
                break

    binary, direct = _both(ROOT / "fmus" / f"{name}.fmu", script, monkeypatch)
    assert direct == binary
    if any(e[0] == "too low" for e in direct):
        assert ("refused", "failed", "fmi2DoStep", "discard") in direct


_THIRD_PARTY = """
    from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

    class {name}(Fmi2Slave):
        '''Behaviours the project's skin never shows: integers for a Real, a step that returns false to end
        the run, a message with a percent sign, a String, an exception out of a step.'''

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0
            self.flag = False
            self.label = "start"
            self.n = 0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output, getter=lambda: int(self.y)))
            self.register_variable(Integer("n", causality=Fmi2Causality.output))
            self.register_variable(Boolean("flag", causality=Fmi2Causality.output))
            self.register_variable(
                String("label", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )

        def do_step(self, t, h):
            self.n += 1
            self.y = 3 * self.n
            self.flag = not self.flag
            self.log(f"step {{self.n}}: 100% of {{self.label}}")
            if self.u > 9.0:
                raise RuntimeError("u is too large")
            return self.n < {end}
"""


def _third_party(tmp_path: Path, name: str, end: int) -> Path:
    from pythonfmu.builder import FmuBuilder

    script = tmp_path / f"traverse_test_{name.lower()}.py"  # pythonfmu imports it by this name: unique
    script.write_text(textwrap.dedent(_THIRD_PARTY.format(name=name, end=end)))
    return Path(FmuBuilder.build_FMU(script, dest=tmp_path))


def test_a_foreign_pythonfmu_slave_ends_the_run_alike(tmp_path, monkeypatch):
    path = _third_party(tmp_path, "ForeignEnder", end=3)

    def script(inst, say):
        _start(inst, say)
        say("label", lambda: inst.set({"label": "the run"}))
        for n in range(4):
            say("step", lambda n=n: inst.do_step(0.5 * n, 0.5))
            say("ended", lambda: inst.ended_at)
            say("get", lambda: _values(inst, ["y", "n", "flag", "label"]))

    binary, direct = _both(path, script, monkeypatch)
    logs = [e for e in direct if e[0] == "log"]
    # FMPy's logger proxy reads the binary's messages as printf formats ("100% o" loses its "% o"): the one
    # difference, on purpose; direct messages arrive as the slave wrote them
    assert logs[0][3] == b"step 1: 100% of the run"
    assert [e for e in direct if e[0] != "log"] == [e for e in binary if e[0] != "log"]
    assert [e[:3] for e in logs] == [e[:3] for e in binary if e[0] == "log"]
    assert ("ended", 1.0) in direct  # the third step returned false: the run ends where it started
    assert ("get", [(9.0, "float"), (3, "int"), (True, "bool"), ("the run", "str")]) in direct


def test_an_exception_out_of_a_foreign_slave_is_fatal_alike(tmp_path, monkeypatch):
    path = _third_party(tmp_path, "ForeignRaiser", end=100)

    def script(inst, say):
        _start(inst, say)
        say("set", lambda: inst.set({"u": 10.0}))
        if not say("step", lambda: inst.do_step(0.0, 0.5)):
            inst._fatal = True

    binary, direct = _both(path, script, monkeypatch)
    assert ("step", "failed", "fmi2DoStep", "fatal") in direct
    assert [e for e in direct if e[0] != "log"] == [e for e in binary if e[0] != "log"]
    fatal = [e for e in direct if e[0] == "log" and e[1] == 4]
    # the binary of pythonfmu 0.7 loses the exception on Python 3.11 ("unknown error"); direct names it
    first_lines = [e[3].split(b"\n")[0] for e in binary if e[0] == "log" and e[1] == 4]
    assert [e[3].split(b"\n")[0] for e in fatal] == first_lines
    assert fatal[0][3].endswith(b"\nRuntimeError('u is too large')")


def test_after_a_fatal_exception_a_direct_instance_refuses_every_call(tmp_path, monkeypatch):
    monkeypatch.setenv(ENVIRONMENT, "direct")
    path = _third_party(tmp_path, "ForeignDead", end=100)
    info = read_fmu(path, strict=False)
    ex = Extractions()
    inst = make_instance(info, "D", ex.directory(info))
    try:
        inst.instantiate()
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        inst.set({"u": 10.0})
        with pytest.raises(FmuCallError, match="fatal"):
            inst.do_step(0.0, 0.5)
        with pytest.raises(FmuCallError, match="fatal") as err:
            inst.get(["y"])
        assert "refused: the slave failed in [doStep] PyObject_CallMethod before" in err.value.message
    finally:
        inst.free()
        ex.close()


@pytest.mark.slow
def test_the_paper_scenario_gives_the_same_bytes_either_way(tmp_path, monkeypatch):
    from orchestrator.api import run_scenario

    csv = {}
    for mode in ("binary", "direct"):
        monkeypatch.setenv(ENVIRONMENT, mode)
        run_scenario(ROOT / "scenarios" / "leader_follower.toml", out=tmp_path / mode, stop=20.0)
        csv[mode] = (tmp_path / mode / "results.csv").read_bytes()
    assert csv["direct"] == csv["binary"]
    assert csv["direct"].count(b"\n") == 20 / 0.02 + 2  # the header and t = 0 .. 20 s


def test_the_mode_is_checked_and_only_pythonfmu_fmus_go_direct(fmus, c_fmu, monkeypatch):
    monkeypatch.setenv(ENVIRONMENT, "fast")
    with pytest.raises(Exception, match=r"TRAVERSE_PYTHON_FMUS='fast': expected one of direct, binary"):
        python_fmus_mode()
    monkeypatch.delenv(ENVIRONMENT)
    assert python_fmus_mode() == "direct"
    ex = Extractions()
    try:
        for path, direct in ((fmus["example_gain"], True), (c_fmu, False)):
            info = read_fmu(path, strict=False)
            assert is_pythonfmu(info, ex.directory(info)) == direct
            assert isinstance(make_instance(info, "I", ex.directory(info)), DirectInstance) == direct
    finally:
        ex.close()


def test_the_command_line_chooses_the_path_and_the_run_record_says_which(tmp_path, monkeypatch):
    import json
    import os

    from orchestrator.cli import main

    monkeypatch.delenv(ENVIRONMENT, raising=False)
    scenario = str(ROOT / "scenarios" / "leader_follower.toml")
    called = {}
    for option in ([], ["--python-fmus", "binary"], ["--python-fmus", "direct"]):
        out = tmp_path / (option[-1] if option else "default")
        assert main([*option, "run", scenario, "--out", str(out), "--stop", "0.4", "--no-plots", "-q"]) == 0
        record = json.loads((out / "results.csv.status.json").read_text())["run"]
        called[out.name] = {c["called"] for c in record["components"].values()}
        assert ENVIRONMENT not in os.environ  # the option is the command's, not the process's
    assert called == {"default": {"direct"}, "binary": {"binary"}, "direct": {"direct"}}
    assert (tmp_path / "binary" / "results.csv").read_bytes() == (tmp_path / "direct" / "results.csv").read_bytes()
    monkeypatch.setenv(ENVIRONMENT, "cpp")
    assert main(["run", scenario, "--out", str(tmp_path / "bad"), "--stop", "0.4", "--no-plots", "-q"]) == 2


@pytest.mark.parametrize("logging_on", [True, False])
def test_an_error_of_our_fmus_reaches_the_host_once(monkeypatch, caplog, logging_on):
    """Our skins log an error to the FMU logger and, for the hosts that pass nothing on with logging off, to
    a Python logger as well. In process with logging on the host forwards the first: the second keeps quiet,
    or every error would be said twice."""
    monkeypatch.setenv(ENVIRONMENT, "direct")
    info = read_fmu(ROOT / "fmus" / "engine.fmu", strict=False)
    ex = Extractions()
    inst = make_instance(info, "E", ex.directory(info))
    try:
        inst.instantiate(logging_on=logging_on)
        inst.setup_experiment(0.0)
        inst.enter_initialization_mode()
        inst.exit_initialization_mode()
        inst.set({"throttle": 2.0})
        with caplog.at_level(logging.DEBUG, logger="traverse"):
            try:
                inst.do_step(0.0, 0.02)
            except FmuCallError:
                pass  # with logging on: the error; off, the discard reads as a request to end the run
        said = [r.name for r in caplog.records if "'throttle' = 2.0 is above its declared max 1.0" in r.getMessage()]
        assert said == (["traverse.instance.E"] if logging_on else ["traverse.fmu.TraverseEngine.E"])
    finally:
        inst.free()
        ex.close()


def _unpacked(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def test_an_fmu_called_directly_is_unpacked_without_binaries_and_one_called_through_them_with_its_own(
    fmus, tmp_path, monkeypatch
):
    import zipfile

    from orchestrator.fmi.description import current_platform

    path = fmus["example_gain"]
    with zipfile.ZipFile(path) as zf:
        archived = set(zf.namelist())
    own = f"binaries/{current_platform()}/"
    assert any(n.startswith(own) for n in archived)
    for mode, kind in (("direct", DirectInstance), ("binary", Instance)):
        monkeypatch.setenv(ENVIRONMENT, mode)
        info = read_fmu(path, strict=False)
        ex = Extractions()
        try:
            folder = ex.for_instance(info)
            files = _unpacked(folder)
            assert type(make_instance(info, "I", folder)) is kind
            assert {n for n in archived if not n.startswith("binaries/")} <= files
            assert {n for n in files if n.startswith("binaries/")} == (
                set() if mode == "direct" else {n for n in archived if n.startswith(own)}
            )
            # asked for later, the binaries join the folder the instances already use
            assert ex.directory(info) == folder
            assert {n for n in _unpacked(folder) if n.startswith("binaries/")} == {
                n for n in archived if n.startswith(own)
            }
            inst = Instance(info, "B", folder)
            inst.instantiate()
            inst.free()
        finally:
            ex.close()
        assert not folder.exists()

    # made by pythonfmu by its name, but without the slave module its binary would load: through the binary
    monkeypatch.setenv(ENVIRONMENT, "direct")
    odd = tmp_path / "odd.fmu"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(odd, "w") as dst:
        for item in src.infolist():
            if item.filename != "resources/slavemodule.txt":
                dst.writestr(item, src.read(item.filename))
    info = read_fmu(odd, strict=False)
    ex = Extractions()
    try:
        folder = ex.for_instance(info)
        assert any(n.startswith(own) for n in _unpacked(folder))
        assert type(make_instance(info, "I", folder)) is Instance
    finally:
        ex.close()
