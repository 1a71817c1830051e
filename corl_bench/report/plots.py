"""Figures for one (sequence, method): mean performance matrix heatmap and learning curves.

Both take the finished runs of one (sequence, method) as read back by
:func:`corl_bench.results.load_experiment` and write a PNG atomically (temporary file
in the same folder, then ``os.replace``). The non-interactive Agg backend is selected
before pyplot is imported, so this works on machines without a display.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from corl_bench.results import RunRecord  # noqa: E402

DPI = 100


def mean_matrix(records: list[RunRecord], kind: str = "last") -> np.ndarray:
    """Element-wise mean over seeds of the ``last`` (or ``best``) matrices; nan-aware."""
    if not records:
        raise ValueError("no runs to average")
    matrices = [np.asarray(getattr(r, kind), dtype=float) for r in records]
    shapes = {m.shape for m in matrices}
    if len(shapes) != 1:
        raise ValueError(f"runs of one method have different matrix shapes: {sorted(shapes)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan cells stay nan
        return np.nanmean(np.stack(matrices), axis=0)


def _describe(records: list[RunRecord]) -> tuple[str, str, str]:
    first = records[0]
    n = len(records)
    return first.method, first.sequence, f"{n} seed{'s' if n != 1 else ''}"


def _score_limits(values: np.ndarray) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0 or (finite.min() >= 0.0 and finite.max() <= 1.0):
        return 0.0, 1.0
    low, high = float(finite.min()), float(finite.max())
    return (low, high) if high > low else (low - 0.5, high + 0.5)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        plt.close(fig)
    return path


def plot_heatmap(records: list[RunRecord], path: Path) -> Path:
    """Annotated heatmap of the mean-over-seeds ``last`` matrix of one (sequence, method).

    Rows are "after task i", columns the tasks ("j:name", since cw20 repeats names).
    """
    matrix = mean_matrix(records, "last")
    method, sequence, seeds = _describe(records)
    names = records[0].task_names
    n = matrix.shape[0]
    side = max(4.0, 0.5 * n + 2.5)
    fig, ax = plt.subplots(figsize=(side + 1.0, side))
    vmin, vmax = _score_limits(matrix)
    image = ax.imshow(np.ma.masked_invalid(matrix), cmap="viridis", vmin=vmin, vmax=vmax)
    middle = (vmin + vmax) / 2
    fontsize = 8 if n <= 10 else 5
    for i in range(n):
        for j in range(matrix.shape[1]):
            value = matrix[i, j]
            text = "n/a" if not np.isfinite(value) else f"{value:.2f}"
            # viridis is dark at the low end: white text there, black on bright or blank cells
            colour = "white" if np.isfinite(value) and value <= middle else "black"
            ax.text(j, i, text, ha="center", va="center", color=colour, fontsize=fontsize)
    ax.set_xticks(range(matrix.shape[1]))
    ax.set_xticklabels(
        [f"{j}:{name}" for j, name in enumerate(names)],
        rotation=60,
        ha="right",
        fontsize=fontsize + 1,
    )
    ax.set_yticks(range(n))
    ax.set_yticklabels([f"after task {i}" for i in range(n)], fontsize=fontsize + 1)
    ax.set_xlabel("evaluated task")
    ax.set_ylabel("training progress")
    colorbar = fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    colorbar.set_label("score (last evaluation)")
    ax.set_title(f"{method} on {sequence}: performance matrix (last), mean over {seeds}")
    return _save(fig, path)


def _numeric_curves(records: list[RunRecord]) -> pd.DataFrame:
    frames = []
    for record in records:
        frame = record.curves
        if frame is None or len(frame) == 0:
            continue
        frame = frame[["phase", "global_step", "eval_task", "score"]].apply(
            pd.to_numeric, errors="coerce"
        )
        frames.append(frame.assign(seed=record.seed))
    if not frames:
        return pd.DataFrame(columns=["phase", "global_step", "eval_task", "score", "seed"])
    return pd.concat(frames, ignore_index=True).dropna(subset=["phase", "global_step", "eval_task"])


def task_boundaries(curves: pd.DataFrame) -> list[float]:
    """Global steps where a task ends and the next begins: the last evaluation of every
    phase but the final one (each phase ends with an evaluation after the task).

    Taken per seed and then the earliest over seeds (seeds normally agree).
    """
    if len(curves) == 0:
        return []
    ends = curves.groupby(["seed", "phase"])["global_step"].max().groupby("phase").min()
    phases = sorted(ends.index)
    return [float(ends[p]) for p in phases[:-1]]


def plot_curves(records: list[RunRecord], path: Path) -> Path:
    """Mean score over seeds vs global step for every evaluated task of one (sequence, method).

    One line per evaluated task; dashed vertical lines mark the task boundaries. Points are
    kept per phase, so an evaluation at the end of task i and one at the start of task
    i+1 at the same global step both appear.
    """
    method, sequence, seeds = _describe(records)
    names = records[0].task_names
    curves = _numeric_curves(records)
    fig, ax = plt.subplots(figsize=(9.0, 4.5))
    if len(curves) == 0:
        ax.text(
            0.5,
            0.5,
            "no learning curves recorded",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
    else:
        mean = (
            curves.groupby(["eval_task", "phase", "global_step"], as_index=False)["score"]
            .mean()
            .sort_values(["eval_task", "global_step", "phase"], kind="stable")
        )
        colours = plt.get_cmap("tab20" if len(names) > 10 else "tab10")
        for task, part in mean.groupby("eval_task", sort=True):
            j = int(task)
            label = f"{j}:{names[j]}" if 0 <= j < len(names) else f"task {j}"
            ax.plot(
                part["global_step"],
                part["score"],
                marker=".",
                markersize=3,
                linewidth=1.2,
                color=colours(j % colours.N),
                label=label,
            )
        for k, step in enumerate(task_boundaries(curves)):
            ax.axvline(
                step,
                color="grey",
                linestyle="--",
                linewidth=0.8,
                label="task boundary" if k == 0 else None,
            )
        low, high = _score_limits(mean["score"].to_numpy(dtype=float))
        pad = 0.02 * (high - low)
        ax.set_ylim(low - pad, high + pad)
        ax.legend(
            loc="center left",
            bbox_to_anchor=(1.01, 0.5),
            fontsize=7,
            ncol=1 if len(names) <= 12 else 2,
            frameon=False,
        )
    ax.set_xlabel("global step")
    ax.set_ylabel("score (mean over seeds)")
    ax.set_title(f"{method} on {sequence}: learning curves, mean over {seeds}")
    return _save(fig, path)
