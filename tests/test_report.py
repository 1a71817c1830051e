"""Report over a tiny fake experiment written with the real results writers.

All expected numbers are worked out by hand in the comments.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pandas as pd
import pytest

from corl_bench.errors import UsageError
from corl_bench.report import build_summary, format_markdown, format_text, write_report
from corl_bench.results import (
    atomic_write_text,
    curves_to_csv,
    load_experiment,
    matrix_to_csv,
    run_dir,
    write_json,
    write_yaml,
)

SEQUENCE = "cw3"
TASKS = ["push-v3", "window-open-v3", "reach-v3"]
STEPS = (0, 50, 100)
OTHER_SCORE = 0.95  # score of every task evaluated outside its own phase: must not enter AUC

# finetune, seed 0: AP = (0.4 + 0.5 + 0.7) / 3 = 1.6 / 3
#                   F  = ((0.8 - 0.4) + (0.9 - 0.5)) / 2 = 0.4
# finetune, seed 1: AP = (0.3 + 0.2 + 0.9) / 3 = 1.4 / 3
#                   F  = ((0.6 - 0.3) + (1.0 - 0.2)) / 2 = (0.3 + 0.8) / 2 = 0.55
FINETUNE_LAST = {
    0: [[0.8, 0.1, 0.0], [0.6, 0.9, 0.2], [0.4, 0.5, 0.7]],
    1: [[0.6, 0.0, 0.1], [0.2, 1.0, 0.0], [0.3, 0.2, 0.9]],
}
SEPARATE_LAST = [[0.9, 0.0, 0.0], [0.9, 0.95, 0.0], [0.9, 0.95, 0.8]]  # AP = 2.65 / 3

# Own-phase scores (phase i, eval_task i) at the three evaluation points -> AUC = mean.
OWN_SCORES = {
    ("finetune", 0): [[0.0, 0.3, 0.6], [0.3, 0.6, 0.9], [0.1, 0.2, 0.3]],  # AUC 0.3, 0.6, 0.2
    ("finetune", 1): [[0.0, 0.6, 0.9], [0.6, 0.6, 0.9], [0.0, 0.0, 0.3]],  # AUC 0.5, 0.7, 0.1
    ("separate", 0): [[0.0, 0.3, 0.3], [1.0, 1.0, 1.0], [0.0, 0.6, 0.6]],  # AUC 0.2, 1.0, 0.4
    ("separate", 1): [[0.0, 0.0, 0.3], [0.3, 0.6, 0.6], [0.2, 0.2, 0.2]],  # AUC 0.1, 0.5, 0.2
}


def _curve_rows(own: list[list[float]]) -> list[dict]:
    rows = []
    for phase, own_scores in enumerate(own):
        for k, step in enumerate(STEPS):
            for task in range(len(TASKS)):
                score = own_scores[k] if task == phase else OTHER_SCORE
                rows.append(
                    {
                        "phase": phase,
                        "step_in_task": step,
                        "global_step": phase * 100 + step,
                        "eval_task": task,
                        "score": float(score),
                        "mean_return": float(score * 1000),
                        "episodes": 2,
                    }
                )
    return rows


def _write_run(experiment, method, seed, last, own, reference, sequence=SEQUENCE):
    path = run_dir(experiment, sequence, method, seed)
    last = np.array(last, dtype=float)
    best = np.clip(last + 0.1, 0.0, 1.0)
    atomic_write_text(path / "matrix.csv", matrix_to_csv(last, best, TASKS))
    atomic_write_text(path / "curves.csv", curves_to_csv(_curve_rows(own)))
    write_yaml(path / "config.yaml", {"method": {"name": method, "reference": reference}})
    write_json(path / "compute.json", {"wall_seconds": 1.0})
    return path


def _experiment(root, with_separate=True):
    for seed in (0, 1):
        _write_run(
            root, "finetune", seed, FINETUNE_LAST[seed], OWN_SCORES[("finetune", seed)], False
        )
        if with_separate:
            _write_run(root, "separate", seed, SEPARATE_LAST, OWN_SCORES[("separate", seed)], True)
    return root


def _row(summary: pd.DataFrame, method: str) -> pd.Series:
    part = summary[summary["method"] == method]
    assert len(part) == 1
    return part.iloc[0]


def test_summary_values(tmp_path):
    summary = build_summary(load_experiment(_experiment(tmp_path)))
    # references after continual methods although separate's AP (0.883) is higher
    assert list(summary["method"]) == ["finetune", "separate"]
    assert list(summary["reference"]) == [False, True]
    assert list(summary["seeds"]) == [2, 2]

    ft = _row(summary, "finetune")
    # AP: mean of 1.6/3 and 1.4/3 = 3.0/6 = 0.5 ; std = |1.6/3 - 1.4/3| / sqrt(2)
    #     = (0.2/3) / 1.41421 = 0.0471405
    assert ft["average_performance_mean"] == pytest.approx(0.5)
    assert ft["average_performance_std"] == pytest.approx(0.0471405, abs=1e-6)
    # F: mean of 0.4 and 0.55 = 0.475 ; std = 0.15 / sqrt(2) = 0.1060660
    assert ft["forgetting_mean"] == pytest.approx(0.475)
    assert ft["forgetting_std"] == pytest.approx(0.1060660, abs=1e-6)
    # BWT is -F per seed: mean -0.475, same std
    assert ft["backward_transfer_mean"] == pytest.approx(-0.475)
    # best = last + 0.1 (clipped at 1): last rows 0.5,0.6,0.8 -> 1.9/3 ; 0.4,0.3,1.0 -> 1.7/3
    #   mean = 3.6/6 = 0.6
    assert ft["best_average_performance_mean"] == pytest.approx(0.6)

    # FWT seed 0 vs separate seed 0: AUC [0.3, 0.6, 0.2], AUC^b [0.2, 1.0, 0.4]
    #   FT_0 = (0.3-0.2)/0.8 = 1/8 ; FT_1 skipped (1 - 1.0 = 0) ; FT_2 = (0.2-0.4)/0.6 = -1/3
    #   FWT = (1/8 - 1/3) / 2 = -5/48 = -0.1041667
    # FWT seed 1 vs separate seed 1: AUC [0.5, 0.7, 0.1], AUC^b [0.1, 0.5, 0.2]
    #   FT = (0.4/0.9, 0.2/0.5, -0.1/0.8) = (4/9, 2/5, -1/8) -> (259/360) / 3 = 259/1080
    # mean = (-5/48 + 259/1080) / 2 = 293/4320 = 0.0678241
    # std  = |259/1080 + 5/48| / sqrt(2) = 0.3439815 / 1.4142136 = 0.2432312
    assert ft["forward_transfer_mean"] == pytest.approx(293 / 4320)
    assert ft["forward_transfer_std"] == pytest.approx(0.2432312, abs=1e-6)

    sep = _row(summary, "separate")
    # separate: identical matrices -> AP 2.65/3 = 0.883333, std 0 ; no FWT for references
    assert sep["average_performance_mean"] == pytest.approx(2.65 / 3)
    assert sep["average_performance_std"] == pytest.approx(0.0)
    assert math.isnan(sep["forward_transfer_mean"])
    assert summary.attrs["notes"] == []


def test_fwt_falls_back_to_mean_reference_auc(tmp_path):
    _experiment(tmp_path)
    shutil.rmtree(tmp_path / SEQUENCE / "separate" / "seed1")
    summary = build_summary(load_experiment(tmp_path))
    ft = _row(summary, "finetune")
    # seed 0 unchanged: -5/48. seed 1 uses the mean over separate seeds = seed 0's AUCs
    #   [0.2, 1.0, 0.4]: FT = ((0.5-0.2)/0.8, skipped, (0.1-0.4)/0.6) = (0.375, -0.5)
    #   -> -0.0625 = -1/16
    # mean = (-5/48 - 3/48) / 2 = -1/12
    assert ft["forward_transfer_mean"] == pytest.approx(-1 / 12)
    assert any(
        "uses the mean AUC" in note and "seed(s) 1" in note for note in summary.attrs["notes"]
    )


def test_continual_methods_ranked_by_ap(tmp_path):
    _experiment(tmp_path)
    # a second continual method with a higher AP (1.0) ranks above finetune (0.5)
    _write_run(tmp_path, "ewc", 0, np.ones((3, 3)), OWN_SCORES[("finetune", 0)], False)
    summary = build_summary(load_experiment(tmp_path))
    assert list(summary["method"]) == ["ewc", "finetune", "separate"]
    # one seed -> std 0.0
    assert _row(summary, "ewc")["average_performance_std"] == 0.0


def test_write_report_files_and_markdown(tmp_path):
    experiment = _experiment(tmp_path / "exp")
    result = write_report(experiment)
    report = experiment / "report"
    names = {p.name for p in result["files"]}
    assert {"summary.csv", "summary.md"} <= names
    for method in ("finetune", "separate"):
        for kind in ("heatmap", "curves"):
            png = report / f"{SEQUENCE}__{method}__{kind}.png"
            assert png.name in names
            assert png.stat().st_size > 0
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in report.iterdir() if p.name.endswith(".tmp")]

    csv = pd.read_csv(report / "summary.csv")
    assert list(csv["method"]) == ["finetune", "separate"]
    assert csv.loc[0, "average_performance_mean"] == pytest.approx(0.5)

    markdown = (report / "summary.md").read_text()
    lines = markdown.splitlines()
    header = [line for line in lines if line.startswith("| Method")]
    assert header == [
        "| Method | AP | Forgetting | Forgetting (max) | BWT | FWT | AP (best) | seeds |"
    ]
    finetune_line = next(line for line in lines if line.startswith("| finetune"))
    separator = next(
        i for i, line in enumerate(lines) if "non-continual references (not ranked)" in line
    )
    separate_line = next(i for i, line in enumerate(lines) if line.startswith("| separate"))
    assert lines.index(finetune_line) < separator < separate_line
    # AP 0.5 ± 0.047 ; F 0.475 ± 0.106 ; FWT 0.068 ± 0.243 ; 2 seeds
    assert "| 0.500 ± 0.047 | 0.475 ± 0.106 |" in finetune_line
    assert "0.068 ± 0.243" in finetune_line
    assert finetune_line.endswith("| 2 |")
    assert "n/a" in lines[separate_line]  # no FWT for the reference
    assert "Lopez-Paz" in markdown and "first-minus-last" in markdown

    text = result["text"]
    assert "finetune" in text and "non-continual references (not ranked)" in text
    assert "0.500 ± 0.047" in text
    assert text == format_text(build_summary(load_experiment(experiment)))


def test_write_report_custom_out_dir(tmp_path):
    experiment = _experiment(tmp_path / "exp", with_separate=False)
    out = tmp_path / "elsewhere"
    result = write_report(experiment, out_dir=out)
    assert (out / "summary.md").exists()
    assert not (experiment / "report").exists()
    assert len(result["files"]) == 4  # csv, md, heatmap + curves for finetune


def test_no_separate_run_means_no_fwt(tmp_path):
    summary = build_summary(load_experiment(_experiment(tmp_path, with_separate=False)))
    ft = _row(summary, "finetune")
    assert math.isnan(ft["forward_transfer_mean"])
    assert math.isnan(ft["forward_transfer_std"])
    assert ft["average_performance_mean"] == pytest.approx(0.5)
    note = "forward transfer omitted for cw3: no `separate` reference run"
    assert note in summary.attrs["notes"]
    markdown = format_markdown(summary)
    assert note in markdown
    assert "non-continual references" not in markdown  # no reference rows to separate


def test_empty_experiment_raises(tmp_path):
    with pytest.raises(UsageError, match="no finished runs under"):
        write_report(tmp_path)
    with pytest.raises(UsageError):
        write_report(tmp_path / "missing")


def test_task_boundaries_are_where_each_task_ends():
    import pandas as pd

    from corl_bench.report.plots import task_boundaries

    rows = [{"seed": 0, "phase": p, "global_step": p * 2000 + s} for p in range(3) for s in (1000, 2000)]
    assert task_boundaries(pd.DataFrame(rows)) == [2000.0, 4000.0]
