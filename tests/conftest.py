"""Shared fixtures: the parameter set, and the example FMUs built once per test session."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

for _threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):  # as the console script (orchestrator/entry.py)
    os.environ.setdefault(_threads, "1")
# the trims' disk cache (components/trim_cache.py) of this session only, for every process it starts
_TRIM_CACHE = tempfile.mkdtemp(prefix="traverse-test-trims-")
os.environ["TRAVERSE_CACHE_DIR"] = _TRIM_CACHE
atexit.register(shutil.rmtree, _TRIM_CACHE, True)

import pytest  # noqa: E402

from components.examples import build_examples  # noqa: E402
from components.fmu.build import build_all  # noqa: E402
from components.parameters import load_parameters  # noqa: E402


@pytest.fixture(scope="session")
def example_fmus(tmp_path_factory):
    """Every example FMU of components/examples.py, key -> path, built once into a temporary folder."""
    return build_examples(tmp_path_factory.mktemp("example_fmus"))


@pytest.fixture()
def params():
    """A fresh copy of the project's parameter set (components/parameters.toml)."""
    return load_parameters()


@pytest.fixture(scope="session")
def project_fmu_dir(tmp_path_factory):
    """Every project FMU (the paper's six and the alternatives), built once into a temporary folder."""
    d = tmp_path_factory.mktemp("project_fmus")
    build_all(d)
    return d


@pytest.fixture(scope="session")
def c_fmu(tmp_path_factory):
    """The C FMU of tests/c_fmu.py (an FMU not made with pythonfmu, with faults on demand), built once."""
    from c_fmu import build_c_fmu

    fmu = build_c_fmu(tmp_path_factory.mktemp("c_fmu"))
    if fmu is None:
        pytest.skip("needs a C compiler on linux64")
    return fmu


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """``traverse run scenarios/leader_follower.toml`` (the paper's 60 s) once per session: its directory."""
    from pathlib import Path

    from orchestrator.cli import main

    out = tmp_path_factory.mktemp("paper_run")
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "leader_follower.toml"
    assert main(["run", str(scenario), "--out", str(out), "-q"]) == 0
    return out
