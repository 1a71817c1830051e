"""Metrics against values worked out by hand (arithmetic in the comments)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from corl_bench import metrics

# Row i = after training task i, column j = score on task j.
# Chosen so that first-minus-last and max-minus-last forgetting differ:
# task 0 peaks at 0.9 after task 1, not right after its own training (0.2).
R_DIFF = np.array(
    [
        [0.2, 0.0, 0.0],
        [0.9, 0.6, 0.1],
        [0.1, 0.3, 0.8],
    ]
)

# Plain matrix: both forgetting variants agree.
R_PLAIN = np.array(
    [
        [0.8, 0.1, 0.0],
        [0.6, 0.9, 0.2],
        [0.4, 0.5, 0.7],
    ]
)


def test_average_performance_is_mean_of_last_row():
    # R_DIFF last row: (0.1 + 0.3 + 0.8) / 3 = 1.2 / 3 = 0.4
    assert metrics.average_performance(R_DIFF) == pytest.approx(0.4)
    # R_PLAIN last row: (0.4 + 0.5 + 0.7) / 3 = 1.6 / 3 = 0.533333...
    assert metrics.average_performance(R_PLAIN) == pytest.approx(1.6 / 3)


def test_forgetting_first_minus_last_differs_from_max_minus_last():
    # first_minus_last: F_0 = R[0,0] - R[2,0] = 0.2 - 0.1 = 0.1
    #                   F_1 = R[1,1] - R[2,1] = 0.6 - 0.3 = 0.3
    #                   F   = (0.1 + 0.3) / 2 = 0.2
    assert metrics.per_task_forgetting(R_DIFF) == pytest.approx([0.1, 0.3])
    assert metrics.forgetting(R_DIFF) == pytest.approx(0.2)
    assert metrics.forgetting(R_DIFF, variant="first_minus_last") == pytest.approx(0.2)
    # max_minus_last: F_0 = max(R[0,0], R[1,0]) - R[2,0] = max(0.2, 0.9) - 0.1 = 0.8
    #                 F_1 = max(R[1,1]) - R[2,1]          = 0.6 - 0.3           = 0.3
    #                 F   = (0.8 + 0.3) / 2 = 0.55
    assert metrics.per_task_forgetting(R_DIFF, "max_minus_last") == pytest.approx([0.8, 0.3])
    assert metrics.forgetting(R_DIFF, variant="max_minus_last") == pytest.approx(0.55)


def test_forgetting_plain_matrix_variants_agree():
    # F_0 = 0.8 - 0.4 = 0.4 (max(0.8, 0.6) = 0.8), F_1 = 0.9 - 0.5 = 0.4 -> F = 0.4
    assert metrics.forgetting(R_PLAIN) == pytest.approx(0.4)
    assert metrics.forgetting(R_PLAIN, "max_minus_last") == pytest.approx(0.4)


def test_max_variant_excludes_last_row():
    # Scores rise at the end: the max runs over rows i .. N-2 only.
    r = np.array(
        [
            [0.2, 0.0, 0.0],
            [0.1, 0.5, 0.0],
            [0.6, 0.9, 0.3],
        ]
    )
    # F_0 = max(0.2, 0.1) - 0.6 = -0.4 ; F_1 = max(0.5) - 0.9 = -0.4 ; F = -0.4
    # (including the last row would give max(...) - last = 0.0 for both)
    assert metrics.forgetting(r, "max_minus_last") == pytest.approx(-0.4)


def test_backward_transfer_is_minus_forgetting():
    # R_DIFF: B_0 = R[2,0] - R[0,0] = 0.1 - 0.2 = -0.1 ; B_1 = 0.3 - 0.6 = -0.3
    #         BWT = (-0.1 - 0.3) / 2 = -0.2
    assert metrics.backward_transfer(R_DIFF) == pytest.approx(-0.2)
    # R_PLAIN: B_0 = 0.4 - 0.8 = -0.4 ; B_1 = 0.5 - 0.9 = -0.4 ; BWT = -0.4
    assert metrics.backward_transfer(R_PLAIN) == pytest.approx(-0.4)
    for r in (R_DIFF, R_PLAIN):
        assert metrics.backward_transfer(r) == pytest.approx(-metrics.forgetting(r))


def test_single_task_gives_nan():
    r = np.array([[0.7]])
    assert metrics.average_performance(r) == pytest.approx(0.7)
    assert math.isnan(metrics.forgetting(r))
    assert math.isnan(metrics.forgetting(r, "max_minus_last"))
    assert math.isnan(metrics.backward_transfer(r))
    assert metrics.per_task_forgetting(r).shape == (0,)


def test_unknown_variant_raises():
    with pytest.raises(ValueError, match="unknown forgetting variant"):
        metrics.forgetting(R_DIFF, variant="last_minus_first")
    with pytest.raises(ValueError):
        metrics.forgetting(np.array([[0.5]]), variant="nope")
    with pytest.raises(ValueError):
        metrics.per_task_forgetting(R_DIFF, variant="nope")


def test_non_square_matrix_raises():
    with pytest.raises(ValueError, match="square"):
        metrics.average_performance(np.zeros((2, 3)))


def test_forward_transfer_skips_saturated_reference():
    auc = [0.5, 0.9, 0.3]
    ref = [0.25, 1.0, 0.5]
    # FT_0 = (0.5 - 0.25) / (1 - 0.25) = 0.25 / 0.75 = 1/3
    # FT_1: 1 - 1.0 = 0 <= 0 -> skipped (nan)
    # FT_2 = (0.3 - 0.5) / (1 - 0.5) = -0.2 / 0.5 = -0.4
    per_task = metrics.per_task_forward_transfer(auc, ref)
    assert per_task[0] == pytest.approx(1 / 3)
    assert math.isnan(per_task[1])
    assert per_task[2] == pytest.approx(-0.4)
    # FT = (1/3 - 0.4) / 2 = (-0.0666...) / 2 = -0.0333...
    assert metrics.forward_transfer(auc, ref) == pytest.approx(-1 / 30)


def test_forward_transfer_all_skipped_and_score_max():
    assert math.isnan(metrics.forward_transfer([0.4, 0.9], [1.0, 1.0]))
    # score_max 100: (60 - 20) / (100 - 20) = 40 / 80 = 0.5
    assert metrics.forward_transfer([60.0], [20.0], score_max=100.0) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        metrics.forward_transfer([0.1, 0.2], [0.1])


CURVES = {
    #              phase 0 .................   phase 1 ...............
    "phase": [0, 0, 0, 0, 0, 0, 1, 1, 1, 1],
    "step_in_task": [0, 0, 50, 50, 100, 100, 0, 0, 50, 50],
    "global_step": [0, 0, 50, 50, 100, 100, 100, 100, 150, 150],
    "eval_task": [0, 1, 0, 1, 0, 1, 0, 1, 0, 1],
    "score": [0.0, 0.9, 0.2, 0.9, 0.4, 0.9, 1.0, 0.3, 1.0, 0.5],
}


def test_task_auc_uses_own_phase_only():
    # task 0: phase 0, eval_task 0 -> 0.0, 0.2, 0.4 -> mean 0.6 / 3 = 0.2
    #         (the 0.9s are task 1 evaluated in phase 0, the 1.0s task 0 in phase 1)
    # task 1: phase 1, eval_task 1 -> 0.3, 0.5 -> mean 0.4
    # task 2: no points -> nan
    for curves in (CURVES, pd.DataFrame(CURVES)):
        assert metrics.task_auc(curves, 0) == pytest.approx(0.2)
        assert metrics.task_auc(curves, 1) == pytest.approx(0.4)
        assert math.isnan(metrics.task_auc(curves, 2))
    empty = pd.DataFrame(columns=["phase", "step_in_task", "global_step", "eval_task", "score"])
    assert math.isnan(metrics.task_auc(empty, 0))


def test_summarize_run_keys_and_values():
    last = R_DIFF[:2, :2]  # [[0.2, 0.0], [0.9, 0.6]]
    best = np.array([[0.4, 0.0], [0.9, 0.7]])
    reference = dict(CURVES, score=[0.1, 0.0, 0.1, 0.0, 0.1, 0.0, 0.0, 0.6, 0.0, 0.6])
    out = metrics.summarize_run(last, best, CURVES, reference_curves=reference)
    # last: AP = (0.9 + 0.6) / 2 = 0.75 ; F = 0.2 - 0.9 = -0.7 ; F_max = max(0.2) - 0.9 = -0.7
    #       BWT = 0.9 - 0.2 = 0.7
    assert out["average_performance"] == pytest.approx(0.75)
    assert out["forgetting"] == pytest.approx(-0.7)
    assert out["forgetting_max"] == pytest.approx(-0.7)
    assert out["backward_transfer"] == pytest.approx(0.7)
    # best: AP = (0.9 + 0.7) / 2 = 0.8 ; F = 0.4 - 0.9 = -0.5
    assert out["best_average_performance"] == pytest.approx(0.8)
    assert out["best_forgetting"] == pytest.approx(-0.5)
    assert out["best_forgetting_max"] == pytest.approx(-0.5)
    assert out["best_backward_transfer"] == pytest.approx(0.5)
    # AUC = [0.2, 0.4], AUC^b = [0.1, 0.6]
    # FT_0 = (0.2 - 0.1) / 0.9 = 0.1111... ; FT_1 = (0.4 - 0.6) / 0.4 = -0.5
    # FT = (0.1111 - 0.5) / 2 = -0.19444...
    assert out["forward_transfer"] == pytest.approx((1 / 9 - 0.5) / 2)
    assert "best_forward_transfer" not in out
    no_ref = metrics.summarize_run(last, best, CURVES)
    assert math.isnan(no_ref["forward_transfer"])
    # precomputed reference AUCs: FT_0 = (0.2 - 0.0) / 1 = 0.2 ; FT_1 = (0.4 - 0.2) / 0.8 = 0.25
    precomputed = metrics.summarize_run(last, best, CURVES, reference_auc=[0.0, 0.2])
    assert precomputed["forward_transfer"] == pytest.approx(0.225)


def test_mean_std():
    # [0.2, 0.4] (nan dropped): mean 0.3, std = sqrt((0.1^2 + 0.1^2) / 1) = sqrt(0.02)
    mean, std = metrics.mean_std([0.2, 0.4, float("nan")])
    assert mean == pytest.approx(0.3)
    assert std == pytest.approx(0.1414213562)
    assert metrics.mean_std([0.7]) == (pytest.approx(0.7), 0.0)
    for values in ([], [float("nan")]):
        mean, std = metrics.mean_std(values)
        assert math.isnan(mean) and math.isnan(std)
