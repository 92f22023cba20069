"""Parameter sweeps: many co-simulations of one scenario, each case a Dask task in a worker process.

A sweep file (TOML, format in the header of ``scenarios/sweeps/payload_stability.toml``) names a base
scenario, the axes (dotted override keys of the scenario document, see
``orchestrator.scenario.apply_document_overrides``) and how to sample them (an explicit list, a grid, seeded
random or Latin hypercube samples over ranges), and the metrics computed from each case's outputs.

    sweep = load_sweep("scenarios/sweeps/payload_stability.toml")
    table = run_sweep(sweep, out="results/payload_stability", workers=2)   # a pandas DataFrame

Each case runs in a worker *process* (dask.distributed): pythonfmu FMUs execute in the host interpreter,
so threads would share its lock, its ``sys.modules`` and the FMUs' module cache. A case that fails (an FMU
error, a non-finite value, an invalid override) becomes a row with its reason; a worker process that dies
is replaced by its nanny and the scheduler reruns its case (up to ``distributed.scheduler.allowed-failures``
times). Rows are appended to ``results.csv`` as cases finish; a case's id hashes its overrides and its
scenario file, so a rerun of the same sweep runs only the cases that have no row yet.
"""
from __future__ import annotations

import csv
import dataclasses
import fnmatch
import hashlib
import inspect
import io
import itertools
import json
import logging
import math
import os
import socket
import sys
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import ParameterError, ScenarioError, SimulationError, TraverseError

_LOG = logging.getLogger("traverse.sweep")

METHODS = ("grid", "list", "random", "lhs")
METRIC_KINDS = ("max_abs", "max", "min", "mean", "rms", "final", "integral", "below")
STATUS_OK, STATUS_FAILED, STATUS_INVALID = "ok", "failed", "invalid"
STATUS_ERROR, STATUS_LOST = "error", "lost"
# A failed or invalid case fails again when rerun with the same FMUs, so a rerun skips it; an error (an
# exception that is no simulation failure: a bug, a missing file on the worker) or a lost case (its task
# never returned: its worker died more often than the scheduler allows, the cluster went away) runs again.
DONE_STATUSES = (STATUS_OK, STATUS_FAILED, STATUS_INVALID)
SCENARIO_KEY = "scenario"  # the axis/case key that selects another scenario file (e.g. a larger convoy)
RESULTS_NAME = "results.csv"
META_NAME = "sweep.json"
TIMESERIES_DIR = "timeseries"
RESERVED_COLUMNS = ("case_id", "case", "status", "error", "wall_time", "sim_wall_time", "worker", "scenario_file",
                    "scenario_hash", "fmu_hashes", "overrides", "finished")
_SWEEP_KEYS = ("name", "scenario", "method", "samples", "seed", "retries", "timeout", "timeseries", "overrides")
_AXIS_KEYS = ("name", "key", "values", "range", "num", "log", "integer")
_METRIC_KEYS = ("name", "kind", "variable", "after", "before", "threshold", "scale")
_TOP_KEYS = ("sweep", "axes", "cases", "metrics")
_DEG = 180.0 / math.pi

# Used when a sweep file has no [[metrics]]: patterns, so they fit any convoy of the vehicle template.
DEFAULT_METRICS = (
    {"name": "drawbar_max_deg", "kind": "max_abs", "variable": "*.body.drawbar_angle", "scale": _DEG},
    {"name": "formation_long_rms", "kind": "rms", "variable": "*.controller.longitudinal_error"},
    {"name": "formation_long_max", "kind": "max_abs", "variable": "*.controller.longitudinal_error"},
    {"name": "formation_lat_rms", "kind": "rms", "variable": "*.controller.lateral_error"},
    {"name": "formation_lat_max", "kind": "max_abs", "variable": "*.controller.lateral_error"},
    {"name": "min_speed", "kind": "min", "variable": "*.body.speed"},
    {"name": "stalled", "kind": "below", "variable": "*.body.speed", "threshold": 0.1},
    {"name": "engine_energy_MJ", "kind": "integral", "variable": "*.engine.power", "scale": 1e-6},
)


class SweepError(TraverseError, ValueError):
    """A sweep file or a sweep's results are invalid (the message names the file and key)."""


class CaseTimeout(SimulationError):
    """A case ran longer than the sweep's ``timeout`` (wall seconds)."""


# ---------------------------------------------------------------------------------------------------------
# the sweep file


@dataclass(frozen=True)
class Axis:
    """One swept quantity: a dotted override key and its values (list/grid) or range (random/lhs)."""

    name: str  # column of the results table
    key: str  # dotted key of the scenario document, or "scenario"
    values: tuple | None = None
    low: float | None = None
    high: float | None = None
    num: int | None = None
    log: bool = False
    integer: bool = False

    def grid_values(self) -> tuple:
        if self.values is not None:
            return self.values
        if self.log:
            pts = np.geomspace(self.low, self.high, self.num)
        else:
            pts = np.linspace(self.low, self.high, self.num)
        return tuple(self._cast(float(p)) for p in pts)

    def from_unit(self, u: float):
        """A value from u in [0, 1): a range maps linearly (or logarithmically), a list by index."""
        if self.values is not None:
            return self.values[min(len(self.values) - 1, int(u * len(self.values)))]
        if self.log:
            v = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            v = self.low + u * (self.high - self.low)
        return self._cast(v)

    def _cast(self, v: float):
        if self.integer:
            return int(round(v))
        return float(f"{v:.12g}")  # 0.30000000000000004 -> 0.3: readable ids and columns, same value to 1e-12


@dataclass(frozen=True)
class Metric:
    """A number per case from the recorded outputs that match ``variable`` (an fnmatch pattern).

    Kinds: ``max_abs``, ``max``, ``min``, ``final``, ``mean`` and ``rms`` (time averages, trapezoidal),
    ``integral`` (trapezoidal, summed over the matched outputs), ``below`` (true when any matched output
    falls below ``threshold``). Only samples with ``after <= t <= before`` count; the result is multiplied
    by ``scale``. With several matched outputs max/min/max_abs/final take the extreme, mean and rms pool
    the outputs.
    """

    name: str
    kind: str
    variable: str
    after: float = -math.inf
    before: float = math.inf
    threshold: float | None = None
    scale: float = 1.0

    def columns(self, outputs: Sequence[str]) -> list[str]:
        return [o for o in outputs if fnmatch.fnmatchcase(o, self.variable)]

    def compute(self, time: np.ndarray, data: Mapping[str, np.ndarray]):
        """The metric over ``data`` (the matched outputs' samples at ``time``)."""
        time = np.asarray(time, dtype=float)
        sel = (time >= self.after - 1e-9) & (time <= self.before + 1e-9)
        if not sel.any():
            raise SimulationError(f"metric {self.name!r}: no samples with {self.after} <= t <= {self.before} s")
        t = time[sel]
        xs = [np.asarray(data[c], dtype=float)[sel] for c in data]
        if not xs:
            raise SimulationError(f"metric {self.name!r}: no output matches {self.variable!r}")
        k = self.kind
        if k == "below":
            return bool(any((x < self.threshold).any() for x in xs))
        if k == "max_abs":
            v = max(float(np.max(np.abs(x))) for x in xs)
        elif k == "max":
            v = max(float(np.max(x)) for x in xs)
        elif k == "min":
            v = min(float(np.min(x)) for x in xs)
        elif k == "final":
            v = max((float(x[-1]) for x in xs), key=abs)
        elif k == "integral":
            v = sum(_trapezoid(x, t) for x in xs)
        else:  # mean, rms: time averages (a single sample is its own average)
            span = t[-1] - t[0]
            if k == "mean":
                v = float(np.mean([_trapezoid(x, t) / span if span > 0 else x[0] for x in xs]))
            else:
                v = math.sqrt(float(np.mean([_trapezoid(x * x, t) / span if span > 0 else x[0] ** 2 for x in xs])))
        return v * self.scale


def _trapezoid(x: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


@dataclass(frozen=True)
class Case:
    """One run of the sweep: its parameters (table columns) and the overrides that make it."""

    index: int
    case_id: str
    scenario: Path
    scenario_hash: str
    params: Mapping[str, Any]  # column -> value, as swept
    overrides: Mapping[str, Any]  # dotted key -> value: the sweep's fixed overrides, then the case's


@dataclass(frozen=True)
class Sweep:
    path: Path
    name: str
    scenario: Path  # the base scenario
    method: str
    axes: tuple[Axis, ...]
    explicit: tuple[Mapping[str, Any], ...]  # [[cases]]: dotted key (or "scenario") -> value
    explicit_columns: tuple[str, ...]  # columns of explicit keys that no axis names
    metrics: tuple[Metric, ...]
    overrides: Mapping[str, Any] = field(default_factory=dict)
    samples: int | None = None
    seed: int | None = None
    retries: int = 1
    timeout: float | None = None
    timeseries: tuple[str, ...] | bool = False

    @property
    def param_columns(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes) + self.explicit_columns

    @property
    def columns(self) -> tuple[str, ...]:
        """The results table's columns, in order."""
        return (("case_id", "case") + self.param_columns + ("status", "error") + tuple(m.name for m in self.metrics)
                + ("wall_time", "sim_wall_time", "worker", "scenario_file", "scenario_hash", "fmu_hashes",
                   "overrides", "finished"))

    def _points(self) -> list[dict[str, Any]]:
        """Axis key -> value for every generated case, in order."""
        axes = self.axes
        if not axes:
            return []
        if self.method == "grid":
            return [dict(zip((a.key for a in axes), combo))
                    for combo in itertools.product(*(a.grid_values() for a in axes))]
        if self.method == "list":
            return [dict(zip((a.key for a in axes), combo)) for combo in zip(*(a.values for a in axes))]
        if self.method == "random":
            u = np.random.default_rng(self.seed).random((self.samples, len(axes)))
        else:
            from scipy.stats import qmc

            # scipy >= 1.15 names the seed 'rng'; older versions 'seed'
            kw = "rng" if "rng" in inspect.signature(qmc.LatinHypercube).parameters else "seed"
            u = qmc.LatinHypercube(d=len(axes), **{kw: self.seed}).random(self.samples)
        return [{a.key: a.from_unit(float(row[j])) for j, a in enumerate(axes)} for row in u]

    def cases(self) -> list[Case]:
        """Every case, generated ones first, then the explicit ``[[cases]]``; identical cases once."""
        key_column = {a.key: a.name for a in self.axes}
        out, seen = [], {}
        hashes: dict[Path, str] = {}
        for i, point in enumerate(self._points() + [dict(c) for c in self.explicit]):
            scen = self.scenario
            if SCENARIO_KEY in point:
                scen = (self.path.parent / str(point[SCENARIO_KEY])).resolve()
            if scen not in hashes:
                hashes[scen] = file_hash(scen, f"{self.path}: scenario file")
            overrides = dict(self.overrides)
            overrides.update({k: v for k, v in point.items() if k != SCENARIO_KEY})
            cid = case_id(overrides, hashes[scen])
            if cid in seen:
                _LOG.warning("%s: point %d repeats case %d; it runs once", self.path, i, seen[cid])
                continue
            seen[cid] = len(out)
            params = {key_column.get(k, k): v for k, v in point.items()}
            out.append(Case(index=len(out), case_id=cid, scenario=scen, scenario_hash=hashes[scen],
                            params=params, overrides=overrides))
        return out


def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def case_id(overrides: Mapping[str, Any], scenario_hash: str) -> str:
    """Stable id of a case: its overrides and the bytes of its scenario file (16 hex digits)."""
    return hashlib.sha256(_canonical({"overrides": dict(overrides),
                                      "scenario": scenario_hash}).encode()).hexdigest()[:16]


def file_hash(path: Path, what: str = "file") -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except FileNotFoundError:
        raise SweepError(f"{what}: {path} not found") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _tables(raw, name: str, allowed, problems: list[str], at, *, empty_ok: bool = True):
    """(location, table) of each table of the sweep file's array of tables ``name`` ([[axes]], [[metrics]]),
    with a problem for what is not such an array, not a table, or a key not in ``allowed``."""
    if not isinstance(raw, list) or (not raw and not empty_ok):
        problems.append(f"{at(name)}: expected an array of tables [[{name}]]")
        return
    for i, table in enumerate(raw):
        where = f"{name}[{i}]"
        if not isinstance(table, dict):
            problems.append(f"{at(where)}: expected a table")
            continue
        for key in table:
            if key not in allowed:
                problems.append(f"{at(where + '.' + key)}: unknown key (expected one of {', '.join(allowed)})")
        yield where, table


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; raises SweepError listing every problem with its key."""
    from orchestrator.scenario import _split_dotted

    path = Path(path).resolve()
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise SweepError(f"{path}: sweep file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    problems: list[str] = []
    at = lambda key: f"{path}: {key}"  # noqa: E731

    for key in doc:
        if key not in _TOP_KEYS:
            problems.append(f"{at(key)}: unknown table (expected {', '.join(_TOP_KEYS)})")
    sw = doc.get("sweep")
    if not isinstance(sw, dict):
        raise SweepError(f"{at('sweep')}: missing table [sweep] (needs at least 'scenario')")
    for key in sw:
        if key not in _SWEEP_KEYS:
            problems.append(f"{at('sweep.' + key)}: unknown key (expected one of {', '.join(_SWEEP_KEYS)})")
    scen = sw.get("scenario")
    scenario = path.parent
    if not isinstance(scen, str):
        problems.append(f"{at('sweep.scenario')}: expected the path of the base scenario file, "
                        f"relative to the sweep file")
    else:
        scenario = (path.parent / scen).resolve()
        if not scenario.is_file():
            problems.append(f"{at('sweep.scenario')}: {scenario} not found")
    name = sw.get("name", path.stem)
    if not isinstance(name, str) or not name:
        problems.append(f"{at('sweep.name')}: expected a non-empty string")
    method = sw.get("method", "grid")
    if method not in METHODS:
        problems.append(f"{at('sweep.method')}: expected one of {list(METHODS)}, got {method!r}")
    samples, seed = sw.get("samples"), sw.get("seed")
    if method in ("random", "lhs"):
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            problems.append(f"{at('sweep.samples')}: method {method!r} needs a positive integer number of samples, "
                            f"got {samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            problems.append(f"{at('sweep.seed')}: method {method!r} needs a non-negative integer seed "
                            f"(the cases must be the same on every rerun), got {seed!r}")
    elif samples is not None or seed is not None:
        problems.append(f"{at('sweep.samples')}: samples and seed apply to methods 'random' and 'lhs' only")
    retries = sw.get("retries", 1)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        problems.append(f"{at('sweep.retries')}: expected a non-negative integer, got {retries!r}")
    timeout = sw.get("timeout")
    if timeout is not None and (not _is_number(timeout) or timeout <= 0):
        problems.append(f"{at('sweep.timeout')}: expected a positive number of wall seconds per case, got {timeout!r}")
    ts = sw.get("timeseries", False)
    if not (isinstance(ts, bool) or (isinstance(ts, list) and all(isinstance(s, str) for s in ts))):
        problems.append(f"{at('sweep.timeseries')}: expected true, false or a list of output names/patterns")
    fixed = sw.get("overrides", {})
    if not isinstance(fixed, dict):
        problems.append(f"{at('sweep.overrides')}: expected a table of dotted scenario keys")
        fixed = {}
    if SCENARIO_KEY in fixed:
        problems.append(f"{at('sweep.overrides.scenario')}: the base scenario is sweep.scenario")

    axes: list[Axis] = []
    for where, a in _tables(doc.get("axes", []), "axes", _AXIS_KEYS, problems, at):
        key = a.get("key")
        if not isinstance(key, str) or not key or any(not p for p in _split_dotted(key)):
            problems.append(f"{at(where + '.key')}: expected a dotted key of the scenario document "
                            f"(e.g. \"vehicles.follower.parameters.control.D_LA\") or \"scenario\", got {key!r}")
            continue
        aname = a.get("name", _split_dotted(key)[-1])
        if not isinstance(aname, str) or not aname:
            problems.append(f"{at(where + '.name')}: expected a non-empty string")
            continue
        values, rng, num = a.get("values"), a.get("range"), a.get("num")
        log, integer = a.get("log", False), a.get("integer", False)
        if not isinstance(log, bool) or not isinstance(integer, bool):
            problems.append(f"{at(where)}: 'log' and 'integer' are true or false")
        low = high = None
        if values is not None:
            if rng is not None or num is not None:
                problems.append(f"{at(where)}: give either 'values' or 'range' (+ 'num' for a grid), not both")
            if not isinstance(values, list) or not values:
                problems.append(f"{at(where + '.values')}: expected a non-empty list")
                continue
            values = tuple(values)
        else:
            if not (isinstance(rng, list) and len(rng) == 2 and all(_is_number(v) for v in rng) and rng[0] < rng[1]):
                problems.append(f"{at(where)}: expected 'values = [...]' or 'range = [low, high]' with low < high, "
                                f"got range = {rng!r}")
                continue
            low, high = float(rng[0]), float(rng[1])
            if log and low <= 0:
                problems.append(f"{at(where + '.range')}: a logarithmic range needs low > 0")
            if method == "grid" and (isinstance(num, bool) or not isinstance(num, int) or num < 1):
                problems.append(f"{at(where + '.num')}: a grid over a range needs a positive integer 'num', "
                                f"got {num!r}")
            elif method != "grid" and num is not None:
                problems.append(f"{at(where + '.num')}: 'num' applies to method 'grid' only")
            if method == "list":
                problems.append(f"{at(where)}: method 'list' needs 'values'")
        if key == SCENARIO_KEY and values is None:
            problems.append(f"{at(where)}: the scenario axis lists scenario files in 'values'")
        axes.append(Axis(name=aname, key=key, values=values, low=low, high=high, num=num, log=bool(log),
                         integer=bool(integer)))
    if method == "list" and len({len(a.values or ()) for a in axes}) > 1:
        problems.append(f"{at('axes')}: method 'list' pairs the axes' values: they need the same length, got "
                        + ", ".join(f"{a.name}: {len(a.values or ())}" for a in axes))
    for a, b in itertools.combinations(axes, 2):
        if a.name == b.name or a.key == b.key:
            problems.append(f"{at('axes')}: axes {a.name!r} and {b.name!r} share a name or key")
    by_name = {a.name: a.key for a in axes}

    explicit, extra_cols = [], []
    raw_cases = doc.get("cases", [])
    if not isinstance(raw_cases, list):
        problems.append(f"{at('cases')}: expected an array of tables [[cases]]")
        raw_cases = []
    for i, c in enumerate(raw_cases):
        if not isinstance(c, dict) or not c:
            problems.append(f"{at(f'cases[{i}]')}: expected a table of axis names or dotted keys -> values")
            continue
        point = {}
        for k, v in c.items():
            dk = by_name.get(k, k)
            if isinstance(v, dict):
                problems.append(f"{at(f'cases[{i}].{k}')}: expected a value; write nested keys dotted and quoted")
                continue
            point[dk] = v
            if dk not in by_name.values() and dk not in extra_cols:
                extra_cols.append(dk)
        explicit.append(point)
    if not axes and not explicit:
        problems.append(f"{at('axes')}: no cases: declare [[axes]] or [[cases]]")

    metrics: list[Metric] = []
    for where, m in _tables(doc.get("metrics", list(DEFAULT_METRICS)), "metrics", _METRIC_KEYS, problems, at,
                            empty_ok=False):
        mname, kind, var = m.get("name"), m.get("kind"), m.get("variable")
        bad = False
        if not isinstance(mname, str) or not mname:
            problems.append(f"{at(where + '.name')}: expected a non-empty string")
            bad = True
        if kind not in METRIC_KINDS:
            problems.append(f"{at(where + '.kind')}: expected one of {list(METRIC_KINDS)}, got {kind!r}")
            bad = True
        if not isinstance(var, str) or not var:
            problems.append(f"{at(where + '.variable')}: expected an output name \"<instance>.<variable>\" "
                            f"(fnmatch patterns allowed)")
            bad = True
        nums = {}
        for key, default in (("after", -math.inf), ("before", math.inf), ("scale", 1.0)):
            v = m.get(key, default)
            if not (_is_number(v) or (key != "scale" and v == default)):
                problems.append(f"{at(where + '.' + key)}: expected a number, got {v!r}")
                bad = True
            nums[key] = float(v) if not isinstance(v, bool) and isinstance(v, (int, float)) else default
        thr = m.get("threshold")
        if kind == "below" and not _is_number(thr):
            problems.append(f"{at(where + '.threshold')}: kind 'below' needs a numeric threshold, got {thr!r}")
            bad = True
        elif kind != "below" and thr is not None:
            problems.append(f"{at(where + '.threshold')}: applies to kind 'below' only")
        if not bad:
            metrics.append(Metric(name=mname, kind=kind, variable=var, after=nums["after"], before=nums["before"],
                                  threshold=None if thr is None else float(thr), scale=nums["scale"]))
    names = [a.name for a in axes] + extra_cols + [m.name for m in metrics]
    for n in sorted({n for n in names if names.count(n) > 1 or n in RESERVED_COLUMNS}):
        problems.append(f"{path}: column name {n!r} is used twice or reserved ({', '.join(RESERVED_COLUMNS)})")
    if problems:
        raise SweepError(f"{path}: {len(problems)} problem(s)\n  " + "\n  ".join(problems), problems=problems)
    return Sweep(path=path, name=name, scenario=scenario, method=method, axes=tuple(axes),
                 explicit=tuple(explicit), explicit_columns=tuple(extra_cols), metrics=tuple(metrics),
                 overrides=dict(fixed), samples=samples, seed=seed, retries=retries,
                 timeout=None if timeout is None else float(timeout),
                 timeseries=ts if isinstance(ts, bool) else tuple(ts))


# ---------------------------------------------------------------------------------------------------------
# one case (runs in a worker process)


_HASH_CACHE: dict[tuple[str, int, int], str] = {}


def fmu_hash(path: str | Path) -> str:
    """The build hash of a project FMU (components.fmu.build.built_hash), else the sha256 of the file."""
    from components.fmu.build import built_hash

    path = Path(path)
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _HASH_CACHE:
        h = built_hash(path)
        _HASH_CACHE[key] = f"build:{h}" if h else "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()
    return _HASH_CACHE[key]


def structure_fmu_hashes(structure) -> dict[str, str]:
    """FMU file name -> hash, for every FMU file a system structure uses."""
    paths = sorted({Path(info.path) for info in structure.fmus.values()})
    names = [p.name for p in paths]
    return {(p.name if names.count(p.name) == 1 else str(p)): fmu_hash(p) for p in paths}


def output_names(structure) -> list[str]:
    return [f"{c.name}.{v.name}" for c in structure.components for v in structure.fmus[c.name].outputs]


PROJECT_DIR = Path(__file__).resolve().parents[1]


def _scenario_ref(path: Path):
    """A project scenario travels as a project-relative path, so workers installed elsewhere find theirs."""
    try:
        return ("project", Path(path).resolve().relative_to(PROJECT_DIR).as_posix())
    except ValueError:
        return ("absolute", str(path))


def _resolve_ref(ref) -> Path:
    kind, p = ref
    return PROJECT_DIR / p if kind == "project" else Path(p)


def drop_fmu_resource_paths() -> int:
    """Remove from ``sys.path`` the FMU resource folders that pythonfmu instantiations left there.

    Each holds a copy of ``components``: a worker process spawned by a local cluster inherits the
    client's ``sys.path``, and after the client has run an FMU in-process (a notebook that called
    run_scenario, the tests) such a worker would import that copy (or a deleted one) instead of the
    project. Returns how many entries were removed.
    """
    keep = []
    for entry in sys.path:
        p = Path(entry) if entry else None
        if p is not None and p.name == "resources" and (not p.exists() or (p.parent / "modelDescription.xml").exists()):
            continue
        keep.append(entry)
    removed = len(sys.path) - len(keep)
    sys.path[:] = keep
    return removed


def _check_imports() -> None:
    import components

    where = Path(components.__file__).resolve().parents[1]
    if where != PROJECT_DIR:
        raise RuntimeError(f"this worker imports 'components' from {where}, not from the project at {PROJECT_DIR} "
                           f"(an FMU's resources folder on sys.path?)")


class _Deadline:
    """Observer that stops a case after ``timeout`` wall seconds (checked every 256 base steps)."""

    def __init__(self, timeout: float):
        self.timeout = timeout

    def on_setup(self, run) -> None:
        self.t0 = time.perf_counter()

    def on_step(self, n: int, t: float) -> None:
        if n & 255 == 0 and time.perf_counter() - self.t0 > self.timeout:
            raise CaseTimeout(f"case stopped at t = {t:g} s: longer than the sweep's timeout of "
                              f"{self.timeout:g} s wall")

    def on_end(self, n, t) -> None:
        pass

    def on_failure(self, n, t, error) -> None:
        pass


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: " + " ".join(str(exc).split())


def case_spec(sweep: Sweep, case: Case, fmu_dir: str | Path | None = None) -> dict:
    """What a worker needs to run a case: plain data, so any cluster can unpickle it."""
    return {"case_id": case.case_id, "index": case.index, "scenario": _scenario_ref(case.scenario),
            "overrides": dict(case.overrides), "metrics": [dataclasses.asdict(m) for m in sweep.metrics],
            "timeseries": sweep.timeseries, "timeout": sweep.timeout,
            "fmu_dir": None if fmu_dir is None else str(fmu_dir)}


def run_case(spec: Mapping[str, Any]) -> dict:
    """Run one case: ``{"row": {...}, "timeseries": {...} | None}``. Never raises for a failing case.

    The row has ``status`` (``ok``; ``failed``: the simulation or a metric failed; ``invalid``: the case's
    overrides or scenario are invalid; ``error``: any other exception), ``error`` (the reason), each metric,
    wall times, the worker and the hashes of the scenario file and FMUs the case really used.
    """
    from orchestrator.api import load_experiment
    from orchestrator.experiment import run_experiment
    from orchestrator.observers import MemoryRecorder

    t0 = time.perf_counter()
    metrics = [Metric(**m) for m in spec["metrics"]]
    row: dict[str, Any] = {"case_id": spec["case_id"], "status": STATUS_OK, "error": "",
                           "worker": f"{socket.gethostname()}:{os.getpid()}", "sim_wall_time": math.nan,
                           "fmu_hashes": {}, "scenario_hash": ""}
    row.update({m.name: math.nan for m in metrics})
    series = None
    # every pythonfmu instantiation prepends its extraction folder to sys.path and never removes it: in a
    # worker that runs thousands of cases the path would grow without bound (and point at deleted folders)
    saved_path = list(sys.path)
    try:
        _check_imports()
        scenario_path = _resolve_ref(spec["scenario"])
        row["scenario_hash"] = file_hash(scenario_path, "scenario file on the worker")
        # never build here: workers building the same FMUs at once would overwrite each other's files
        experiment = load_experiment(scenario_path, build_stale=False, overrides=spec["overrides"],
                                     fmu_dir=spec.get("fmu_dir"))
        structure = experiment.structure
        row["fmu_hashes"] = structure_fmu_hashes(structure)
        outputs = output_names(structure)
        matched, problems = {}, []
        for m in metrics:
            matched[m.name] = m.columns(outputs)
            if not matched[m.name]:
                problems.append(f"metric {m.name!r}: no output matches {m.variable!r}")
        ts = spec.get("timeseries") or False
        ts_cols: list[str] = []
        if ts is True:
            ts_cols = sorted({c for cols in matched.values() for c in cols})
        elif ts:
            ts_cols = [o for o in outputs if any(fnmatch.fnmatchcase(o, p) for p in ts)]
        if problems:
            raise ScenarioError("; ".join(problems))
        needed = sorted({c for cols in matched.values() for c in cols} | set(ts_cols))
        recorder = MemoryRecorder(needed, interval=experiment.recording_interval)
        observers = [recorder] + ([_Deadline(spec["timeout"])] if spec.get("timeout") else [])
        result = run_experiment(experiment, observers)
        row["sim_wall_time"] = result.wall_time
        t, data = recorder.time, recorder.data
        bad = []
        for m in metrics:
            v = m.compute(t, {c: data[c] for c in matched[m.name]})
            row[m.name] = v
            if not isinstance(v, bool) and not math.isfinite(v):
                bad.append(f"metric {m.name!r} is {v}")
        if bad:
            row["status"], row["error"] = STATUS_FAILED, "; ".join(bad)
        if ts_cols:
            series = {"time": t.tolist(), **{c: np.asarray(data[c], dtype=float).tolist() for c in ts_cols}}
    except (ScenarioError, ParameterError, SweepError) as exc:
        row["status"], row["error"] = STATUS_INVALID, _one_line(exc)
    except (TraverseError, ArithmeticError, np.linalg.LinAlgError) as exc:
        from orchestrator.errors import FmuLoadError, StructureError

        invalid = isinstance(exc, (FmuLoadError, StructureError))
        row["status"], row["error"] = (STATUS_INVALID if invalid else STATUS_FAILED), _one_line(exc)
    except Exception as exc:  # noqa: BLE001 - one case's trouble is that case's row, not the sweep's end
        # not a property of the case (a bug, a missing file on the worker, memory): rerun next time
        row["status"], row["error"] = STATUS_ERROR, _one_line(exc)
        _LOG.exception("case %s raised", spec["case_id"])
    finally:
        sys.path[:] = saved_path
    row["wall_time"] = time.perf_counter() - t0
    return {"row": row, "timeseries": series}


# ---------------------------------------------------------------------------------------------------------
# the results table


def _cell(value) -> str:
    if isinstance(value, (dict, list, tuple)):
        return _canonical(value)
    if value is None:
        return ""
    if isinstance(value, float) and math.isnan(value):
        return ""
    return str(value)


class ResultsFile:
    """``results.csv``: a header, then one row per finished case, appended and flushed as cases finish.

    The file is only ever appended to; a case run again (lost before, or rerun with other FMUs) gets a
    new row and the last row of a case id is the one that counts.
    """

    def __init__(self, path: str | Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self._fh = None

    def existing(self) -> list[dict[str, str]]:
        """The rows already written; a torn last line (a sweep killed while writing) is cut off."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return []
        raw = self.path.read_bytes()
        if not raw.endswith(b"\n"):
            cut = raw.rfind(b"\n") + 1
            _LOG.warning("%s: dropping an incomplete last line (%d bytes)", self.path, len(raw) - cut)
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            raw = raw[:cut]
        reader = csv.reader(io.StringIO(raw.decode("utf-8"), newline=""))
        header = next(reader, None)
        if header != self.columns:
            raise SweepError(f"{self.path}: written by a sweep with other columns ({', '.join(header or [])}); "
                             f"this sweep writes {', '.join(self.columns)}. Use another --out directory or "
                             f"remove the file")
        return [dict(zip(header, r)) for r in reader if len(r) == len(header)]

    def append(self, row: Mapping[str, Any]) -> None:
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fh = open(self.path, "a", newline="", encoding="utf-8")
            self._writer = csv.writer(self._fh, lineterminator="\n")
            if new:
                self._writer.writerow(self.columns)
        self._writer.writerow([_cell(row.get(c)) for c in self.columns])
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_results(path: str | Path):
    """A results table (``results.csv``, or its directory) as a DataFrame: the last row of each case."""
    import pandas as pd

    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_NAME
    if not path.exists():
        raise SweepError(f"{path}: results file not found")
    df = pd.read_csv(path, dtype={"error": str})
    if "case_id" not in df.columns:
        raise SweepError(f"{path}: not a sweep results table (no 'case_id' column)")
    df = df.drop_duplicates("case_id", keep="last")
    if "case" in df.columns:
        df = df.sort_values("case", kind="stable")
    df["error"] = df["error"].fillna("") if "error" in df.columns else ""
    return df.reset_index(drop=True)


def read_meta(results_path: str | Path) -> dict:
    """The ``sweep.json`` beside a results table (axes, metrics), or {} without one."""
    p = Path(results_path)
    p = (p if p.is_dir() else p.parent) / META_NAME
    return json.loads(p.read_text()) if p.exists() else {}


# ---------------------------------------------------------------------------------------------------------
# running a sweep


@dataclass(frozen=True)
class SweepProgress:
    """What a sweep's progress callback gets after each finished case (and once before the first)."""

    done: int  # cases finished in this run
    total: int  # cases this run has to run
    skipped: int  # cases already in the results file
    failed: int  # of the done ones, status other than ok
    elapsed: float  # wall seconds since the first case was submitted
    row: Mapping[str, Any] | None  # the row just written

    @property
    def throughput(self) -> float:
        """Cases per wall second so far."""
        return self.done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def eta(self) -> float:
        rate = self.throughput
        return (self.total - self.done) / rate if rate > 0 else math.inf


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def local_cluster(workers: int | None = None, **kwargs):
    """A dask LocalCluster of single-threaded worker *processes* (pythonfmu FMUs share their interpreter)."""
    from dask.distributed import LocalCluster

    kwargs.setdefault("dashboard_address", ":0")  # a free port: sweeps side by side do not fight over 8787
    drop_fmu_resource_paths()  # the workers start with this process's sys.path
    kwargs.setdefault("silence_logs", logging.ERROR)
    return LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True, **kwargs)


def prepare_sweep(sweep: Sweep, fmu_dir: str | Path | None = None) -> dict[Path, dict]:
    """Once in the client: build stale project FMUs (in ``fmu_dir``, default fmus/), validate each
    scenario with the fixed overrides, check the metric variables; returns per scenario file its expected
    FMU hashes and outputs."""
    from components.fmu.build import build_all
    from orchestrator.api import prepare_system

    if fmu_dir is not None:
        for built in build_all(fmu_dir, only_stale=True):
            _LOG.warning("built %s", built)
    info = {}
    for scen in sorted({c.scenario for c in sweep.cases()}):
        _, structure = prepare_system(scen, overrides=sweep.overrides, fmu_dir=fmu_dir)
        outputs = output_names(structure)
        missing = [f"metric {m.name!r}: no output of {scen.name} matches {m.variable!r}"
                   for m in sweep.metrics if not m.columns(outputs)]
        if missing:
            example = ", ".join(outputs[:3])
            raise SweepError(f"{sweep.path}: " + "; ".join(missing) + f" (outputs are named like {example})",
                             problems=missing)
        info[scen] = {"fmu_hashes": structure_fmu_hashes(structure), "outputs": outputs}
    return info


def _mismatch(row: Mapping[str, Any], case: Case, expected: Mapping[str, str]) -> str:
    if row.get("scenario_hash") and row["scenario_hash"] != case.scenario_hash:
        return f"the worker's scenario file {case.scenario.name} differs from the client's"
    diff = [n for n, h in row.get("fmu_hashes", {}).items() if n in expected and expected[n] != h]
    return f"the worker's FMUs differ from the client's: {', '.join(diff)}" if diff else ""


def run_sweep(sweep: Sweep | str | Path, *, out: str | Path | None = None, workers: int | None = None,
              scheduler: str | None = None, client=None, progress: Callable[[SweepProgress], None] | None = None,
              retry_failed: bool = False, fmu_dir: str | Path | None = None):
    """Run every case of a sweep that has no result yet; returns the results table (pandas DataFrame).

    ``out``: directory of ``results.csv`` (appended to as cases finish, and read to skip cases already
    done), ``sweep.json`` and ``timeseries/<case_id>.csv``; None keeps the table in memory only.
    Where cases run: ``client`` (a dask.distributed Client), else the cluster at ``scheduler`` (an
    address, used unchanged: its workers need the project installed and the FMUs built), else a new
    LocalCluster of ``workers`` processes (default: one per core), closed at the end.
    ``fmu_dir``: where the project FMUs are built (by the client, before any case) and read (by the
    workers: the same path must hold them there); default the project's fmus/.
    ``retry_failed`` runs failed and invalid cases again too. The returned table has one row per case of
    the sweep, in case order; ``table.attrs`` holds ``ran``, ``skipped`` and ``stale`` (case ids; stale:
    finished before with FMUs whose build hash differs from the current ones, so run again) and ``path``.
    """
    import pandas as pd

    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    cases = sweep.cases()
    expected = prepare_sweep(sweep, fmu_dir)
    columns = sweep.columns
    results = ResultsFile(Path(out) / RESULTS_NAME, columns) if out is not None else None
    rows: dict[str, dict] = {}
    done_statuses = (STATUS_OK,) if retry_failed else DONE_STATUSES
    if results is not None:
        for r in results.existing():
            rows[r["case_id"]] = r
        Path(out).mkdir(parents=True, exist_ok=True)
        meta = {"name": sweep.name, "sweep_file": str(sweep.path), "scenario": str(sweep.scenario),
                "method": sweep.method, "axes": [a.name for a in sweep.axes], "explicit": list(sweep.explicit_columns),
                "metrics": [dataclasses.asdict(m) for m in sweep.metrics]}
        (Path(out) / META_NAME).write_text(json.dumps(meta, indent=1, default=str) + "\n")

    def is_done(case: Case) -> bool:
        r = rows.get(case.case_id)
        if r is None or r.get("status") not in done_statuses:
            return False
        try:
            written = json.loads(r.get("fmu_hashes") or "{}")
        except json.JSONDecodeError:
            return False
        exp = expected[case.scenario]["fmu_hashes"]
        return all(exp.get(n) == h for n, h in written.items() if n in exp)

    todo = [c for c in cases if not is_done(c)]
    skipped = [c.case_id for c in cases if c not in todo]
    stale = [c.case_id for c in todo if rows.get(c.case_id, {}).get("status") in done_statuses]
    if stale:
        _LOG.warning("%s: %d finished case(s) were run with other FMUs than the current ones (their sources "
                     "changed since): they run again", results.path, len(stale))
    fresh: dict[str, dict] = {}
    failed = 0
    t0 = time.perf_counter()
    if progress is not None:
        progress(SweepProgress(0, len(todo), len(skipped), 0, 0.0, None))

    def record(case: Case, row: dict, series) -> None:
        nonlocal failed
        row = dict(row)
        row.update({"case": case.index, **case.params, "scenario_file": str(case.scenario),
                    "overrides": dict(case.overrides), "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        if row["status"] == STATUS_OK:
            reason = _mismatch(row, case, expected[case.scenario]["fmu_hashes"])
            if reason:
                row["status"], row["error"] = STATUS_FAILED, reason
        if row["status"] != STATUS_OK:
            failed += 1
            _LOG.info("case %d (%s) %s: %s", case.index, case.case_id, row["status"], row["error"])
        if results is not None:
            if series is not None:  # before the row: a case with a row has its time series
                tsdir = Path(out) / TIMESERIES_DIR
                tsdir.mkdir(exist_ok=True)
                pd.DataFrame(series).to_csv(tsdir / f"{case.case_id}.csv", index=False)
            results.append(row)
        fresh[case.case_id] = row
        if progress is not None:
            progress(SweepProgress(len(fresh), len(todo), len(skipped), failed, time.perf_counter() - t0, row))

    own_client = own_cluster = None
    try:
        if todo:
            if client is None:
                from dask.distributed import Client

                if scheduler is not None:
                    own_client = client = Client(scheduler)
                else:
                    own_cluster = local_cluster(workers)
                    own_client = client = Client(own_cluster)
            # a local cluster's nannies restart dead workers from this process: with its sys.path as it is then
            drop_fmu_resource_paths()
            _execute(client, sweep, todo, record, fmu_dir)
    finally:
        if results is not None:
            results.close()
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()

    table = [fresh.get(c.case_id) or rows[c.case_id] for c in cases if c.case_id in fresh or c.case_id in rows]
    df = _typed_frame(table, columns)
    df.attrs.update({"ran": [c.case_id for c in todo if c.case_id in fresh], "skipped": skipped, "stale": stale,
                     "path": None if results is None else str(results.path)})
    return df


def _execute(client, sweep: Sweep, todo: Sequence[Case], record, fmu_dir=None) -> None:
    from dask.distributed import as_completed

    token = os.urandom(4).hex()  # another sweep of the same case on a shared cluster must not share its key
    futures = {}
    for case in todo:
        fut = client.submit(run_case, case_spec(sweep, case, fmu_dir), key=f"traverse-case-{case.case_id}-{token}",
                            pure=False, retries=sweep.retries)
        futures[fut.key] = (fut, case)
    try:
        for fut in as_completed([f for f, _ in futures.values()]):
            case = futures[fut.key][1]
            try:
                res = fut.result()
                row, series = res["row"], res["timeseries"]
            except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost scheduler...: the case is lost, not the sweep
                row = {"case_id": case.case_id, "status": STATUS_LOST, "error": _one_line(exc)}
                series = None
            fut.release()
            record(case, row, series)
    except BaseException:
        for fut, _ in futures.values():
            if not fut.done():
                fut.cancel()
        raise


def _typed_frame(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]):
    """Rows (fresh dicts and strings read back from the CSV alike) -> a DataFrame typed as read_csv would."""
    import pandas as pd

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    buf.seek(0)
    df = pd.read_csv(buf, dtype={"error": str})
    df["error"] = df["error"].fillna("")
    return df
