"""The sweep file: axes, sampled cases, metrics, read and checked in one pass."""

from __future__ import annotations

import fnmatch
import hashlib
import inspect
import itertools
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import SimulationError, TraverseError
from components.problems import Problems, read_toml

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
RESERVED_COLUMNS = (
    "case_id",
    "case",
    "status",
    "error",
    "wall_time",
    "sim_wall_time",
    "worker",
    "scenario_file",
    "scenario_hash",
    "fmu_hashes",
    "overrides",
    "finished",
)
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

    def _range(self) -> tuple[float, float]:
        if self.low is None or self.high is None:  # load_sweep gives every axis values or a range
            raise SweepError(f"axis {self.name!r}: neither values nor low and high")
        return self.low, self.high

    def grid_values(self) -> tuple:
        if self.values is not None:
            return self.values
        low, high = self._range()
        if self.num is None:
            raise SweepError(f"axis {self.name!r}: a range on a grid needs num")
        pts = (np.geomspace if self.log else np.linspace)(low, high, self.num)
        return tuple(self._cast(float(p)) for p in pts)

    def from_unit(self, u: float):
        """A value from u in [0, 1): a range maps linearly (or logarithmically), a list by index."""
        if self.values is not None:
            return self.values[min(len(self.values) - 1, int(u * len(self.values)))]
        low, high = self._range()
        if self.log:
            v = math.exp(math.log(low) + u * (math.log(high) - math.log(low)))
        else:
            v = low + u * (high - low)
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
        return (
            ("case_id", "case")
            + self.param_columns
            + ("status", "error")
            + tuple(m.name for m in self.metrics)
            + (
                "wall_time",
                "sim_wall_time",
                "worker",
                "scenario_file",
                "scenario_hash",
                "fmu_hashes",
                "overrides",
                "finished",
                "replayed",
            )
        )

    def _points(self) -> list[dict[str, Any]]:
        """Axis key -> value for every generated case, in order."""
        axes = self.axes
        if not axes:
            return []
        if self.method == "grid":
            return [
                dict(zip((a.key for a in axes), combo)) for combo in itertools.product(*(a.grid_values() for a in axes))
            ]
        if self.method == "list":
            return [dict(zip((a.key for a in axes), combo)) for combo in zip(*(a.values for a in axes))]
        if self.method == "random":
            u = np.random.default_rng(self.seed).random((int(self.samples or 0), len(axes)))
        else:
            from scipy.stats import qmc

            # scipy >= 1.15 names the seed 'rng'; older versions 'seed'
            kw = "rng" if "rng" in inspect.signature(qmc.LatinHypercube).parameters else "seed"
            u = qmc.LatinHypercube(d=len(axes), **{kw: self.seed}).random(self.samples)
        return [{a.key: a.from_unit(float(row[j])) for j, a in enumerate(axes)} for row in u]

    def cases(self) -> list[Case]:
        """Every case, generated ones first, then the explicit ``[[cases]]``; identical cases once."""
        key_column = {a.key: a.name for a in self.axes}
        out: list[Case] = []
        seen: dict[str, int] = {}
        hashes: dict[Path, str] = {}
        for i, point in enumerate(self._points() + [dict(c) for c in self.explicit]):
            scen = self.scenario
            if SCENARIO_KEY in point:
                scen = (self.path.parent / str(point[SCENARIO_KEY])).resolve()
            if scen not in hashes:
                hashes[scen] = scenario_hash(scen, f"{self.path}: scenario file")
            overrides = dict(self.overrides)
            overrides.update({k: v for k, v in point.items() if k != SCENARIO_KEY})
            cid = case_id(overrides, hashes[scen])
            if cid in seen:
                _LOG.warning("%s: point %d repeats case %d; it runs once", self.path, i, seen[cid])
                continue
            seen[cid] = len(out)
            params = {key_column.get(k, k): v for k, v in point.items()}
            out.append(
                Case(
                    index=len(out),
                    case_id=cid,
                    scenario=scen,
                    scenario_hash=hashes[scen],
                    params=params,
                    overrides=overrides,
                )
            )
        return out


def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def case_id(overrides: Mapping[str, Any], scenario_hash: str) -> str:
    """Stable id of a case: its overrides and the bytes of its scenario file (16 hex digits)."""
    return hashlib.sha256(_canonical({"overrides": dict(overrides), "scenario": scenario_hash}).encode()).hexdigest()[
        :16
    ]


def scenario_hash(path: Path, what: str = "scenario file") -> str:
    """The SHA-256 of a scenario file; of a file built on others (``base``), that of its own and its bases'
    hashes together, so that a changed base changes the cases (and their ids) as a changed file does."""
    own = file_hash(path, what)
    try:
        from ..scenario_base import base_chain

        bases = base_chain(path)
    except TraverseError:  # not TOML: the scenario's own reading reports it, with its other problems
        bases = ()
    if not bases:
        return own
    return hashlib.sha256(" ".join([own, *(file_hash(b, f"{what}: base {b}") for b in bases)]).encode()).hexdigest()


def file_hash(path: Path, what: str = "file") -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except FileNotFoundError:
        raise SweepError(f"{what}: {path} not found") from None


def _not_finite(v) -> bool:
    """A NaN or an infinity, also inside a list (a case id hashes its values as JSON, which has neither)."""
    if isinstance(v, list):
        return any(_not_finite(x) for x in v)
    return isinstance(v, float) and not math.isfinite(v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _tables(raw, name: str, allowed, problems: Problems, at, *, empty_ok: bool = True):
    """(location, table) of each table of the sweep file's array of tables ``name`` ([[axes]], [[metrics]]),
    with a problem for what is not such an array, not a table, or a key not in ``allowed``."""
    if not isinstance(raw, list) or (not raw and not empty_ok):
        problems.append(f"{at(name)}: expected an array of tables [[{name}]]")
        return
    yield from problems.tables(((f"{name}[{i}]", table) for i, table in enumerate(raw)), allowed, at)


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; raises SweepError listing every problem with its key."""
    from orchestrator.scenario import _split_dotted

    path = Path(path).resolve()
    doc = read_toml(path, SweepError, "sweep file")
    problems = Problems()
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
        problems.append(
            f"{at('sweep.scenario')}: expected the path of the base scenario file, relative to the sweep file"
        )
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
            problems.append(
                f"{at('sweep.samples')}: method {method!r} needs a positive integer number of samples, got {samples!r}"
            )
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            problems.append(
                f"{at('sweep.seed')}: method {method!r} needs a non-negative integer seed "
                f"(the cases must be the same on every rerun), got {seed!r}"
            )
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
            problems.append(
                f"{at(where + '.key')}: expected a dotted key of the scenario document "
                f'(e.g. "vehicles.follower.parameters.control.D_LA") or "scenario", got {key!r}'
            )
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
            non_finite = [j for j, v in enumerate(values) if _not_finite(v)]
            if non_finite:
                j = non_finite[0]
                problems.append(f"{at(where + '.values')}: {values[j]!r} (at {j}) is not a finite number")
                continue
            values = tuple(values)
        else:
            if not (isinstance(rng, list) and len(rng) == 2 and all(_is_number(v) for v in rng) and rng[0] < rng[1]):
                problems.append(
                    f"{at(where)}: expected 'values = [...]' or 'range = [low, high]' with low < high, "
                    f"got range = {rng!r}"
                )
                continue
            low, high = float(rng[0]), float(rng[1])
            if log and low <= 0:
                problems.append(f"{at(where + '.range')}: a logarithmic range needs low > 0")
            if method == "grid" and (isinstance(num, bool) or not isinstance(num, int) or num < 1):
                problems.append(
                    f"{at(where + '.num')}: a grid over a range needs a positive integer 'num', got {num!r}"
                )
            elif method != "grid" and num is not None:
                problems.append(f"{at(where + '.num')}: 'num' applies to method 'grid' only")
            if method == "list":
                problems.append(f"{at(where)}: method 'list' needs 'values'")
        if key == SCENARIO_KEY and values is None:
            problems.append(f"{at(where)}: the scenario axis lists scenario files in 'values'")
        axes.append(
            Axis(name=aname, key=key, values=values, low=low, high=high, num=num, log=bool(log), integer=bool(integer))
        )
    if method == "list" and len({len(a.values or ()) for a in axes}) > 1:
        problems.append(
            f"{at('axes')}: method 'list' pairs the axes' values: they need the same length, got "
            + ", ".join(f"{a.name}: {len(a.values or ())}" for a in axes)
        )
    for a, b in itertools.combinations(axes, 2):
        if a.name == b.name or a.key == b.key:
            problems.append(f"{at('axes')}: axes {a.name!r} and {b.name!r} share a name or key")
    by_name: dict[str, str] = {a.name: a.key for a in axes}

    explicit: list[dict[str, Any]] = []
    extra_cols: list[str] = []
    raw_cases = doc.get("cases", [])
    if not isinstance(raw_cases, list):
        problems.append(f"{at('cases')}: expected an array of tables [[cases]]")
        raw_cases = []
    for i, c in enumerate(raw_cases):
        if not isinstance(c, dict) or not c:
            problems.append(f"{at(f'cases[{i}]')}: expected a table of axis names or dotted keys -> values")
            continue
        point: dict[str, Any] = {}
        for k, v in c.items():
            dk = by_name.get(str(k), str(k))
            if isinstance(v, dict):
                problems.append(f"{at(f'cases[{i}].{k}')}: expected a value; write nested keys dotted and quoted")
                continue
            if _not_finite(v):
                problems.append(f"{at(f'cases[{i}].{k}')}: {v!r} is not a finite number")
                continue
            point[dk] = v
            if dk not in by_name.values() and dk not in extra_cols:
                extra_cols.append(dk)
        explicit.append(point)
    if not axes and not explicit:
        problems.append(f"{at('axes')}: no cases: declare [[axes]] or [[cases]]")

    metrics: list[Metric] = []
    for where, m in _tables(
        doc.get("metrics", list(DEFAULT_METRICS)), "metrics", _METRIC_KEYS, problems, at, empty_ok=False
    ):
        mname, kind, var = m.get("name"), m.get("kind"), m.get("variable")
        bad = False
        if not isinstance(mname, str) or not mname:
            problems.append(f"{at(where + '.name')}: expected a non-empty string")
            bad = True
        if kind not in METRIC_KINDS:
            problems.append(f"{at(where + '.kind')}: expected one of {list(METRIC_KINDS)}, got {kind!r}")
            bad = True
        if not isinstance(var, str) or not var:
            problems.append(
                f'{at(where + ".variable")}: expected an output name "<instance>.<variable>" (fnmatch patterns allowed)'
            )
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
            metrics.append(
                Metric(
                    name=mname,
                    kind=kind,
                    variable=var,
                    after=nums["after"],
                    before=nums["before"],
                    threshold=None if thr is None else float(thr),
                    scale=nums["scale"],
                )
            )
    names = [a.name for a in axes] + extra_cols + [m.name for m in metrics]
    for n in sorted({n for n in names if names.count(n) > 1 or n in RESERVED_COLUMNS}):
        problems.append(f"{path}: column name {n!r} is used twice or reserved ({', '.join(RESERVED_COLUMNS)})")
    problems.raise_if_any(SweepError, path)
    return Sweep(
        path=path,
        name=name,
        scenario=scenario,
        method=method,
        axes=tuple(axes),
        explicit=tuple(explicit),
        explicit_columns=tuple(extra_cols),
        metrics=tuple(metrics),
        overrides=dict(fixed),
        samples=samples,
        seed=seed,
        retries=retries,
        timeout=None if timeout is None else float(timeout),
        timeseries=ts if isinstance(ts, bool) else tuple(ts),
    )
