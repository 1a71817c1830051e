"""VQ-CD invariants on tiny synthetic data (no env rollouts): masks, QSA, inverse dynamics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.data.dataset import OfflineDataset
from corl_bench.methods.catalog import create_method
from corl_bench.protocol.guard import TaskData
from corl_bench.sequences import get_sequence

SMOKE = [
    "run.steps_per_task=6",
    "alignment.steps=5",
    "alignment.batch_size=16",
    "learner.batch_size=8",
    "learner.ema_start=2",
    "learner.ema_every=1",
]


def _synthetic(task, episodes=3, length=12, seed=0):
    rng = np.random.default_rng(seed + task.index)
    return OfflineDataset.from_episodes(
        [
            {
                "observations": rng.standard_normal((length + 1, task.obs_dim)),
                "actions": rng.uniform(-1, 1, (length, task.act_dim)),
                "rewards": rng.standard_normal(length),
                "terminations": [False] * length,
                "truncations": [False] * (length - 1) + [True],
            }
            for _ in range(episodes)
        ]
    )


def _method(sequence_name, extra=()):
    sequence = get_sequence(sequence_name)
    config = resolve_config("vqcd", sequence, "smoke", [*SMOKE, *extra])
    return sequence, create_method(config, sequence, seed=0)


def _learn(method, sequence, index, data):
    task = sequence.tasks[index]
    handle = TaskData([task], [data[index]], index)
    method.learn_task(task, handle)
    handle.revoke()


def _kernels(method):
    masks = method.strategy.masks
    return [o.detach().clone() for n in range(len(masks.networks)) for o in masks.assembled(n)]


def _obs(task, seed=5):
    return np.random.default_rng(seed).standard_normal((3, task.obs_dim)).astype(np.float32)


def _run_d4rl(inverse_dynamics):
    """VQ-CD on d4rl-m's three spaces (QSA active), recording state after each task."""
    torch.set_num_threads(1)
    sequence, method = _method("d4rl-m", [f"strategy.inverse_dynamics={inverse_dynamics}"])
    data = [_synthetic(t) for t in sequence.tasks]
    record = []
    for index in range(3):
        _learn(method, sequence, index, data)
        record.append(
            {
                "kernels": _kernels(method),
                # as the evaluator does: every task acts, trained or not
                "actions": [method.act(_obs(t), t.index) for t in sequence.tasks],
                "qsa": [
                    {k: v.clone() for k, v in method.alignment.qsa.tasks[j].state_dict().items()}
                    for j in range(index + 1)
                ],
                "owner": [o.clone() for o in method.strategy.masks.owner],
            }
        )
    return sequence, method, record


@pytest.fixture(scope="module")
def d4rl_run():
    """Inverse dynamics per task: nothing a task uses is touched by later tasks."""
    return _run_d4rl("per_task")


def test_masks_of_different_tasks_are_disjoint(d4rl_run):
    _, method, _ = d4rl_run
    for owner in method.strategy.masks.owner:
        counts = torch.bincount(owner.view(-1).long() + 1, minlength=4)[1:]
        assert (
            counts > 0
        ).all()  # every task owns positions in every layer, and each position one task


def test_earlier_tasks_kernel_weights_are_bit_identical_after_later_tasks(d4rl_run):
    _, method, record = d4rl_run
    owners = method.strategy.masks.owner * len(method.strategy.masks.networks)
    for k in range(2):
        for before, after, owner in zip(record[k]["kernels"], record[2]["kernels"], owners):
            earlier = (owner >= 0) & (owner <= k)
            assert torch.equal(before[earlier], after[earlier])


def test_every_task_trains_its_own_kernel_positions(d4rl_run):
    """Each task moves its positions in every layer of both networks, the last task too
    (the evaluation acts for it before it trains, with no positions yet: its positions must
    still become live when it is assigned)."""
    _, method, record = d4rl_run
    owners = method.strategy.masks.owner * len(method.strategy.masks.networks)
    for k in (1, 2):
        for before, after, owner in zip(record[k - 1]["kernels"], record[k]["kernels"], owners):
            mine = owner == k
            assert not torch.equal(before[mine], after[mine])


def test_the_assembled_model_acts_as_the_model_right_after_each_task(d4rl_run):
    sequence, method, record = d4rl_run
    for j in range(3):
        now = method.act(_obs(sequence.tasks[j]), j)
        assert now.shape == (3, sequence.tasks[j].act_dim)
        np.testing.assert_array_equal(now, record[j]["actions"][j])


def test_an_evaluation_draws_fresh_noise_each_step_and_the_same_stream_each_time(d4rl_run):
    # one generator per evaluation, seeded by (seed, task): a fixed noise draw at every env
    # step (the old behavior) biased every plan the same way and scored at the random level
    sequence, method, _ = d4rl_run
    observations = _obs(sequence.tasks[0])
    alone = method.act(observations, 0)
    method.begin_episodes(3, 0)
    first, second = method.act(observations, 0), method.act(observations, 0)
    method.end_episodes()
    method.begin_episodes(3, 0)
    again = method.act(observations, 0)
    method.end_episodes()
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(alone, first)  # outside an evaluation: the stream's first draw
    np.testing.assert_array_equal(method.act(observations, 0), alone)


def test_a_shared_inverse_dynamics_model_is_a_source_of_forgetting():
    """The paper's setting: later tasks retrain the inverse dynamics, so task 0's actions move
    although its masked kernels do not (what `inverse_dynamics: per_task` removes)."""
    sequence, method, record = _run_d4rl("shared")
    assert not np.array_equal(method.act(_obs(sequence.tasks[0]), 0), record[0]["actions"][0])


def test_earlier_qsa_modules_are_unchanged(d4rl_run):
    _, method, record = d4rl_run
    for j in range(2):
        for key, value in record[j]["qsa"][j].items():
            assert torch.equal(value, method.alignment.qsa.tasks[j].state_dict()[key])


def test_a_task_reads_only_its_own_kernel_positions(d4rl_run):
    sequence, method, _ = d4rl_run
    task = sequence.tasks[0]
    before = method.act(_obs(task), 0)
    masks = method.strategy.masks
    saved = _kernels(method)
    with torch.no_grad():
        for n in range(len(masks.networks)):
            for original, owner in zip(masks.assembled(n), masks.owner):
                original[owner != 0] += 5.0
    masks.activate(0, refresh=True)  # the live weights again from the perturbed kernels
    after = method.act(_obs(task), 0)
    with torch.no_grad():
        for original, value in zip(
            [o for n in range(len(masks.networks)) for o in masks.assembled(n)], saved
        ):
            original.copy_(value)
    masks.activate(0, refresh=True)
    np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(method.act(_obs(task), 0), before)


@pytest.mark.parametrize("mode", ["shared", "per_task", "frozen_after_first"])
def test_inverse_dynamics_options(mode):
    torch.set_num_threads(1)
    sequence, method = _method("cw3", [f"strategy.inverse_dynamics={mode}"])
    assert method.alignment.name == "none"  # QSA is skipped where all tasks share one space
    data = [_synthetic(t) for t in sequence.tasks]
    _learn(method, sequence, 0, data)
    inverse = method.strategy.learner.inverse_dynamics
    after_first = [p.detach().clone() for p in inverse.parameters()]
    _learn(method, sequence, 1, data)
    method.strategy.learner_for(0)  # swap task 0's copies back in
    same = all(torch.equal(a, b) for a, b in zip(after_first, inverse.parameters()))
    assert same == (mode in ("per_task", "frozen_after_first"))


@pytest.mark.parametrize("mode", ["shared", "per_task", "frozen_after_first"])
def test_the_ema_inverse_dynamics_follows_swas_split(mode):
    """With ``learner.ema_inverse_dynamics`` the EMA copy, which acts, keeps task 0's values
    exactly where the online copy does (per_task: swapped back in; frozen_after_first: never
    moved again) and moves with later tasks where the online one is shared."""
    torch.set_num_threads(1)
    sequence, method = _method(
        "cw3", [f"strategy.inverse_dynamics={mode}", "learner.ema_inverse_dynamics=true"]
    )
    data = [_synthetic(t) for t in sequence.tasks]
    _learn(method, sequence, 0, data)
    ema = method.strategy.learner.ema_inverse_dynamics
    after_first = [p.detach().clone() for p in ema.parameters()]
    _learn(method, sequence, 1, data)
    method.strategy.learner_for(0)
    same = all(torch.equal(a, b) for a, b in zip(after_first, ema.parameters()))
    assert same == (mode in ("per_task", "frozen_after_first"))


def test_packnet_refuses_an_ema_inverse_dynamics_it_would_not_prune():
    from corl_bench.errors import UsageError

    with pytest.raises(UsageError, match="packnet prunes the online inverse dynamics"):
        resolve_config(
            "packnet", get_sequence("cw3"), "smoke", ["learner.ema_inverse_dynamics=true"]
        )


def test_parameter_count_is_reported(d4rl_run):
    _, method, _ = d4rl_run
    footprint = method.footprint()
    assert footprint.parameters > footprint.trainable_parameters > 0  # per-task copies are counted


def test_standardized_aligned_states_have_unit_scale_from_their_own_task():
    """alignment.standardize_states: each task's state latents are standardized with its own
    encoded data (fitted in its phase), later tasks leave earlier statistics alone, and a
    checkpoint round trip keeps them."""
    torch.set_num_threads(1)
    sequence, method = _method("d4rl-m", ["alignment.standardize_states=true"])
    data = [_synthetic(t, episodes=6) for t in sequence.tasks]
    _learn(method, sequence, 0, data)
    alignment = method.alignment
    first = alignment.latent_normalizers[0].state_dict()
    aligned = alignment.observations(data[0].observations, 0)
    assert np.allclose(aligned.mean(0), 0.0, atol=1e-4)
    spread = aligned.std(0)
    assert np.all((np.abs(spread - 1.0) < 1e-3) | (spread < 1e-6))  # constant latents stay constant
    _learn(method, sequence, 1, data)
    assert set(alignment.latent_normalizers) == {0, 1}
    for key, value in first.items():
        np.testing.assert_array_equal(value, alignment.latent_normalizers[0].state_dict()[key])
    _, restored = _method("d4rl-m", ["alignment.standardize_states=true"])
    restored.alignment.load_state_dict(alignment.state_dict())
    np.testing.assert_array_equal(
        restored.alignment.observations(data[1].observations[:4], 1),
        alignment.observations(data[1].observations[:4], 1),
    )


@pytest.mark.parametrize(
    "method_name, extra",
    [
        ("vqcd", []),  # z_q / rho
        ("vqcd", ["alignment.standardize_states=true"]),  # standardized latents
        ("vqcd", ["alignment.aligned_states=encoded"]),  # pre-quantization latents
        ("l2", []),  # Gaussian-normalized padded states
    ],
)
def test_clip_denoised_auto_clips_to_the_trained_data_range(method_name, extra):
    # auto = "data" in every aligned space: no scalar bound, per-task ranges tracked instead
    sequence = get_sequence("d4rl-m")
    config = resolve_config(method_name, sequence, "smoke", extra)
    assert config["learner"]["clip_denoised"] == "auto"
    learner = create_method(config, sequence, seed=0).strategy.learner_for(0)
    assert learner.clip_to_data and learner.diffusion.clip_bound == 0.0
    assert learner.data_low.shape == (len(sequence.tasks), learner.obs_dim)
