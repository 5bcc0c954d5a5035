"""Fleet scale: many fits on a dask cluster, a summary table, fleet statistics.

``drvid fit-batch`` and ``drvid summarize`` are thin layers over this module.

Batch
-----
* :func:`expand_inputs` turns paths, directories and glob patterns into a list
  of log files.
* :func:`plan_batch` groups the logs into fit tasks (one per log, or one per
  group of ``--group-by``: a column of the logs that is constant per log, or a
  file-name regex with one group), names a params file for each in the output
  folder and decides which tasks can be skipped: a task is skipped when its
  params file records the same log hashes (``data.sha256``) and the same
  settings hash (``batch.settings_hash``).
* :func:`fit_task` is what a worker runs: :func:`~driveline_id.pipeline.run_fit`
  and :func:`~driveline_id.pipeline.params_document`, the params file written
  atomically, and a small summary dict returned. It never raises: the message
  of a failed fit is recorded in the summary.
* :func:`run_batch` runs the tasks on ``dask.distributed`` (a
  :class:`~distributed.LocalCluster` of single-threaded worker processes by
  default, or an existing scheduler) and writes ``summary.parquet`` and
  ``summary.csv`` with one row per log.
* The summary of a folder is merged (:func:`write_summary`): a run replaces the
  rows of the logs and params files it fitted and keeps the others, under an
  exclusive lock on the folder, so two batches into one ``--out-dir`` (one
  after the other or at the same time) leave one row per log of both.

Workers read the logs and write the params files themselves, so with an
external scheduler every worker must see the same file system paths.

Fleet statistics
----------------
:func:`fleet_statistics` gives, per vehicle and gear, the median, quartiles,
IQR, minimum and maximum of each parameter over the fits (a group fitted jointly
counts once), and flags outliers with a robust rule, the modified z-score of
Iglewicz and Hoaglin with the estimate's own uncertainty added to the scale:
``|x - median| > 3.5 * sqrt((1.4826 MAD)^2 + std^2)``, in groups of at least
five fits (with precise estimates this is ``|x - median| > 3.5 * 1.4826 *
MAD``). :func:`plot_fleet` draws the distributions.
"""


from __future__ import annotations

from .fleet import (
    MAD_SCALE,
    MIN_FOR_OUTLIERS,
    OUTLIER_Z,
    RULE,
    FleetStats,
    fleet_document,
    fleet_statistics,
    format_fleet,
    plot_fleet,
    robust_outliers,
    write_fleet,
)
from .inputs import FOLDER_SUFFIXES, GroupBy, expand_inputs, file_sha256
from .plan import RETRY_FREE_ERRORS, Plan, plan_batch, settings_hash
from .run import WAIT_FOR_WORKERS_S, BatchResult, Progress, make_client, run_batch
from .summary import (
    SUMMARY_CSV,
    SUMMARY_PARQUET,
    folder_lock,
    merge_summaries,
    parameter_names,
    read_summary,
    summary_frame,
    write_summary,
)
from .tasks import Task, failed_row, fit_task, rows_from_doc, task_failed

__all__ = [
    "expand_inputs", "GroupBy", "plan_batch", "Plan", "Task", "fit_task", "run_batch",
    "BatchResult", "Progress", "make_client", "settings_hash", "file_sha256",
    "rows_from_doc", "summary_frame", "write_summary", "read_summary", "parameter_names",
    "fleet_statistics", "FleetStats", "robust_outliers", "format_fleet", "fleet_document",
    "write_fleet", "plot_fleet",
    "FOLDER_SUFFIXES", "MAD_SCALE", "MIN_FOR_OUTLIERS", "OUTLIER_Z", "RETRY_FREE_ERRORS",
    "RULE", "SUMMARY_CSV", "SUMMARY_PARQUET", "WAIT_FOR_WORKERS_S", "failed_row",
    "folder_lock", "merge_summaries", "task_failed",
]
