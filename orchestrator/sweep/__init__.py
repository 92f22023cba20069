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

from ..fmi.extraction import drop_fmu_resource_paths
from ..workers import default_workers, local_cluster
from .case import (
    PROJECT_DIR,
    case_spec,
    fmu_hash,
    output_names,
    run_case,
    structure_fmu_hashes,
)
from .results import ResultsFile, read_meta, read_results
from .run import SweepProgress, prepare_sweep, run_sweep
from .spec import (
    DEFAULT_METRICS,
    DONE_STATUSES,
    META_NAME,
    METHODS,
    METRIC_KINDS,
    RESERVED_COLUMNS,
    RESULTS_NAME,
    SCENARIO_KEY,
    STATUS_ERROR,
    STATUS_FAILED,
    STATUS_INVALID,
    STATUS_LOST,
    STATUS_OK,
    TIMESERIES_DIR,
    Axis,
    Case,
    CaseTimeout,
    Metric,
    Sweep,
    SweepError,
    case_id,
    file_hash,
    load_sweep,
    scenario_hash,
)

__all__ = [
    "Axis",
    "Case",
    "CaseTimeout",
    "DEFAULT_METRICS",
    "DONE_STATUSES",
    "META_NAME",
    "METHODS",
    "METRIC_KINDS",
    "Metric",
    "PROJECT_DIR",
    "RESERVED_COLUMNS",
    "RESULTS_NAME",
    "ResultsFile",
    "SCENARIO_KEY",
    "STATUS_ERROR",
    "STATUS_FAILED",
    "STATUS_INVALID",
    "STATUS_LOST",
    "STATUS_OK",
    "Sweep",
    "SweepError",
    "SweepProgress",
    "TIMESERIES_DIR",
    "case_id",
    "case_spec",
    "default_workers",
    "drop_fmu_resource_paths",
    "file_hash",
    "fmu_hash",
    "load_sweep",
    "local_cluster",
    "output_names",
    "prepare_sweep",
    "read_meta",
    "read_results",
    "run_case",
    "run_sweep",
    "scenario_hash",
    "structure_fmu_hashes",
]
