"""Regularization, replay and A-GEM: the properties their papers rely on, and every named
baseline and variant (generative replay included) learning two tasks on tiny synthetic data
(no env)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.data.dataset import OfflineDataset
from corl_bench.methods.catalog import create_method, method_names
from corl_bench.methods.strategies.replay import project_gradient
from corl_bench.protocol.guard import TaskData
from corl_bench.sequences import get_sequence

TINY = ["run.steps_per_task=3", "learner.batch_size=8"]
FISHER = ["strategy.fisher_batches=2", "strategy.fisher_batch_size=4"]


def synthetic(task, seed=0):
    rng = np.random.default_rng(seed + task.index)
    return OfflineDataset.from_episodes(
        [
            {
                "observations": rng.standard_normal((13, task.obs_dim)),
                "actions": rng.uniform(-1, 1, (12, task.act_dim)),
                "rewards": rng.standard_normal(12),
                "terminations": [False] * 12,
                "truncations": [False] * 11 + [True],
            }
            for _ in range(2)
        ]
    )


def learn(method, sequence, index):
    task = sequence.tasks[index]
    if (
        method.needs_all_data
    ):  # a reference (multitask-vq) gets every task's data, as the driver gives it
        handle = TaskData(list(sequence.tasks), [synthetic(t) for t in sequence.tasks], index)
    else:
        handle = TaskData([task], [synthetic(task)], index)
    method.learn_task(task, handle)
    handle.revoke()


@pytest.mark.parametrize("name", ["ewc-bc", "l2-bc", "mas-bc"])
def test_penalty_is_zero_at_the_anchor_and_grows_away_from_it(name, cw3):
    torch.set_num_threads(1)
    extra = [] if name == "l2-bc" else FISHER  # l2's importance is 1: no batches to draw
    method = create_method(resolve_config(name, cw3, "smoke", TINY + extra), cw3, seed=0)
    learner = method.strategy.learner
    assert method.strategy.penalty(learner) == 0.0  # no anchor before the first task ends
    learn(method, cw3, 0)
    assert float(method.strategy.penalty(learner).detach()) == 0.0
    previous = 0.0
    for scale in (1e-3, 1e-2, 1e-1):
        with torch.no_grad():
            moved = [p.detach().clone() for p in learner.parameters()]
            for p in learner.parameters():
                p.add_(scale)
        now = float(method.strategy.penalty(learner).detach())
        with torch.no_grad():
            for p, value in zip(learner.parameters(), moved):
                p.copy_(value)
        assert now > previous
        previous = now


def test_agem_projection_never_conflicts_with_the_reference():
    rng = torch.Generator().manual_seed(0)
    for _ in range(20):
        grads = [torch.randn(5, 3, generator=rng), torch.randn(4, generator=rng)]
        reference = [torch.randn(5, 3, generator=rng), torch.randn(4, generator=rng)]
        projected = project_gradient(grads, reference)
        dot = sum((g * r).sum() for g, r in zip(projected, reference))
        assert dot >= -1e-5
        if sum((g * r).sum() for g, r in zip(grads, reference)) >= 0:
            assert all(torch.equal(g, p) for g, p in zip(grads, projected))


@pytest.mark.parametrize(
    "name, assignments, expected",
    [
        ("agem-bc", [], 8),
        ("agem-bc", ["strategy.reference_batch_size=5"], 5),
        ("agem", ["learner.gradient_accumulate_every=2"], 16),
        ("agem", ["learner.gradient_accumulate_every=2", "strategy.reference_batch_size=5"], 5),
    ],
)
def test_agem_reference_batch_is_the_updates_rows_unless_set(cw3, name, assignments, expected):
    """The card follows Continual World's 1:1: the reference gradient averages as many
    memory rows as the update's own gradient averages current rows (the learner's batch of
    8, times the batches a diffuser accumulates into one update)."""
    torch.set_num_threads(1)
    method = create_method(resolve_config(name, cw3, "smoke", [*TINY, *assignments]), cw3, seed=0)
    set_size = any(a.startswith("strategy.reference_batch_size") for a in assignments)
    assert method.config["strategy"]["reference_batch_size"] == (5 if set_size else None)
    learn(method, cw3, 0)
    drawn = []
    original = method.strategy.memory_batch
    method.strategy.memory_batch = lambda size: drawn.append(size) or original(size)
    method.begin_task(cw3.tasks[1], TaskData([cw3.tasks[1]], [synthetic(cw3.tasks[1])], 1))
    method.train_steps(2)
    assert drawn == [expected, expected]


def test_replay_memory_stays_within_capacity_and_mixes_in_the_ratio(cw3):
    torch.set_num_threads(1)
    config = resolve_config(
        "replay-bc",
        cw3,
        "smoke",
        [
            *TINY,
            "strategy.capacity=30",
            "strategy.samples_per_task=25",
            "strategy.replay_ratio=0.25",
        ],
    )
    method = create_method(config, cw3, seed=0)
    for index in range(2):
        learn(method, cw3, index)
        assert len(method.strategy.memory) == min(30, 25 * (index + 1))
    footprint = method.footprint()
    assert footprint.retained_samples == 30 and footprint.retained_bytes > 0
    task = cw3.tasks[2]
    handle = TaskData([task], [synthetic(task)], 2)
    batch = method.strategy.batch(handle, np.random.default_rng(0), 16)
    assert batch["task"].tolist().count(2) == 12  # 0.25 of 16 replayed, from tasks 0 and 1
    assert set(batch["task"].tolist()[12:]) <= {0, 1}


VARIANTS = [
    n
    for n in method_names()
    if n.endswith(("-bc", "-vq"))
    or n
    in (
        "ewc",
        "l2",
        "mas",
        "replay",
        "agem",
        "packnet",
        "dgr",
        "t-dgr",
        "cugro",
        "cugro-bc-distill",
    )
]


@pytest.mark.parametrize("name", VARIANTS)
def test_every_named_variant_learns_two_tasks(name):
    torch.set_num_threads(1)
    sequence = get_sequence("d4rl-m")  # different spaces: padding and QSA both do real work
    extra = ["alignment.steps=3", "alignment.batch_size=8"] if name.endswith("-vq") else []
    extra += FISHER if name.split("-")[0] in ("ewc", "mas") else []
    method = create_method(
        resolve_config(name, sequence, "smoke", [*TINY, *extra]), sequence, seed=0
    )
    for index in range(2):
        learn(method, sequence, index)
    observations = np.zeros((2, sequence.tasks[1].obs_dim), dtype=np.float32)
    actions = method.act(observations, 1)
    assert actions.shape == (2, sequence.tasks[1].act_dim) and np.all(np.abs(actions) <= 1.0 + 1e-6)


def test_packnet_frees_and_freezes_the_documented_fractions(cw3):
    torch.set_num_threads(1)
    method = create_method(
        resolve_config("packnet-bc", cw3, "smoke", TINY + ["strategy.retrain_steps=2"]), cw3, seed=0
    )
    strategy = method.strategy
    total = sum(o.numel() for o in strategy.owner)
    observations = np.random.default_rng(3).standard_normal((4, 39)).astype(np.float32)
    frozen, actions = None, None
    for index in range(3):
        learn(method, cw3, index)
        owned = [sum(int((o == t).sum()) for o in strategy.owner) for t in range(3)]
        if index == 0:  # 2 tasks left: prune 2/3 of the free weights, keep 1/3
            assert abs(owned[0] / total - 1 / 3) < 0.01
            frozen = [
                (w.detach().clone(), o == 0)
                for w, o in zip(strategy._weights(strategy.owned), strategy.owner)
            ]
            actions = method.act(observations, 0)
        if index == 1:  # 1 task left: half of the remaining free weights
            assert abs(owned[1] / total - 1 / 3) < 0.01
    assert sum(int((o == -1).sum()) for o in strategy.owner) == 0  # the last task keeps the rest
    for (before, mine), after in zip(frozen, strategy._weights(strategy.owned)):
        assert torch.equal(before[mine], after.detach()[mine])
    np.testing.assert_array_equal(actions, method.act(observations, 0))


@pytest.mark.parametrize("reset", [True, False])
def test_packnet_resets_the_optimizer_at_a_task_start_only_when_its_card_says(cw3, reset):
    """``strategy.reset_optimizer`` (CW: reset_optimizer_on_task_change): with false the
    optimizer of the first task's training carries into the second task's; the resets
    around the retraining phase (CW's) happen either way."""
    torch.set_num_threads(1)
    method = create_method(
        resolve_config(
            "packnet-bc",
            cw3,
            "smoke",
            TINY + ["strategy.retrain_steps=0", f"strategy.reset_optimizer={str(reset).lower()}"],
        ),
        cw3,
        seed=0,
    )
    learn(method, cw3, 0)
    method.begin_task(cw3.tasks[1], TaskData([cw3.tasks[1]], [synthetic(cw3.tasks[1])], 1))
    moments = [s["exp_avg"] for s in method.optimizer.state.values() if "exp_avg" in s]
    # the BC card resets CW's way (moments zeroed, step count kept) or a fresh Adam: either
    # way no moment survives a reset, and the first task's moments survive no reset
    assert all(bool((m == 0).all()) for m in moments) is reset
    assert reset or moments


def test_every_search_space_names_real_config_keys_with_valid_ranges(cw3):
    from corl_bench.config import load_card
    from corl_bench.tuning import tunable_methods

    names = tunable_methods()
    assert {"dgr", "t-dgr", "cugro", "dgr-bc", "cugro-vq"} <= set(names)
    for name in names:
        space = load_card(name)["search_space"]
        for key, spec in space.items():
            value = spec["choices"][0] if spec.get("type") == "categorical" else spec["low"]
            if spec.get("type") != "categorical":
                assert float(spec["low"]) < float(spec["high"]), (name, key)
            resolve_config(name, cw3, "smoke", [f"{key}={value}"])  # an unknown key is a UsageError
