"""The trims' disk cache (components/trim_cache.py): a hit is the solve's result to the bit and needs no
scipy.optimize; anything wrong with an entry or the folder only costs the solve."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from components import tractor
from components.parameters import load_parameters
from components.trim_cache import ENV, TrimCache, default_folder

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    c = TrimCache(tmp_path / "trims")
    monkeypatch.setattr(tractor, "TRIMS", c)
    return c


def _trim(gear: int = 9, throttle: float = 0.8, **changed) -> np.ndarray:
    params = load_parameters()
    params.update(changed)
    return tractor.trim(params, gear=gear, throttle=throttle, x0=3.0, heading=0.25)


def _solved() -> np.ndarray:
    """The trim without any cache."""
    c = TrimCache(None)
    old, tractor.TRIMS = tractor.TRIMS, c
    try:
        return _trim()
    finally:
        tractor.TRIMS = old


def test_a_hit_is_the_solve_to_the_bit(cache):
    fresh = _solved()
    first = _trim()
    assert (cache.hits, cache.misses) == (0, 1)
    second = _trim()
    assert (cache.hits, cache.misses) == (1, 1)
    assert first.tobytes() == fresh.tobytes() == second.tobytes()
    # and it is a steady state: v_x and the driver speeds do not change (the solve's own check, again)
    assert second[5] > 0 and second[10] == second[11]
    assert len(list(cache.folder.glob("trim-*.json"))) == 1


def test_another_gear_throttle_or_parameter_is_another_entry(cache):
    a = _trim()
    b = _trim(throttle=0.7)
    c = _trim(gear=8)
    assert cache.misses == 3 and len(list(cache.folder.glob("trim-*.json"))) == 3
    assert len({a.tobytes(), b.tobytes(), c.tobytes()}) == 3


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    damage=st.one_of(
        st.binary(max_size=200),
        st.just(b""),
        st.just(b'{"format": 1, "root": ["nan", "1.0"], "residual": ["0.0", "0.0"]}'),
        st.just(b'{"root": [1, 2, 3]}'),
        st.just(b'{"format": 1, "root": ["1.0"], "residual": ["0.0"]}'),  # one unknown short
        st.just(b'{"format": 1, "root": "12", "residual": ["0.0", "0.0"]}'),
        st.just(b"[]"),
    )
)
@example(damage=b'{"format": 1, "root": ["1.0"], "residual": ["0.0"]}')
@example(damage=b"")
def test_a_damaged_entry_is_solved_again_and_rewritten(cache, damage):
    fresh = _solved()
    _trim()
    (entry,) = cache.folder.glob("trim-*.json")
    entry.write_bytes(damage)
    assert _trim().tobytes() == fresh.tobytes()
    assert json.loads(entry.read_text())["format"] == 1  # rewritten whole
    assert _trim().tobytes() == fresh.tobytes()


def test_an_edited_root_does_not_reproduce_its_residual(cache):
    fresh = _solved()
    _trim()
    (entry,) = cache.folder.glob("trim-*.json")
    doc = json.loads(entry.read_text())
    doc["root"][0] = repr(float(doc["root"][0]) * (1 + 1e-12))  # a root one would not notice by eye
    entry.write_text(json.dumps(doc))
    hits = cache.hits
    assert _trim().tobytes() == fresh.tobytes()
    assert cache.hits == hits  # a miss: solved again


def test_a_folder_that_cannot_be_written_only_costs_the_solve(tmp_path, monkeypatch):
    blocker = tmp_path / "a file"
    blocker.write_text("not a folder")
    c = TrimCache(blocker / "trims")
    monkeypatch.setattr(tractor, "TRIMS", c)
    assert _trim().tobytes() == _solved().tobytes()
    assert _trim().tobytes() == _solved().tobytes()
    assert (c.hits, c.misses) == (0, 2)


def test_the_folder_comes_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV, str(tmp_path))
    assert default_folder() == tmp_path
    monkeypatch.setenv(ENV, "")
    assert default_folder() is None  # off
    monkeypatch.delenv(ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_folder() == tmp_path / "xdg" / "traverse"
    monkeypatch.delenv("XDG_CACHE_HOME")

    def no_home() -> Path:
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    assert default_folder() is None  # off, not an error


def _trim_in(folder: str) -> bytes:
    tractor.TRIMS = TrimCache(Path(folder))
    return _trim().tobytes()


def test_workers_trimming_at_once_share_one_valid_entry(tmp_path):
    with ProcessPoolExecutor(4) as pool:
        results = list(pool.map(_trim_in, [str(tmp_path)] * 8))
    assert len(set(results)) == 1 and results[0] == _solved().tobytes()
    (entry,) = tmp_path.glob("trim-*.json")  # no temporary file left behind
    assert json.loads(entry.read_text())["format"] == 1


def test_a_cached_trim_does_not_import_scipy_optimize(tmp_path):
    code = (
        "import sys\n"
        "from components.parameters import load_parameters\n"
        "from components.tractor import trim\n"
        "trim(load_parameters(), gear=9, throttle=0.8)\n"
        "print('scipy.optimize' in sys.modules)\n"
    )
    env = {**os.environ, ENV: str(tmp_path)}

    def imported() -> str:
        return subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True
        ).stdout.strip()

    assert imported() == "True"  # the first run solves
    assert imported() == "False"  # the second finds the root
