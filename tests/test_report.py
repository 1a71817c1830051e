"""Report over a tiny fake experiment written with the real results writers.

All expected numbers are worked out by hand in the comments.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pandas as pd
import pytest

from corl_bench.atomic import atomic_write_text
from corl_bench.errors import UsageError
from corl_bench.report import build_summary, format_markdown, format_text, write_report
from corl_bench.results import (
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


def _write_run(
    experiment, method, seed, last, own, reference, sequence=SEQUENCE, tuned=None, parameters=1000
):
    path = run_dir(experiment, sequence, method, seed)
    last = np.array(last, dtype=float)
    best = np.clip(last + 0.1, 0.0, 1.0)
    atomic_write_text(path / "matrix.csv", matrix_to_csv(last, best, TASKS))
    atomic_write_text(path / "curves.csv", curves_to_csv(_curve_rows(own)))
    provenance = {"preset": "smoke", "tuned": tuned or {"values": {}}}
    write_yaml(
        path / "config.yaml",
        {"method": {"name": method, "reference": reference}, "provenance": provenance},
    )
    write_json(
        path / "compute.json",
        {
            "wall_time_per_task_s": [1.0 + seed, 2.0, 3.0],
            "wall_time_s": 6.0 + seed,
            "train_seconds": 4.0,
            "peak_rss_mb": 100.0 + 10 * seed,
            "peak_gpu_mb": None,
            "footprint": {
                "parameters": parameters,
                "trainable_parameters": parameters,
                "retained_samples": 0,
                "retained_bytes": 0,
                "models": 1,
            },
        },
    )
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


def test_the_transfer_table_gives_each_tasks_forward_transfer(tmp_path):
    """The terms of the FWT column, per task: seed 0's FT = (1/8, skipped, -1/3), seed 1's
    (4/9, 2/5, -1/8) (hand-computed above); a task skipped on one seed is the other's."""
    from corl_bench.report.document import transfer_table

    _experiment(tmp_path)
    records = load_experiment(tmp_path)
    table = transfer_table(records, SEQUENCE, ["finetune", "separate"])
    assert table.headers == ["Method", *TASKS, "seeds"]
    assert table.rows == [["finetune", "0.28", "0.40", "-0.23", "2"]]  # 41/144, 2/5, -11/48
    # skipped on every seed: separate at the maximum on seed 1's task 1 too
    (tmp_path / SEQUENCE / "separate" / "seed1").rename(tmp_path / "away")
    _write_run(tmp_path, "separate", 1, SEPARATE_LAST, OWN_SCORES[("separate", 0)], True)
    table = transfer_table(load_experiment(tmp_path), SEQUENCE, ["finetune", "separate"])
    assert table.rows[0][2] == "skipped"
    # no separate runs: no table
    shutil.rmtree(tmp_path / SEQUENCE / "separate")
    assert transfer_table(load_experiment(tmp_path), SEQUENCE, ["finetune"]) is None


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
    assert (
        header[0]
        == "| Method | AP | Forgetting | Forgetting (max) | BWT | FWT | AP (best) | seeds |"
    )
    assert header[1] == (
        "| Method | AP | Forgetting | BWT | FWT | AP (best) | Forgetting (best) | BWT (best) "
        "| seeds x tasks |"
    )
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
    assert "0.500 ± 0.047" in text and "0.475 [" in text  # mean ± std and IQM [CI]
    assert "-- Fairness --" in text
    assert "0.500 ± 0.047" in format_text(build_summary(load_experiment(experiment)))


def test_write_report_custom_out_dir(tmp_path):
    experiment = _experiment(tmp_path / "exp", with_separate=False)
    out = tmp_path / "elsewhere"
    result = write_report(experiment, out_dir=out)
    assert (out / "summary.md").exists()
    assert not (experiment / "report").exists()
    # 4 csv + md; heatmap and curves for finetune; intervals, profiles, compute; each PNG + PDF
    assert len(result["files"]) == 4 + 1 + 2 * 2 + 3 * 2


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

    rows = [
        {"seed": 0, "phase": p, "global_step": p * 2000 + s} for p in range(3) for s in (1000, 2000)
    ]
    assert task_boundaries(pd.DataFrame(rows)) == [2000.0, 4000.0]


# IQM, bootstrap CIs, probability of improvement, fairness, figures, HTML -----------------
def test_iqm_table_known_values(tmp_path):
    from corl_bench.report.aggregate import build_intervals

    intervals = build_intervals(load_experiment(_experiment(tmp_path)), reps=300)
    ft = _row(intervals, "finetune")
    # AP: last rows 0.4,0.5,0.7 and 0.3,0.2,0.9 pooled, sorted 0.2,0.3,0.4,0.5,0.7,0.9;
    #     floor(0.25 * 6) = 1 cut per end -> mean(0.3, 0.4, 0.5, 0.7) = 0.475
    assert ft["average_performance_iqm"] == pytest.approx(0.475)
    # forgetting per task: seed 0 (0.4, 0.4), seed 1 (0.3, 0.8) -> 0.3,0.4,0.4,0.8 -> mean(0.4, 0.4)
    assert ft["forgetting_iqm"] == pytest.approx(0.4)
    assert ft["backward_transfer_iqm"] == pytest.approx(-0.4)
    # FWT per task: seed 0 (1/8, skipped, -1/3), seed 1 (4/9, 2/5, -1/8): 5 finite, cut 1 per end
    #     -> mean(-1/8, 1/8, 2/5) = 0.4 / 3
    assert ft["forward_transfer_iqm"] == pytest.approx(0.4 / 3)
    # best = last + 0.1: 0.5,0.6,0.8 and 0.4,0.3,1.0 -> mean(0.4, 0.5, 0.6, 0.8) = 0.575
    assert ft["best_average_performance_iqm"] == pytest.approx(0.575)
    for key in (
        "average_performance",
        "forgetting",
        "forward_transfer",
        "best_average_performance",
    ):
        assert ft[f"{key}_low"] <= ft[f"{key}_iqm"] <= ft[f"{key}_high"]
    assert ft["average_performance_low"] < ft["average_performance_high"]  # the seeds differ
    sep = _row(intervals, "separate")
    # two identical seeds: every replicate is the same pool -> a degenerate interval
    # (0.8, 0.8, 0.9, 0.9, 0.95, 0.95 -> mean(0.8, 0.9, 0.9, 0.95) = 0.8875)
    assert sep["average_performance_iqm"] == sep["average_performance_low"] == pytest.approx(0.8875)
    assert sep["average_performance_high"] == pytest.approx(0.8875)
    assert math.isnan(sep["forward_transfer_iqm"])
    assert list(intervals["method"]) == ["finetune", "separate"]  # references last


def test_bootstrap_cis_are_identical_across_calls(tmp_path):
    from corl_bench.report.aggregate import build_improvement, build_intervals

    records = load_experiment(_experiment(tmp_path))
    first, second = (
        build_intervals(records, reps=500, seed=3),
        build_intervals(records, reps=500, seed=3),
    )
    pd.testing.assert_frame_equal(first, second)
    assert (
        first["average_performance_low"] < first["average_performance_high"]
    ).any()  # not all degenerate
    _write_run(tmp_path, "ewc", 0, np.full((3, 3), 0.7), OWN_SCORES[("finetune", 0)], False)
    _write_run(tmp_path, "ewc", 1, np.full((3, 3), 0.6), OWN_SCORES[("finetune", 1)], False)
    records = load_experiment(tmp_path)
    pd.testing.assert_frame_equal(
        build_improvement(records, "ewc", reps=500), build_improvement(records, "ewc", reps=500)
    )


def test_probability_of_improvement_known_values(tmp_path):
    from corl_bench.report.aggregate import build_improvement

    _experiment(tmp_path)
    _write_run(tmp_path, "ewc", 0, np.full((3, 3), 0.7), OWN_SCORES[("finetune", 0)], False)
    records = load_experiment(tmp_path)
    # ewc's final scores (0.7, 0.7, 0.7) against finetune's per task: task 0 (0.4, 0.3) -> 1,
    # task 1 (0.5, 0.2) -> 1, task 2 (0.7, 0.9) -> (tie 1/2 + 0) / 2 = 1/4 ; mean 2.25 / 3 = 0.75
    improvement = build_improvement(records, reps=300)  # default: the best continual method by AP
    assert list(improvement["method"]) == ["ewc"] and list(improvement["other"]) == ["finetune"]
    assert improvement.loc[0, "probability"] == pytest.approx(0.75)
    assert improvement.loc[0, "low"] <= 0.75 <= improvement.loc[0, "high"]
    reverse = build_improvement(records, "finetune", reps=300)
    assert reverse.loc[0, "other"] == "ewc" and reverse.loc[0, "probability"] == pytest.approx(0.25)
    with pytest.raises(UsageError, match="--compare"):
        write_report(tmp_path, compare="nonexistent")


def test_fairness_block(tmp_path):
    from corl_bench.report.aggregate import build_fairness
    from corl_bench.report.document import fairness_table

    tuned = {
        "values": {"learner.lr": 0.001},
        "study": "ft-cw3",
        "storage": "none.journal",
        "trials": 20,
        "preset": "smoke",
    }

    def write_finetune(seed, tuned, **extra):
        _write_run(
            tmp_path,
            "finetune",
            seed,
            FINETUNE_LAST[seed],
            OWN_SCORES[("finetune", seed)],
            False,
            tuned=tuned,
            **extra,
        )

    for seed in (0, 1):
        write_finetune(seed, tuned, parameters=12345)
        _write_run(tmp_path, "separate", seed, SEPARATE_LAST, OWN_SCORES[("separate", seed)], True)
    fairness = build_fairness(load_experiment(tmp_path))
    ft = _row(fairness, "finetune")
    assert bool(ft["tuned"]) and ft["trials"] == 20 and ft["tuned_keys"] == "learner.lr"
    assert ft["parameters"] == 12345
    assert ft["wall_time_s"] == pytest.approx(6.5)  # mean of 6 and 7
    assert ft["peak_rss_mb"] == pytest.approx(110.0)  # max over seeds
    assert not bool(_row(fairness, "separate")["tuned"])
    table = fairness_table(fairness, SEQUENCE)
    assert table.rows[0][:3] == [
        "finetune",
        "tuned (study ft-cw3, 20 trials at smoke)",
        "learner.lr",
    ]
    assert "12,345" in table.rows[0]
    assert table.references[0][:2] == ["separate", "default"]  # references in their own block
    # a study whose pruner cut trials says how many of its budget ran every task
    for seed in (0, 1):
        write_finetune(seed, {**tuned, "complete_trials": 12, "pruned_trials": 8})
    table = fairness_table(build_fairness(load_experiment(tmp_path)), SEQUENCE)
    assert table.rows[0][1] == "tuned (study ft-cw3, 20 trials (12 run in full, 8 pruned) at smoke)"
    # a hand-edited card that gives the pruned trials alone still reports (no KeyError)
    for seed in (0, 1):
        write_finetune(seed, {**tuned, "pruned_trials": 8})
    table = fairness_table(build_fairness(load_experiment(tmp_path)), SEQUENCE)
    assert table.rows[0][1] == "tuned (study ft-cw3, 20 trials (8 pruned) at smoke)"


def test_fairness_says_whether_the_tuning_budget_was_one(tmp_path):
    """The fairness block states the tuning budget once when every tuned method shares it,
    names the methods that ran untuned, and says so when two tuned methods got different
    budgets (issue 18: one budget for everyone, or said plainly)."""
    from corl_bench.report.aggregate import build_fairness
    from corl_bench.report.document import fairness_table

    def tuned(study, trials, fixed=()):
        return {
            "values": {"learner.lr": 0.001},
            "study": study,
            "trials": trials,
            "preset": "quick",
            "tuning_seeds": [10000],
            "fixed": list(fixed),
        }

    last = np.full((3, 3), 0.5)
    own = OWN_SCORES[("finetune", 0)]
    _write_run(tmp_path, "ewc-bc", 0, last, own, False, tuned=tuned("e", 10))
    _write_run(tmp_path, "l2-bc", 0, last, own, False, tuned=tuned("l", 10))
    _write_run(tmp_path, "vqcd", 0, last, own, False)
    _write_run(tmp_path, "separate", 0, last, own, True)  # references are never tuned
    legend = fairness_table(build_fairness(load_experiment(tmp_path)), SEQUENCE).legend
    assert legend.endswith(
        "Tuned on one budget (10 trials at quick, tuning seed 10000): ewc-bc, l2-bc. "
        "At their card's values (untuned): vqcd. The same budget for them would be about "
        "1 core-minute of jobs at their wall times here (10 runs each), against about "
        "2 core-minutes for the tuned ones."
    )

    _write_run(
        tmp_path, "mas-bc", 0, last, own, False, tuned=tuned("m", 4, ["run.steps_per_task=500"])
    )
    legend = fairness_table(build_fairness(load_experiment(tmp_path)), SEQUENCE).legend
    assert (
        "Tuned on 2 different budgets, so the tuned methods did not get equal tuning: "
        "10 trials at quick, tuning seed 10000 (ewc-bc, l2-bc); 4 trials at quick, tuning seed "
        "10000, every trial with --set run.steps_per_task=500 (mas-bc)." in legend
    )

    untuned = tmp_path / "untuned"
    _write_run(untuned, "vqcd", 0, last, own, False)
    legend = fairness_table(build_fairness(load_experiment(untuned)), SEQUENCE).legend
    assert legend.endswith("No continual method was tuned: each ran at its card's values.")


def _tuning_study(tmp_path):
    import optuna
    from optuna.storages.journal import JournalFileBackend

    journal = tmp_path / "study.journal"
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(
        study_name="ft-study",
        storage=storage,
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=0),
    )
    study.optimize(
        lambda t: (
            -((t.suggest_float("learner.lr", 1e-4, 1e-2, log=True) - 1e-3) ** 2)
            + 0.1 * t.suggest_int("learner.batch_size", 16, 64)
        ),
        n_trials=6,
    )
    return journal


def test_every_figure_and_the_html_page_are_written(tmp_path):
    journal = _tuning_study(tmp_path)
    tuned = {
        "values": {"learner.lr": 0.001},
        "study": "ft-study",
        "storage": str(journal),
        "trials": 6,
        "preset": "smoke",
    }
    experiment = tmp_path / "exp"
    for seed in (0, 1):
        _write_run(
            experiment,
            "finetune",
            seed,
            FINETUNE_LAST[seed],
            OWN_SCORES[("finetune", seed)],
            False,
            tuned=tuned,
        )
        _write_run(
            experiment, "separate", seed, SEPARATE_LAST, OWN_SCORES[("separate", seed)], True
        )
    result = write_report(experiment, formats=("html",), reps=200)
    report = experiment / "report"
    stems = [
        f"{SEQUENCE}__{m}__{k}" for m in ("finetune", "separate") for k in ("heatmap", "curves")
    ]
    stems += [f"{SEQUENCE}__{k}" for k in ("intervals", "profiles", "compute")]
    stems += [f"{SEQUENCE}__finetune__optuna_history", f"{SEQUENCE}__finetune__optuna_importances"]
    for stem in stems:
        png, pdf = report / f"{stem}.png", report / f"{stem}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 1000
        assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 1000
    written = {p.name for p in result["files"]}
    assert "report.html" in written and "summary.md" not in written and "summary.csv" not in written
    page = (report / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == len(stems)  # every figure inlined
    assert (
        "http://" not in page
        and "https://" not in page
        and "<link" not in page
        and "<script" not in page
    )
    for section in (
        "Mean ± std over seeds",
        "IQM [95% CI] over seeds x tasks",
        "Fairness",
        "non-continual references (not ranked)",
        "tuned (study ft-study, 6 trials at smoke)",
    ):
        assert section in page


def test_unreadable_study_is_a_note(tmp_path):
    from corl_bench.report.studies import tuned_studies

    tuned = {
        "values": {"learner.lr": 0.001},
        "study": "gone",
        "storage": str(tmp_path / "gone.journal"),
    }
    _write_run(
        tmp_path, "finetune", 0, FINETUNE_LAST[0], OWN_SCORES[("finetune", 0)], False, tuned=tuned
    )
    found, notes = tuned_studies(load_experiment(tmp_path))
    assert found == [] and "finetune: tuning study 'gone' not readable" in notes[0]


def test_report_cli_formats(tmp_path, capsys):
    from corl_bench.cli import main

    experiment = _experiment(tmp_path / "exp", with_separate=False)
    assert main(["report", str(experiment), "--format", "pdf"]) == 2
    assert "unknown report format 'pdf'" in capsys.readouterr().err
    # --format follows the rule of every comma-separated flag: no empty item, none twice
    assert main(["report", str(experiment), "--format", "md,,csv"]) == 2
    assert "--format has an empty item in 'md,,csv'" in capsys.readouterr().err
    assert main(["report", str(experiment), "--format", "md,md"]) == 2
    assert "--format names a format twice (md)" in capsys.readouterr().err
    assert main(["report", str(experiment), "--format", "csv", "--reps", "100"]) == 0
    out = capsys.readouterr().out
    assert "IQM [95% CI]" in out
    assert {p.name for p in (experiment / "report").glob("*.csv")} == {
        "summary.csv",
        "intervals.csv",
        "improvement.csv",
        "fairness.csv",
    }
