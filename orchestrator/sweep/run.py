"""Running a sweep on a Dask cluster (local or existing): progress, resumption, retries."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..workers import Need, WorkerPool
from .case import _one_line, case_spec, output_names, run_case, structure_fmu_hashes
from .results import ResultsFile, _cell, read_table
from .shared import plan as plan_sharing
from .shared import record_task
from .spec import (
    _LOG,
    DONE_STATUSES,
    META_NAME,
    RESULTS_NAME,
    STATUS_FAILED,
    STATUS_LOST,
    STATUS_OK,
    TIMESERIES_DIR,
    Case,
    Sweep,
    SweepError,
    load_sweep,
)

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
    shared: int = 0  # cases that replay an upstream subsystem recorded once for them (orchestrator.sweep.shared)
    recordings: int = 0  # the recordings those cases share

    @property
    def throughput(self) -> float:
        """Cases per wall second so far."""
        return self.done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def eta(self) -> float:
        rate = self.throughput
        return (self.total - self.done) / rate if rate > 0 else math.inf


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
        missing = [
            f"metric {m.name!r}: no output of {scen.name} matches {m.variable!r}"
            for m in sweep.metrics
            if not m.columns(outputs)
        ]
        if missing:
            example = ", ".join(outputs[:3])
            raise SweepError(
                f"{sweep.path}: " + "; ".join(missing) + f" (outputs are named like {example})", problems=missing
            )
        info[scen] = {"fmu_hashes": structure_fmu_hashes(structure), "outputs": outputs}
    return info


def _mismatch(row: Mapping[str, Any], case: Case, expected: Mapping[str, str]) -> str:
    if row.get("scenario_hash") and row["scenario_hash"] != case.scenario_hash:
        return f"the worker's scenario file {case.scenario.name} differs from the client's"
    diff = [n for n, h in row.get("fmu_hashes", {}).items() if n in expected and expected[n] != h]
    return f"the worker's FMUs differ from the client's: {', '.join(diff)}" if diff else ""


def run_sweep(
    sweep: Sweep | str | Path,
    *,
    out: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    progress: Callable[[SweepProgress], None] | None = None,
    retry_failed: bool = False,
    fmu_dir: str | Path | None = None,
    interrupt: Callable[[], None] | None = None,
    share: bool = True,
):
    """Run every case of a sweep that has no result yet; returns the results table (pandas DataFrame).

    ``out``: directory of ``results.csv`` (appended to as cases finish, and read to skip cases already
    done), ``sweep.json`` and ``timeseries/<case_id>.csv``; None keeps the table in memory only.
    Where cases run: ``client`` (a dask.distributed Client), else the cluster at ``scheduler`` (an
    address, used unchanged: its workers need the project installed and the FMUs built), else a new
    LocalCluster of ``workers`` processes (default: one per core), closed at the end.
    ``fmu_dir``: where the project FMUs are built (by the client, before any case) and read (by the
    workers: the same path must hold them there); default the project's fmus/.
    ``share``: cases that share an upstream subsystem (the same leader, when only the follower's
    parameters change) have it run once and replayed into each, with the same results (:mod:`.shared`; the
    row's ``replayed`` names it); False runs every case whole.
    ``retry_failed`` runs failed and invalid cases again too. ``interrupt`` is called while waiting for
    cases; what it raises (a signal's RunInterrupted) ends the sweep: the rows of finished cases are kept,
    the cases in flight are cancelled and leave no row (a rerun runs them). The returned table has one row per case of
    the sweep, in case order; ``table.attrs`` holds ``ran``, ``skipped`` and ``stale`` (case ids; stale:
    finished before with FMUs whose build hash differs from the current ones, so run again) and ``path``.
    """
    import pandas as pd

    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    cases = sweep.cases()
    expected = prepare_sweep(sweep, fmu_dir)
    columns = sweep.columns
    out_dir = Path(out) if out is not None else None
    results = ResultsFile(out_dir / RESULTS_NAME, columns) if out_dir is not None else None
    rows: dict[str, dict] = {}
    meta: dict[str, Any] = {}
    done_statuses = (STATUS_OK,) if retry_failed else DONE_STATUSES
    if results is not None and out_dir is not None:
        for r in results.existing():
            rows[r["case_id"]] = r
        out_dir.mkdir(parents=True, exist_ok=True)
        from ..run_metadata import environment, file_sha256

        meta = {
            "run": {
                **environment(),
                "kind": "sweep",
                "source": str(sweep.path),
                "source_sha256": file_sha256(sweep.path),
            },
            "name": sweep.name,
            "sweep_file": str(sweep.path),
            "scenario": str(sweep.scenario),
            "method": sweep.method,
            "axes": [a.name for a in sweep.axes],
            "explicit": list(sweep.explicit_columns),
            "metrics": [dataclasses.asdict(m) for m in sweep.metrics],
        }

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
    if stale and results is not None:
        _LOG.warning(
            "%s: %d finished case(s) were run with other FMUs than the current ones (their sources "
            "changed since): they run again",
            results.path,
            len(stale),
        )
    specs = {c.case_id: case_spec(sweep, c, fmu_dir) for c in todo}
    sharing = plan_sharing(sweep, todo, fmu_dir) if share else {}
    recordings = len({s.fingerprint for s in sharing.values()})
    if sharing:
        _LOG.info(
            "%d of %d cases share %d upstream subsystem(s), each run once and replayed",
            len(sharing),
            len(todo),
            recordings,
        )
    if out_dir is not None and meta:  # with what this run shares (rows say what each replayed)
        groups: dict[str, dict] = {}
        for case_id, shared in sharing.items():
            entry = groups.setdefault(shared.fingerprint, {"components": list(shared.members), "cases": []})
            entry["cases"].append(case_id)
        meta["shared"] = [{"fingerprint": fp, **entry} for fp, entry in groups.items()]
        (out_dir / META_NAME).write_text(json.dumps(meta, indent=1, default=str) + "\n")

    fresh: dict[str, dict] = {}
    failed = 0
    t0 = time.perf_counter()
    if progress is not None:
        progress(SweepProgress(0, len(todo), len(skipped), 0, 0.0, None, shared=len(sharing), recordings=recordings))

    def record(case: Case, row: dict, series) -> None:
        nonlocal failed
        row = dict(row)
        row.update(
            {
                "case": case.index,
                **case.params,
                "scenario_file": str(case.scenario),
                "overrides": dict(case.overrides),
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            }
        )
        if row["status"] == STATUS_OK:
            reason = _mismatch(row, case, expected[case.scenario]["fmu_hashes"])
            if reason:
                row["status"], row["error"] = STATUS_FAILED, reason
        if row["status"] != STATUS_OK:
            failed += 1
            _LOG.info("case %d (%s) %s: %s", case.index, case.case_id, row["status"], row["error"])
        if results is not None and out_dir is not None:
            if series is not None:  # before the row: a case with a row has its time series
                tsdir = out_dir / TIMESERIES_DIR
                tsdir.mkdir(exist_ok=True)
                pd.DataFrame(series).to_csv(tsdir / f"{case.case_id}.csv", index=False)
            results.append(row)
        fresh[case.case_id] = row
        if progress is not None:
            progress(SweepProgress(len(fresh), len(todo), len(skipped), failed, time.perf_counter() - t0, row))

    by_id = {c.case_id: c for c in todo}

    def needs(spec: Mapping[str, Any]) -> Need | None:
        shared = sharing.get(spec["case_id"])
        if shared is None:
            return None
        return Need(shared.key, record_task, (specs[shared.recorder], shared.members, shared.fingerprint))

    try:
        with WorkerPool(workers, scheduler=scheduler, client=client, interrupt=interrupt) as pool:
            for spec, res, exc in pool.as_completed(
                run_case,
                [specs[c.case_id] for c in todo],
                key=lambda spec: f"traverse-case-{spec['case_id']}",
                retries=sweep.retries,
                needs=needs,
            ):
                case = by_id[spec["case_id"]]
                if exc is None:
                    row, series = res["row"], res["timeseries"]
                else:  # KilledWorker, a lost scheduler...: the case is lost, not the sweep
                    row, series = {"case_id": case.case_id, "status": STATUS_LOST, "error": _one_line(exc)}, None
                record(case, row, series)
    finally:
        if results is not None:
            results.close()

    table = [fresh.get(c.case_id) or rows[c.case_id] for c in cases if c.case_id in fresh or c.case_id in rows]
    df = _typed_frame(table, columns)
    df.attrs.update(
        {
            "ran": [c.case_id for c in todo if c.case_id in fresh],
            "skipped": skipped,
            "stale": stale,
            "path": None if results is None else str(results.path),
        }
    )
    return df


def _typed_frame(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]):
    """Rows (fresh dicts and strings read back from the CSV alike) -> a DataFrame typed as read_csv would."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    buf.seek(0)
    return read_table(buf)
