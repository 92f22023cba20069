"""Keeps pythonfmu 0.7.0's binary from corrupting its host's heap when the host process exits.

The bug (pythonfmu 0.7.0, still in its sources): the binary keeps its interpreter state in a
namespace-scope ``std::shared_ptr<PyState> pyState``, created by the first fmi2Instantiate, and it also has
an ``__attribute__((destructor))`` function that sets ``pyState = nullptr`` when the library is unloaded.
At exit (or dlclose) the C++ runtime destroys the static shared_ptr first (freeing the PyState and its
control block), and only then the loader runs the destructor function, which assigns to the destroyed
shared_ptr: it decrements a reference count in freed memory and, when that reads as one, frees the block
a second time. Measured: libcosim running our exported SSP aborted at exit ("corrupted double-linked
list", detected in libgfortran's exit handler) in about 1 of 20 runs on a loaded two-core machine, after
its results were complete; valgrind shows the invalid read in ``finalizePythonInterpreter`` on every run.
Any host that loads the binary and exits normally (FMPy, libcosim, ecos from Python) is exposed.

The guard: after each instantiation, while the host's interpreter runs our constructor, call the binary's
own exported ``finalizePythonInterpreter``, which releases ``pyState`` while it is alive. When the library
is unloaded later both destructors find an empty pointer and do nothing. The next fmi2Instantiate makes a
new PyState as the first one did.

Only where that is safe: the host process started the interpreter itself (``sys.orig_argv`` is not empty;
pythonfmu's own ``Py_Initialize()`` passes no command line). Then PyState's thread found Python running,
returned at once and will never finalize it, so releasing PyState only joins a finished thread. Where
pythonfmu started the interpreter (a C or C++ host without Python), releasing PyState would finalize the
interpreter under our feet: the guard does nothing there, and such a host keeps pythonfmu's behaviour.
Nothing happens either where the binary is not loaded (Traverse's own runs call the skin directly, and
the FMU build instantiates the class in plain Python): ``RTLD_NOLOAD`` finds no library.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

# the binary of an FMU for this platform, relative to the FMU's root folder (pythonfmu's layout)
_BINARY = {"linux": ("linux64", ".so")}


def binary_path(resources: str | None, model_identifier: str) -> Path | None:
    """Where this FMU's binary for this platform is (None: no resources folder, or another platform)."""
    layout = _BINARY.get(sys.platform)
    if resources is None or layout is None:
        return None
    folder, suffix = layout
    return Path(resources).parent / "binaries" / folder / f"{model_identifier}{suffix}"


def host_started_python() -> bool:
    """True if the interpreter was started by the host process, not by pythonfmu's binary."""
    return bool(getattr(sys, "orig_argv", ()))


def release_interpreter_state(resources: str | None, model_identifier: str) -> bool:
    """Release the binary's PyState now (see the module docstring); True if it was released."""
    path = binary_path(resources, model_identifier)
    if path is None or not host_started_python():
        return False
    try:  # RTLD_NOLOAD: only a library the host has loaded already (it counts one more reference)
        library = ctypes.CDLL(str(path), mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
    except OSError:  # not loaded: nothing of pythonfmu's native code runs in this process
        return False
    try:
        release = getattr(library, "finalizePythonInterpreter", None)
        if release is None:  # another pythonfmu binary, without this state
            return False
        release.restype = None
        release.argtypes = []
        release()
        return True
    finally:  # give the reference back, so that the host's own dlclose still unloads the library
        _dlclose(library._handle)


def _dlclose(handle: int) -> None:
    libc = ctypes.CDLL(None)
    libc.dlclose.argtypes = [ctypes.c_void_p]
    libc.dlclose(handle)
