"""Properties of the core methods, alignment, replay memory and config resolution."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.errors import UsageError
from corl_bench.methods.align import NoAlignment, PadAlignment
from corl_bench.methods.catalog import create_method
from corl_bench.protocol.driver import load_datasets
from corl_bench.protocol.guard import TaskData
from corl_bench.protocol.memory import ReplayMemory
from corl_bench.seeding import EVAL_SEED_BASE, data_episode_seed, eval_episode_seeds
from corl_bench.sequences import get_sequence


def _params(module):
    return [p.detach().clone() for p in module.parameters()]


def _learn(method, sequence, data, index):
    task = sequence.tasks[index]
    handle = TaskData([task], [data[task.name]], index)
    method.learn_task(task, handle)
    handle.revoke()


def test_separate_keeps_each_tasks_model_untouched_by_later_tasks(cw3, cw3_smoke_data):
    data = load_datasets(cw3, cw3_smoke_data)
    method = create_method(resolve_config("separate", cw3, "smoke"), cw3, 0)
    untrained_task1 = _params(method.strategy.learner_for(1))
    _learn(method, cw3, data, 0)
    after_task0 = _params(method.strategy.learner_for(0))
    assert all(
        torch.equal(a, b) for a, b in zip(untrained_task1, _params(method.strategy.learner_for(1)))
    )
    _learn(method, cw3, data, 1)
    assert all(
        torch.equal(a, b) for a, b in zip(after_task0, _params(method.strategy.learner_for(0)))
    )
    assert method.footprint().models == 3


def test_finetune_changes_the_shared_model(cw3, cw3_smoke_data):
    data = load_datasets(cw3, cw3_smoke_data)
    method = create_method(resolve_config("finetune", cw3, "smoke"), cw3, 0)
    _learn(method, cw3, data, 0)
    after_task0 = _params(method.strategy.learner_for(0))
    _learn(method, cw3, data, 1)
    assert not all(
        torch.equal(a, b) for a, b in zip(after_task0, _params(method.strategy.learner_for(0)))
    )


def test_multitask_batches_are_task_balanced(cw3, cw3_smoke_data):
    data = load_datasets(cw3, cw3_smoke_data)
    method = create_method(resolve_config("multitask", cw3, "smoke"), cw3, 0)
    assert method.needs_all_data and method.reference
    handle = TaskData(list(cw3.tasks), [data[t.name] for t in cw3.tasks], phase=0)
    batch = method.strategy.batch(handle, np.random.default_rng(0), 30)
    assert torch.bincount(batch["task"]).tolist() == [10, 10, 10]


def test_pad_alignment_pads_and_masks_and_slices():
    d4rl = get_sequence("d4rl-m")  # hopper 11/3, walker 17/6, halfcheetah 17/6
    pad = PadAlignment(d4rl, {})
    assert (pad.obs_dim, pad.act_dim) == (17, 6)
    obs = pad.observations(np.ones((2, 11)), 0)
    assert obs.shape == (2, 17) and obs[:, 11:].sum() == 0
    actions, mask = pad.actions(np.full((2, 3), 0.5), 0)
    assert actions.shape == (2, 6) and mask.tolist() == [[1, 1, 1, 0, 0, 0]] * 2
    assert pad.decode_actions(np.ones((2, 6)), 0).shape == (2, 3)
    with pytest.raises(UsageError):
        NoAlignment(d4rl, {})


class _Observations:
    """The two things an alignment's fit reads from a task's data handle."""

    def __init__(self, task_index: int, observations: np.ndarray):
        self.task_indices = [task_index]
        self._observations = observations

    def arrays(self, position: int = 0) -> dict:
        return {"observations": self._observations.copy()}


def test_first_task_normalization_keeps_the_first_tasks_statistics_for_every_task():
    d4rl = get_sequence("d4rl-m")  # hopper 11 dims, then walker2d 17
    rng = np.random.default_rng(0)
    hopper = rng.normal(3.0, 2.0, size=(500, 11))
    pad = PadAlignment(d4rl, {"normalize": "first_task"})
    assert not pad.needs_task_id
    pad.fit(d4rl.tasks[0], _Observations(0, hopper))
    pad.fit(d4rl.tasks[1], _Observations(1, rng.normal(-5.0, 9.0, size=(500, 17))))
    mean, std = hopper.mean(axis=0), hopper.std(axis=0)
    walker = rng.normal(size=(4, 17)).astype(np.float32)
    expected = walker.copy()
    expected[:, :11] = (walker[:, :11] - mean) / std  # walker2d's own data changed nothing
    for task_id in (1, None):  # the same with or without the task id
        np.testing.assert_allclose(pad.observations(walker, task_id), expected, rtol=1e-5)
    np.testing.assert_allclose(
        pad.observations(hopper[:3], None)[:, :11], (hopper[:3] - mean) / std, rtol=1e-4
    )


def test_per_task_normalization_needs_the_task_id_and_a_bad_mode_is_one_line():
    d4rl = get_sequence("d4rl-m")
    assert PadAlignment(d4rl, {"normalize": True}).needs_task_id
    assert not PadAlignment(d4rl, {"normalize": False}).needs_task_id
    assert not create_method(resolve_config("l2m", d4rl, "smoke"), d4rl, 0).needs_task_id
    # per-task statistics are picked by the task id, so an l2m that normalizes per task
    # cannot run --task-agnostic (it would act on raw states it never trained on)
    config = resolve_config("l2m", d4rl, "smoke", ["alignment.normalize=true"])
    assert create_method(config, d4rl, 0).needs_task_id
    with pytest.raises(UsageError, match="alignment.normalize must be"):
        PadAlignment(d4rl, {"normalize": "yes"})


def test_padded_action_dimensions_add_nothing_to_the_bc_loss():
    d4rl = get_sequence("d4rl-m")
    config = resolve_config("finetune", d4rl, "smoke")
    method = create_method(config, d4rl, 0)
    learner = method.strategy.learner_for(0)
    pad = method.alignment
    actions, mask = pad.actions(np.zeros((4, 3), dtype=np.float32), 0)
    batch = {
        "observations": torch.as_tensor(pad.observations(np.zeros((4, 11)), 0)),
        "actions": torch.as_tensor(actions),
        "action_mask": torch.as_tensor(mask),
        "task": torch.zeros(4, dtype=torch.long),
    }
    base = learner.loss(batch)
    batch["actions"][:, 3:] = 100.0  # garbage in the padded dimensions
    assert torch.equal(base, learner.loss(batch))


def test_replay_memory_respects_its_capacity_and_counts_bytes():
    memory = ReplayMemory(capacity=50, seed=0)
    for start in range(0, 500, 100):
        memory.add({"x": np.arange(start, start + 100, dtype=np.float32)[:, None]})
    assert len(memory) == 50
    assert memory.nbytes == 50 * 4
    sample = memory.sample(20, np.random.default_rng(0))["x"]
    assert sample.shape == (20, 1)
    # reservoir sampling keeps items from every stretch of the stream, not only the first
    kept = np.concatenate([memory.sample(200, np.random.default_rng(1))["x"].ravel()])
    assert kept.max() >= 400 and kept.min() < 100
    with pytest.raises(ValueError):
        ReplayMemory(capacity=0)


def test_replay_memory_checkpoints_one_array_per_column_and_comes_back_the_same():
    """A checkpoint of the memory holds each column stacked (one tensor per key, not one per
    row and key: those made checkpoints of ~10^5 tensors), and restores the same memory;
    a checkpoint written with a list of rows per column still loads."""
    from corl_bench import checkpoint

    memory = ReplayMemory(capacity=30, seed=0)
    for start in range(0, 90, 45):
        memory.add(
            {
                "x": np.arange(start, start + 45, dtype=np.float32)[:, None].repeat(3, 1),
                "t": np.arange(start, start + 45),
            }
        )
    state = memory.state_dict()
    assert {k: v.shape for k, v in state["store"].items()} == {"x": (30, 3), "t": (30,)}
    restored = ReplayMemory(capacity=30, seed=5)
    restored.load_state_dict(checkpoint.decode(checkpoint.encode(state)))
    old_format = ReplayMemory(capacity=30, seed=5)
    old_format.load_state_dict({**state, "store": {k: list(v) for k, v in state["store"].items()}})
    for other in (restored, old_format):
        assert len(other) == len(memory) and other.nbytes == memory.nbytes
        for key, column in memory.sample(40, np.random.default_rng(2)).items():
            np.testing.assert_array_equal(other.sample(40, np.random.default_rng(2))[key], column)
        other.add({"x": np.ones((10, 3), np.float32), "t": np.ones(10, int)})
    memory.add({"x": np.ones((10, 3), np.float32), "t": np.ones(10, int)})
    np.testing.assert_array_equal(
        restored.state_dict()["store"]["x"], memory.state_dict()["store"]["x"]
    )


def test_config_resolution_order(cw3):
    card = resolve_config("finetune", cw3, "quick")
    assert card["learner"]["lr"] == 1e-3 and card["learner"]["hidden"] == [256] * 4
    smoke = resolve_config("finetune", cw3, "smoke")
    assert smoke["learner"]["hidden"] == [32] * 4  # the preset scales the width, not the depth
    assert smoke["run"]["steps_per_task"] == 20
    user = resolve_config("finetune", cw3, "smoke", ["learner.lr=3e-4", "run.steps_per_task=7"])
    assert user["learner"]["lr"] == 3e-4 and user["run"]["steps_per_task"] == 7
    assert user["provenance"]["set"] == {"learner.lr": 3e-4, "run.steps_per_task": 7}


def test_seed_streams_are_disjoint():
    data_seeds = {data_episode_seed(b, e) for b in range(3) for e in range(1000)}
    eval_seeds = {s for r in range(3) for t in range(20) for s in eval_episode_seeds(r, t, 10)}
    assert not data_seeds & eval_seeds
    assert min(eval_seeds) >= EVAL_SEED_BASE
    assert len(eval_seeds) == 3 * 20 * 10


def test_gradient_accumulation_sums_the_batches_of_one_update(cw3, cw3_smoke_data):
    """learner.gradient_accumulate_every = 2 (Decision Diffuser / CoD): one optimizer update
    from the gradient of two batches, the same gradient as one update on both batches at once."""
    data = load_datasets(cw3, cw3_smoke_data)
    task = cw3.tasks[0]
    handle = TaskData([task], [data[task.name]], 0)
    probe = create_method(resolve_config("finetune", cw3, "smoke"), cw3, 0)
    rng = np.random.default_rng(0)
    halves = [probe.aligned_batch(handle, rng, 16, 0) for _ in range(2)]
    joined = {k: torch.cat([halves[0][k], halves[1][k]]) for k in halves[0]}

    def gradient(accumulate: int, batches: list) -> list:
        config = resolve_config("finetune", cw3, "smoke")
        config["learner"]["gradient_accumulate_every"] = accumulate  # the BC card has no such key
        method = create_method(config, cw3, 0)
        method.begin_task(task, handle)
        feed, seen = iter(batches), []
        method.strategy.batch = lambda data, rng, size: next(feed)
        method.strategy.after_backward = lambda learner: seen.extend(
            p.grad.detach().clone() for p in learner.parameters()
        )
        method.train_steps(1)
        assert next(feed, None) is None  # every batch was used
        return seen

    accumulated, together = gradient(2, halves), gradient(1, [joined])
    assert len(accumulated) == len(together)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(accumulated, together))
