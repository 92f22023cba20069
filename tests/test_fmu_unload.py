"""pythonfmu 0.7.0's binary frees its interpreter state twice at exit; our FMUs release it while it is alive
(components/fmu/unload_guard.py).

The bug was found as a libcosim run of our exported SSP that aborted at exit ("corrupted double-linked
list") in about 1 of 20 runs, after its results were complete. It is a use after free, so whether a host
crashes depends on its heap; valgrind sees it on every run. So the end-to-end test runs two small hosts
under valgrind, each loading one FMU through its binary with FMPy, stepping it and exiting normally:

* an FMU made by pythonfmu's own builder from a plain ``Fmi2Slave`` (the control: valgrind reports the
  invalid read in the binary's ``finalizePythonInterpreter``, so the check can see the bug), and
* our engine FMU: no invalid access in its binary at all.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import pytest

from components.fmu.unload_guard import binary_path, host_started_python, release_interpreter_state

HOST = textwrap.dedent(
    """
    import sys, tempfile
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    unzipped = extract(sys.argv[1], tempfile.mkdtemp())
    md = read_model_description(unzipped)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="host")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 0.01)  # FMPy raises on a status other than fmi2OK
    slave.terminate()
    slave.freeInstance()
    print("host done")
    """
)

PLAIN_SLAVE = textwrap.dedent(
    '''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class PlainGain(Fmi2Slave):
        """pythonfmu's own kind of FMU: no Traverse skin, so no unload guard."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = 2.0 * self.u
            return True
    '''
)


def test_the_guard_finds_the_binary_the_host_loaded(project_fmu_dir, tmp_path):
    """Loaded through its binary (FMPy here), an FMU's guard finds that binary and its release function:
    a wrong path would leave the guard silently doing nothing."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    unzipped = extract(str(project_fmu_dir / "engine.fmu"), str(tmp_path / "engine"))
    md = read_model_description(unzipped)
    resources = str(Path(unzipped) / "resources")
    name = md.coSimulation.modelIdentifier
    assert binary_path(resources, name) == Path(unzipped) / "binaries" / "linux64" / f"{name}.so"
    assert host_started_python()  # pytest is a Python process
    assert not release_interpreter_state(resources, name)  # not loaded yet: nothing to release
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=name, instanceName="guarded")
    slave.instantiate()
    try:
        assert release_interpreter_state(resources, name)  # loaded: found, released (again: harmless)
        assert not release_interpreter_state(str(tmp_path / "elsewhere" / "resources"), name)
        assert not release_interpreter_state(None, name)
    finally:
        slave.freeInstance()


def _valgrind(fmu: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        ["valgrind", f"--log-file={log}", "--num-callers=20", sys.executable, "-c", HOST, str(fmu)],
        env={**os.environ, "PYTHONMALLOC": "malloc"},  # every Python allocation through malloc, watched
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _errors_in_binary(log_text: str, binary: str) -> list[str]:
    """valgrind's invalid reads/writes/frees whose stack passes through ``binary`` (a file name)."""
    blocks = re.split(r"\n==\d+== \n", log_text)
    return [b for b in blocks if re.search(r"Invalid (read|write|free)", b) and binary in b]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind (.ci/run installs it)")
def test_our_fmu_leaves_the_host_heap_intact_at_exit_where_pythonfmus_own_does_not(project_fmu_dir, tmp_path):
    script = tmp_path / "plain_gain.py"
    script.write_text(PLAIN_SLAVE)
    subprocess.run(
        [sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    hosts = {
        "PlainGain.so": (tmp_path / "PlainGain.fmu", tmp_path / "plain.log"),
        "TraverseEngine.so": (project_fmu_dir / "engine.fmu", tmp_path / "ours.log"),
    }
    procs = {binary: _valgrind(fmu, log) for binary, (fmu, log) in hosts.items()}  # both at once: two cores
    for proc in procs.values():
        out, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0 and "host done" in out, out
    plain = _errors_in_binary(hosts["PlainGain.so"][1].read_text(), "PlainGain.so")
    assert plain and any("finalizePythonInterpreter" in b for b in plain), "the control no longer shows the bug"
    ours = _errors_in_binary(hosts["TraverseEngine.so"][1].read_text(), "TraverseEngine.so")
    assert ours == [], "\n\n".join(ours)


C_HOST = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

typedef void *fmi2Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s %d] ", name, status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

int main(int argc, char **argv) { /* binary, guid, resource URI */
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    fmi2Component (*instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *,
                                 int, int) = dlsym(lib, "fmi2Instantiate");
    int (*setup)(fmi2Component, int, double, double, int, double) = dlsym(lib, "fmi2SetupExperiment");
    int (*enter)(fmi2Component) = dlsym(lib, "fmi2EnterInitializationMode");
    int (*leave)(fmi2Component) = dlsym(lib, "fmi2ExitInitializationMode");
    int (*step)(fmi2Component, double, double, int) = dlsym(lib, "fmi2DoStep");
    int (*terminate)(fmi2Component) = dlsym(lib, "fmi2Terminate");
    void (*release)(fmi2Component) = dlsym(lib, "fmi2FreeInstance");
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", 1, argv[2], argv[3], &callbacks, 0, 1);
    if (!c) return 3;
    int status = setup(c, 0, 0.0, 0.0, 0, 0.0) | enter(c) | leave(c) | step(c, 0.0, 0.01, 1) | terminate(c);
    release(c);
    printf("c host done %d\n", status);
    fflush(stdout);
    /* _exit: where pythonfmu started the interpreter the bug is still armed at exit (the guard stays off) */
    _exit(0);
}
"""


@pytest.mark.slow
def test_a_host_without_python_runs_our_fmu_and_the_guard_stays_off(project_fmu_dir, tmp_path):
    """A C host (no interpreter of its own: pythonfmu's binary starts one) instantiates and steps our engine.
    The guard must stay off there: releasing pythonfmu's state would finalize the interpreter while the
    FMU's constructor runs in it (a hang or a crash, not a clean step)."""
    from fmpy import extract, read_model_description

    cc = shutil.which("gcc") or shutil.which("cc")
    libpython = Path(sysconfig.get_config_var("LIBDIR") or "") / (sysconfig.get_config_var("LDLIBRARY") or "")
    if cc is None or not sysconfig.get_config_var("Py_ENABLE_SHARED") or not libpython.is_file():
        pytest.skip("needs a C compiler and a shared libpython")
    source = tmp_path / "host.c"
    source.write_text(C_HOST)
    host = tmp_path / "host"
    subprocess.run([cc, "-O1", "-o", str(host), str(source), "-ldl"], check=True, capture_output=True)
    unzipped = Path(extract(str(project_fmu_dir / "engine.fmu"), str(tmp_path / "engine")))
    md = read_model_description(str(unzipped))
    binary = binary_path(str(unzipped / "resources"), md.coSimulation.modelIdentifier)
    # pythonfmu's binary does not link libpython: a host without Python preloads it (pythonfmu's own advice)
    env = {
        **os.environ,
        "LD_PRELOAD": str(libpython),
        "PYTHONPATH": os.pathsep.join(p for p in sys.path if p),
    }
    done = subprocess.run(
        [str(host), str(binary), md.guid, (unzipped / "resources").as_uri()],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,  # about 1.5 s; a guard that fired here hangs the host
    )
    assert done.returncode == 0 and "c host done 0" in done.stdout, done.stdout + done.stderr
