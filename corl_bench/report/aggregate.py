"""Tables over seeds x tasks: IQM with stratified-bootstrap CIs, probability of improvement,
and the fairness block (how each method was configured and what it cost).

Per-task scores of one run, for a metric on the ``last`` or ``best`` matrix:

* AP: the last row ``R[N-1, j]`` (N tasks);
* forgetting: ``F_i`` of :func:`corl_bench.metrics.per_task_forgetting` (first-minus-last,
  N-1 tasks); BWT: ``-F_i``;
* FWT: ``FT_i`` of :func:`corl_bench.metrics.per_task_forward_transfer` against the
  ``separate`` run of the same seed (the mean over its seeds when that seed is missing),
  as in :func:`corl_bench.report.tables.build_summary`; curves only, so no ``best`` variant.

Stacked over seeds they form the ``(runs, tasks)`` score matrix that
:mod:`corl_bench.report.stats` aggregates.
"""

from __future__ import annotations

import warnings
from collections import defaultdict

import numpy as np
import pandas as pd

from corl_bench import metrics
from corl_bench.report import stats
from corl_bench.report.columns import INTERVAL_COLUMNS, column_key
from corl_bench.results import RunRecord

REFERENCE_METHOD = "separate"  # forward transfer is measured against it


def _nanmean_rows(arrays: list[np.ndarray]) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a task no seed evaluated stays nan
        return np.nanmean(np.stack(arrays), axis=0)


def reference_aucs(
    sequence: str, records: list[RunRecord], notes: list[str]
) -> tuple[dict[int, np.ndarray], np.ndarray | None, list[str] | None]:
    """Per-seed AUCs of the ``separate`` runs, their mean over seeds, and their task names,
    on the sequence's transfer scale (:func:`corl_bench.metrics.transfer_scale` of ``records``)."""
    scale = metrics.transfer_scale([r.curves for r in records])
    separate = [r for r in records if r.method == REFERENCE_METHOD]
    if not separate:
        return {}, None, None
    names = separate[0].task_names
    usable = [r for r in separate if r.task_names == names]
    if len(usable) != len(separate):
        notes.append(
            f"{sequence}: `separate` runs disagree on the task list; using the seeds whose tasks "
            f"match seed {separate[0].seed}"
        )
    by_seed = {r.seed: metrics.task_aucs(r.curves, len(names), scale) for r in usable}
    fallback = _nanmean_rows([by_seed[s] for s in sorted(by_seed)])
    return by_seed, fallback, names


def task_scores(
    run: RunRecord, metric: str, kind: str = "last", reference_auc=None, scale: str = "score"
) -> np.ndarray:
    """One run's per-task values of ``metric`` (see the module docstring); forward transfer on
    the curves' ``scale`` column (:func:`corl_bench.metrics.transfer_scale`)."""
    matrix = np.asarray(run.last if kind == "last" else run.best, dtype=float)
    n = matrix.shape[0]
    if metric == "average_performance":
        return matrix[-1].copy()
    if metric == "forgetting":
        return metrics.per_task_forgetting(matrix)
    if metric == "backward_transfer":
        return -metrics.per_task_forgetting(matrix)
    if metric == "forward_transfer":
        if kind != "last" or reference_auc is None or run.is_reference:
            return np.full(n, np.nan)
        return metrics.per_task_forward_transfer(
            metrics.task_aucs(run.curves, n, scale), reference_auc
        )
    raise ValueError(f"unknown metric {metric!r}")


def group_runs(records: list[RunRecord]) -> dict[tuple[str, str], list[RunRecord]]:
    """(sequence, method) -> its runs sorted by seed, keeping the runs whose tasks match the
    first's."""
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for record in records:
        groups[(record.sequence, record.method)].append(record)
    result = {}
    for key in sorted(groups):
        runs = sorted(groups[key], key=lambda r: r.seed)
        result[key] = [r for r in runs if r.task_names == runs[0].task_names]
    return result


def score_matrices(
    records: list[RunRecord],
) -> dict[tuple[str, str], dict[tuple[str, str], np.ndarray]]:
    """(sequence, method) -> (metric, kind) -> the ``(runs, tasks)`` score matrix."""
    by_sequence: dict[str, list[RunRecord]] = defaultdict(list)
    for record in records:
        by_sequence[record.sequence].append(record)
    references = {seq: reference_aucs(seq, runs, []) for seq, runs in by_sequence.items()}
    result = {}
    for (sequence, method), runs in group_runs(records).items():
        by_seed, fallback, ref_names = references[sequence]
        scale = metrics.transfer_scale([r.curves for r in by_sequence[sequence]])
        matrices = {}
        for _, metric, kind in INTERVAL_COLUMNS:
            rows = []
            for run in runs:
                reference = None
                if fallback is not None and run.task_names == ref_names:
                    reference = by_seed.get(run.seed, fallback)
                rows.append(task_scores(run, metric, kind, reference, scale))
            matrices[(metric, kind)] = np.vstack(rows)
        result[(sequence, method)] = matrices
    return result


def build_intervals(
    records: list[RunRecord], reps: int = stats.DEFAULT_REPS, seed: int = stats.DEFAULT_SEED
) -> pd.DataFrame:
    """One row per (sequence, method): ``<key>_iqm``, ``<key>_low``, ``<key>_high`` per column.

    Rows: per sequence, continual methods by AP IQM descending, then the references.
    ``attrs`` holds ``reps`` and ``seed`` (the CIs are the same for the same pair).
    """
    matrices = score_matrices(records)
    groups = group_runs(records)
    rows = []
    for (sequence, method), per_metric in matrices.items():
        runs = groups[(sequence, method)]
        row = {
            "sequence": sequence,
            "method": method,
            "reference": bool(runs[0].is_reference),
            "seeds": len(runs),
            "tasks": len(runs[0].task_names),
        }
        for _, metric, kind in INTERVAL_COLUMNS:
            key = column_key(metric, kind)
            row[f"{key}_iqm"], row[f"{key}_low"], row[f"{key}_high"] = stats.interval_estimate(
                per_metric[(metric, kind)], "iqm", reps=reps, seed=seed
            )
        rows.append(row)
    frame = pd.DataFrame(rows)
    if len(frame):
        frame = frame.sort_values(
            ["sequence", "reference", "average_performance_iqm", "method"],
            ascending=[True, True, False, True],
            na_position="last",
            kind="stable",
        ).reset_index(drop=True)
    frame.attrs.update(reps=reps, seed=seed)
    return frame


def choose_method(records: list[RunRecord], sequence: str, requested: str | None) -> str | None:
    """The method whose probability of improvement is shown: ``requested`` if it ran on the
    sequence, else the continual method with the highest mean AP there."""
    runs = [r for r in records if r.sequence == sequence and not r.is_reference]
    if not runs:
        return None
    names = {r.method for r in runs}
    if requested in names:
        return requested
    by_method: dict[str, list[float]] = defaultdict(list)
    for run in runs:
        by_method[run.method].append(metrics.average_performance(run.last))
    return max(sorted(by_method), key=lambda m: np.nanmean(by_method[m]))


def build_improvement(
    records: list[RunRecord],
    chosen: str | None = None,
    reps: int = stats.DEFAULT_REPS,
    seed: int = stats.DEFAULT_SEED,
) -> pd.DataFrame:
    """P(chosen > other) on the final per-task scores, for each other continual method,
    per sequence, with its 95% stratified-bootstrap CI. References are not compared."""
    matrices = score_matrices(records)
    groups = group_runs(records)
    rows = []
    for sequence in sorted({r.sequence for r in records}):
        best = choose_method(records, sequence, chosen)
        if best is None:
            continue
        x = matrices[(sequence, best)][("average_performance", "last")]
        for (seq, other), runs in groups.items():
            if seq != sequence or other == best or runs[0].is_reference:
                continue
            if runs[0].task_names != groups[(sequence, best)][0].task_names:
                continue
            y = matrices[(seq, other)][("average_performance", "last")]
            point, low, high = stats.probability_of_improvement_interval(x, y, reps=reps, seed=seed)
            rows.append(
                {
                    "sequence": sequence,
                    "method": best,
                    "other": other,
                    "probability": point,
                    "low": low,
                    "high": high,
                }
            )
    frame = pd.DataFrame(
        rows, columns=["sequence", "method", "other", "probability", "low", "high"]
    )
    frame.attrs.update(reps=reps, seed=seed, requested=chosen)
    return frame


def _tuning(config: dict) -> dict:
    tuned = (config.get("provenance") or {}).get("tuned") or {}
    values = tuned.get("values") or {}
    return {
        "tuned": bool(values),
        "tuned_keys": ",".join(sorted(values)),
        "trials": tuned.get("trials"),
        "complete_trials": tuned.get("complete_trials"),
        "pruned_trials": tuned.get("pruned_trials"),
        "study": tuned.get("study"),
        "tuning_preset": tuned.get("preset"),
        "tuning_budget": tuning_budget(tuned) if values else None,
        # runs per trial: one per tuning seed (what a trial of the budget costs, in jobs)
        "tuning_seed_count": len(tuned.get("tuning_seeds") or [0]) if values else None,
    }


def tuning_budget(tuned: dict) -> str:
    """The budget a tuned block was tuned on, as one comparable phrase: trials, preset, tuning
    seeds, the settings every trial ran with (``--set``), parameter budget, penalty."""
    seeds = tuned.get("tuning_seeds")
    parts = [f"{tuned.get('trials')} trials at {tuned.get('preset')}"]
    if seeds:
        parts.append("tuning seed" + ("s " if len(seeds) > 1 else " ") + ",".join(map(str, seeds)))
    if tuned.get("fixed"):
        parts.append("every trial with " + " ".join(f"--set {a}" for a in tuned["fixed"]))
    if tuned.get("param_budget"):
        parts.append(f"parameter budget {tuned['param_budget']}")
    if tuned.get("forgetting_penalty"):
        parts.append(f"forgetting penalty {tuned['forgetting_penalty']}")
    return ", ".join(parts)


def _mean(values: list) -> float:
    finite = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    return float(np.mean(finite)) if finite else float("nan")


def _max(values: list) -> float:
    finite = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    return float(np.max(finite)) if finite else float("nan")


def build_fairness(records: list[RunRecord]) -> pd.DataFrame:
    """One row per (sequence, method): tuned or default (trials, study, which keys), preset,
    parameter budget and achieved parameters, retained samples, wall time, peak memory.

    Read from each run's ``config.yaml`` (provenance) and ``compute.json``; a value a run
    did not record is nan.
    """
    rows = []
    for (sequence, method), runs in group_runs(records).items():
        first = runs[0].config
        provenance = first.get("provenance") or {}
        budget = provenance.get("param_budget") or {}
        footprints = [r.compute.get("footprint") or {} for r in runs]
        row = {
            "sequence": sequence,
            "method": method,
            "reference": bool(runs[0].is_reference),
            "seeds": len(runs),
            "preset": provenance.get("preset"),
            **_tuning(first),
            "param_budget": budget.get("target"),
            "parameters": _mean([f.get("parameters") for f in footprints]),
            "trainable_parameters": _mean([f.get("trainable_parameters") for f in footprints]),
            "retained_samples": _mean([f.get("retained_samples") for f in footprints]),
            "retained_bytes": _mean([f.get("retained_bytes") for f in footprints]),
            "wall_time_s": _mean([r.compute.get("wall_time_s") for r in runs]),
            "train_seconds": _mean([r.compute.get("train_seconds") for r in runs]),
            "peak_rss_mb": _max([r.compute.get("peak_rss_mb") for r in runs]),
            "peak_gpu_mb": _max([r.compute.get("peak_gpu_mb") for r in runs]),
        }
        rows.append(row)
    frame = pd.DataFrame(rows)
    if len(frame):
        frame = frame.sort_values(["sequence", "reference", "method"], kind="stable").reset_index(
            drop=True
        )
    return frame


__all__ = [
    "REFERENCE_METHOD",
    "build_fairness",
    "build_improvement",
    "build_intervals",
    "choose_method",
    "reference_aucs",
    "score_matrices",
    "task_scores",
]
