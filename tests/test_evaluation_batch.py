"""Evaluation of all tasks in one batched call per env step (methods with one network for
every task): each task keeps its own noise stream, so its actions, episodes and scores are
those of a task-by-task evaluation; masked or per-task-network methods are never batched."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.methods.catalog import create_method
from corl_bench.protocol.evaluator import Evaluator
from corl_bench.seeding import RowStreams


def _method(name, sequence, preset="smoke"):
    return create_method(resolve_config(name, sequence, preset), sequence, 0, "cpu")


def _short(sequence, steps=15):
    return dataclasses.replace(
        sequence, tasks=tuple(dataclasses.replace(t, episode_length=steps) for t in sequence.tasks)
    )


def test_row_streams_draw_what_each_generator_draws_for_its_rows_alone():
    streams = RowStreams(
        [(torch.Generator().manual_seed(1), 2), (torch.Generator().manual_seed(2), 3)]
    )
    first, second = streams.randn((5, 4, 3)), streams.randn((5, 4, 3))
    for seed, rows, part in [(1, slice(0, 2), 2), (2, slice(2, 5), 3)]:
        alone = torch.Generator().manual_seed(seed)
        assert torch.equal(first[rows], torch.randn((part, 4, 3), generator=alone))
        assert torch.equal(second[rows], torch.randn((part, 4, 3), generator=alone))
    with pytest.raises(ValueError, match="5 rows"):
        streams.randn((10, 4, 3))  # e.g. the guidance halves: never drawn from a stream
    # rows repeated in place (cugro's candidate actions per state): each group's block grows
    expanded = RowStreams(
        [(torch.Generator().manual_seed(1), 2), (torch.Generator().manual_seed(2), 3)]
    ).expanded(4)
    draws = expanded.randn((20, 3))
    for seed, rows in [(1, slice(0, 8)), (2, slice(8, 20))]:
        alone = torch.Generator().manual_seed(seed)
        assert torch.equal(draws[rows], torch.randn((rows.stop - rows.start, 3), generator=alone))


@pytest.mark.parametrize(
    "name, together",
    [
        ("ewc", True),
        ("finetune", True),
        ("vqcd", False),
        ("packnet", False),
        ("separate", False),
        ("l2m", False),
    ],
)
def test_only_methods_with_one_network_for_every_task_act_on_several_tasks(cw3, name, together):
    assert _method(name, cw3).acts_on_tasks is together


def test_act_tasks_gives_each_task_the_actions_of_its_own_call(cw3):
    method = _method("ewc", cw3)  # the shared diffuser learner (DDIM eta 1: noise at every step)
    rng = np.random.default_rng(0)
    groups = [(rng.standard_normal((2, t.obs_dim)), t.index) for t in cw3.tasks]
    for _ in range(2):  # a second step continues every task's stream
        for _, task_id in groups:
            method.begin_episodes(2, task_id)
        together = method.act_tasks(groups)
        method.end_episodes()
        alone = []
        for observations, task_id in groups:
            method.begin_episodes(2, task_id)
            alone.append(method.act(observations, task_id))
            method.end_episodes()
        for a, b in zip(together, alone):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ["ewc", "vqcd", "cugro"])
def test_an_evaluation_together_scores_as_one_task_after_the_other(cw3, name):
    sequence = _short(cw3)
    method = _method(name, sequence)
    scores = {}
    for together in (False, True):
        evaluator = Evaluator(sequence, episodes=3, num_envs=2, run_seed=0)
        evaluator.together = together
        scores[together] = [
            evaluator.evaluate(method) for _ in range(2)
        ]  # the same twice: fresh streams
        steps = evaluator.env_steps
        evaluator.close()
        assert steps == 2 * len(sequence.tasks) * 3 * 15
    for by_task, batched in zip(scores[False], scores[True]):
        for a, b in zip(by_task, batched):
            assert a.episodes == b.episodes
            assert a.lengths == b.lengths == (15, 15, 15)  # each episode's steps, seed order
            assert a.mean_return == pytest.approx(b.mean_return, rel=1e-6, abs=1e-6)


def test_sampling_bounds_clip_each_row_by_its_own_task_in_a_mixed_batch():
    from corl_bench.methods.learners.diffuser import DiffuserLearner

    learner = DiffuserLearner(3, 2, 3, {"dim": 8, "clip_denoised": "data", "horizon": 8})
    learner.data_low[0], learner.data_high[0] = (
        torch.tensor([-1.0, -2.0, -3.0]),
        torch.tensor([1.0, 2.0, 3.0]),
    )
    learner.data_low[1], learner.data_high[1] = (
        torch.tensor([-5.0, 0.0, 0.0]),
        torch.tensor([0.0, 5.0, 1.0]),
    )
    low, high = learner.sampling_bounds(torch.tensor([0, 2, 1]), 3)  # task 2 never trained
    alone = [learner.sampling_bounds(torch.tensor([t]), 1) for t in (0, 2, 1)]
    for row, (a_low, a_high) in enumerate(alone):
        assert torch.equal(low[row], a_low[0]) and torch.equal(high[row], a_high[0])
    assert torch.equal(low[1, 0], torch.tensor([-5.0, -2.0, -3.0]))  # the untrained task: the union
