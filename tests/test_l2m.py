"""L2M parts: the action tokenizer, the ``dt`` learner and the ``modulation_pool`` strategy.

Tiny models on synthetic segments (hidden 32, 2 layers, 2 heads, context 3; pool 4, rank
2; observations of width 5; 3 real action dimensions padded to 4). Two clearly different
tasks: states ~ N(+3, 1) and ~ N(-3, 1).
"""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from corl_bench.config import resolve_config
from corl_bench.methods.catalog import create_method
from corl_bench.methods.learners.dt import DecisionTransformerLearner, LoRALinear
from corl_bench.methods.strategies.modulation_pool import ModulationPool
from corl_bench.methods.tokenizer import ActionTokenizer
from corl_bench.sequences import get_sequence

os.environ.setdefault("CORL_BENCH_THREADS", "1")
torch.set_num_threads(1)

OBS, ACT, TASK_ACT, CONTEXT = 5, 4, 3, 3
TINY = {
    "hidden": 32,
    "layers": 2,
    "heads": 2,
    "context": CONTEXT,
    "dropout": 0.0,
    "lr": 3e-3,
    "batch_size": 64,
    "max_episode_length": 50,
}
POOL = {"pool_size": 4, "rank": 2}
MEANS = {0: 3.0, 1: -3.0}


def make_batch(task_id: int, batch: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Left-padded segments like TaskData.sample_segments after the pad alignment."""
    weights = torch.randn(TASK_ACT, OBS, generator=torch.Generator().manual_seed(100 + task_id))
    observations = torch.randn(batch, CONTEXT, OBS, generator=generator) + MEANS[task_id]
    actions = torch.zeros(batch, CONTEXT, ACT)
    actions[..., :TASK_ACT] = torch.tanh(0.3 * observations @ weights.t())
    actions[..., TASK_ACT:] = (
        torch.rand(batch, CONTEXT, ACT - TASK_ACT, generator=generator) * 2 - 1
    )
    padded = torch.randint(0, CONTEXT, (batch,), generator=generator)
    mask = torch.arange(CONTEXT)[None, :] >= padded[:, None]
    start = torch.randint(0, 40, (batch,), generator=generator)
    timesteps = (start[:, None] + torch.arange(CONTEXT)[None, :] - padded[:, None]).clamp_min(0)
    rewards = torch.rand(batch, CONTEXT, generator=generator)
    returns = torch.rand(batch, CONTEXT, generator=generator) * 10
    action_mask = torch.zeros(batch, CONTEXT, ACT)
    action_mask[..., :TASK_ACT] = 1.0
    action_mask = action_mask * mask[..., None]
    zero = ~mask
    observations[zero], actions[zero], rewards[zero], returns[zero] = 0.0, 0.0, 0.0, 0.0
    timesteps[zero] = 0
    return {
        "observations": observations,
        "actions": actions,
        "action_mask": action_mask,
        "rewards": rewards,
        "returns_to_go": returns,
        "timesteps": timesteps.long(),
        "mask": mask,
        "task": torch.full((batch,), task_id, dtype=torch.long),
    }


def eval_segment(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """What the harness passes at evaluation: no action mask, the last step's action and
    reward unknown (zeros)."""
    segment = {k: v.clone() for k, v in batch.items() if k != "action_mask"}
    segment["actions"][:, -1] = 0.0
    segment["rewards"][:, -1] = 0.0
    return segment


class FakeMethod:
    """What a Strategy reads from its ComposedMethod."""

    def __init__(self, learner_config: dict, num_tasks: int = 2, seed: int = 0):
        self.seed = seed
        self.learner_config = learner_config
        self.optimizer = None
        self.sequence = SimpleNamespace(
            tasks=[SimpleNamespace(index=i, name=f"task{i}") for i in range(num_tasks)]
        )

    def new_learner(self, key: int):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed * 1_000_003 + key)
            return DecisionTransformerLearner(
                OBS, ACT, len(self.sequence.tasks), self.learner_config
            )

    def reset_optimizer(self, learner) -> None:
        self.optimizer = torch.optim.Adam(learner.parameters(), lr=1e-3)


def train_task(
    method: FakeMethod, strategy: ModulationPool, task_id: int, steps: int, seed: int
) -> None:
    """ComposedMethod.train_steps' loop, driven by hand."""
    task = method.sequence.tasks[task_id]
    generator = torch.Generator().manual_seed(seed)
    strategy.on_task_start(task, None)
    learner = strategy.learner_for(task_id)
    learner.train()
    for _ in range(steps):
        batch = make_batch(task_id, 32, generator)
        loss = learner.loss(batch) + strategy.penalty(learner)
        method.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        strategy.after_backward(learner)
        torch.nn.utils.clip_grad_norm_(learner.parameters(), 0.25)
        method.optimizer.step()
        strategy.after_step(learner)
    strategy.on_task_end(task, None)


def adapter_tensors(learner, index: int) -> list[torch.Tensor]:
    tensors = [learner.selector.keys[index].detach().clone()]
    for layer in learner.lora_layers():
        tensors += [layer.lora_A[index].detach().clone(), layer.lora_B[index].detach().clone()]
    return tensors


def used(strategy: ModulationPool, task_id: int) -> set[int]:
    return {i for i, count in enumerate(strategy.usage[task_id]) if count > 0}


@pytest.fixture(scope="module")
def continual():
    """Task 0 (backbone + pool, first-task mode), then task 1 (pool only)."""
    method = FakeMethod(dict(TINY))
    strategy = ModulationPool(method, dict(POOL))
    strategy.setup()
    learner = strategy.learner
    train_task(method, strategy, 0, steps=50, seed=1)
    after_task0 = {n: p.detach().clone() for n, p in learner.backbone_named_parameters()}
    modulators0 = {i: adapter_tensors(learner, i) for i in used(strategy, 0)}
    train_task(method, strategy, 1, steps=50, seed=2)
    return SimpleNamespace(
        method=method,
        strategy=strategy,
        learner=learner,
        after_task0=after_task0,
        modulators0=modulators0,
    )


# --------------------------------------------------------------------------------------
def test_tokenizer_round_trip_within_one_bin():
    tokenizer = ActionTokenizer()
    assert tokenizer.vocab_size == 65 and tokenizer.pad_token == 64
    actions = torch.cat(
        [torch.rand(10_000) * 2 - 1, torch.tensor([-1.0, 1.0, 0.0, 0.99999, -0.99999])]
    )
    tokens = tokenizer.encode(actions)
    assert tokens.dtype == torch.long and int(tokens.min()) >= 0 and int(tokens.max()) <= 63
    assert torch.all((tokenizer.decode(tokens) - actions).abs() <= 2 / 64 + 1e-6)
    # L2M's rule: floor((a + 1) / (2 / 64)), clamped; lower edge decoding
    assert tokenizer.encode(torch.tensor([-1.0, 1.0, 0.0])).tolist() == [0, 63, 32]
    assert tokenizer.decode(torch.tensor([0, 32, 63])).tolist() == [-1.0, 0.0, 1 - 2 / 64]
    center = ActionTokenizer(decode="center")
    assert torch.all((center.decode(center.encode(actions)) - actions).abs() <= 1 / 64 + 1e-6)
    # decoded values encode back to their own token; masked entries are the pad token
    every = torch.arange(64)
    assert torch.equal(tokenizer.encode(tokenizer.decode(every)), every)
    assert torch.equal(center.encode(center.decode(every)), every)
    masked = tokenizer.encode(torch.zeros(2, 3), mask=torch.tensor([[1, 1, 0], [0, 1, 1]]))
    assert masked.tolist() == [[32, 32, 64], [64, 32, 32]]
    assert tokenizer.decode(torch.tensor([64])).tolist() == [0.0]
    with pytest.raises(ValueError):
        ActionTokenizer(decode="upper")


def test_padded_action_tokens_add_nothing_to_the_loss():
    learner = FakeMethod(dict(TINY)).new_learner(0)
    batch = make_batch(0, 32, torch.Generator().manual_seed(0))
    loss = learner.loss(batch)
    changed = dict(batch)
    noise = torch.rand(batch["actions"].shape, generator=torch.Generator().manual_seed(1)) * 2 - 1
    changed["actions"] = torch.where(batch["action_mask"] > 0, batch["actions"], noise)
    assert not torch.equal(changed["actions"], batch["actions"])
    assert torch.equal(learner.loss(changed), loss)
    # while a real action dimension does count
    real = dict(batch)
    real["actions"] = torch.where(batch["action_mask"] > 0, -batch["actions"], batch["actions"])
    assert not torch.equal(learner.loss(real), loss)


def test_backbone_is_frozen_in_the_continual_phase(continual):
    assert continual.strategy.frozen
    for name, param in continual.learner.backbone_named_parameters():
        assert not param.requires_grad, name
        assert torch.equal(param, continual.after_task0[name]), name
    # ...and the continual phase did train something: task 1's modulator
    adapter = continual.strategy.selection_history[1]
    assert any(layer.lora_B[adapter].abs().sum() > 0 for layer in continual.learner.lora_layers())


def test_earlier_modulators_unchanged_and_tasks_pick_different_ones(continual):
    strategy = continual.strategy
    assert set(strategy.selection_history) == {0, 1}
    assert strategy.selection_history[0] != strategy.selection_history[1]
    assert used(strategy, 0).isdisjoint(used(strategy, 1))  # the count penalty at work
    for index, before in continual.modulators0.items():
        for old, new in zip(before, adapter_tensors(continual.learner, index)):
            assert torch.equal(old, new)


def test_key_matching_picks_each_tasks_modulator_on_held_out_states(continual):
    learner = continual.learner
    learner.eval()
    for task_id in (0, 1):
        segment = eval_segment(
            make_batch(task_id, 200, torch.Generator().manual_seed(50 + task_id))
        )
        picked = learner.select_adapters(segment)
        right = torch.tensor([int(i) in used(continual.strategy, task_id) for i in picked])
        assert right.float().mean() >= 0.95, (task_id, picked.tolist())
        mode = int(torch.mode(picked).values)
        assert mode == continual.strategy.selection_history[task_id]


def _check_argmax_decoding(learner, segment):
    learner.eval()
    actions = learner.predict_segment(segment)
    assert actions.shape == (segment["observations"].shape[0], ACT)
    assert actions.dtype == torch.float32
    assert float(actions.min()) >= -1.0 and float(actions.max()) <= 1.0
    # teacher forcing the predicted tokens reproduces every autoregressive argmax
    tokenizer = learner.tokenizer
    real = learner._eval_action_dims(segment, learner.select_adapters(segment))
    tokens = learner.action_tokens(segment["actions"], real, segment["mask"])
    tokens[:, -1] = learner.action_tokens(actions, real[:, -1], segment["mask"][:, -1])
    with torch.no_grad():
        logits = learner.action_logits(segment, tokens, training=False)
    now = real[:, -1]
    assert torch.equal(logits[:, -1].argmax(-1)[now], tokens[:, -1][now])
    assert torch.equal(actions, tokenizer.decode(tokens[:, -1]))
    return actions, now


def test_predict_segment_is_argmax_decoding(continual):
    segment = eval_segment(make_batch(0, 16, torch.Generator().manual_seed(7)))
    # bare backbone (no pool): every dimension is predicted
    bare = FakeMethod(dict(TINY)).new_learner(3)
    _, now = _check_argmax_decoding(bare, segment)
    assert bool(now.all())
    # with the trained pool: the selected adapter saw 3 real dims, the 4th comes back 0
    actions, now = _check_argmax_decoding(continual.learner, segment)
    assert bool(now[:, :TASK_ACT].all()) and not bool(now[:, TASK_ACT:].any())
    assert torch.all(actions[:, TASK_ACT:] == 0)
    with pytest.raises(NotImplementedError, match="predict_segment"):
        bare.predict(segment["observations"][:, -1], None)


def _first_dim_probabilities(learner, segment):
    """Softmax over the bins of the first action dimension at the segment's last step, as
    ``predict_segment`` computes it (the current step's tokens are the token of 0.0)."""
    real = learner._eval_action_dims(segment, None)
    tokens = learner.action_tokens(segment["actions"], real, segment["mask"])
    tokens[:, -1] = learner.tokenizer.encode(torch.zeros(1)).item()
    with torch.no_grad():
        logits = learner.action_logits(segment, tokens, training=False)
    return logits[:, -1, 0].float().softmax(-1)


def test_sampled_action_tokens_follow_the_models_categorical_and_replay_from_the_stream():
    """``action_selection: sample`` (L2M's stochastic_policy) draws each token from the
    softmax of its logits: over many copies of one history the first dimension's tokens
    have the model's distribution, and the same generator state gives the same actions."""
    learner = FakeMethod({**TINY, "action_selection": "sample"}).new_learner(3)
    learner.eval()
    one = eval_segment(make_batch(0, 1, torch.Generator().manual_seed(7)))
    copies = 6000
    segment = {k: v.expand(copies, *v.shape[1:]).clone() for k, v in one.items()}
    probabilities = _first_dim_probabilities(learner, one)[0]
    actions = learner.predict_segment(segment, generator=torch.Generator().manual_seed(1))
    tokens = learner.tokenizer.encode(actions[:, 0])
    empirical = torch.bincount(tokens, minlength=learner.tokenizer.bins).float() / copies
    assert 0.5 * float((empirical - probabilities).abs().sum()) < 0.06  # total variation
    again = learner.predict_segment(segment, generator=torch.Generator().manual_seed(1))
    assert torch.equal(actions, again)
    other = learner.predict_segment(segment, generator=torch.Generator().manual_seed(2))
    assert not torch.equal(actions, other)


def test_mean_action_selection_acts_with_the_expected_bin_centre():
    """``action_selection: mean``: the first dimension's action is sum_k p_k c_k over the
    bins' centres c_k, and the next dimension is predicted after that value's token."""
    learner = FakeMethod({**TINY, "action_selection": "mean"}).new_learner(3)
    learner.eval()
    segment = eval_segment(make_batch(0, 16, torch.Generator().manual_seed(7)))
    actions = learner.predict_segment(segment)
    probabilities = _first_dim_probabilities(learner, segment)
    expected = (probabilities * learner.tokenizer.centres()).sum(-1)
    assert torch.allclose(actions[:, 0], expected, atol=1e-6)
    assert not torch.equal(
        actions[:, 0], learner.tokenizer.decode(learner.tokenizer.encode(actions[:, 0]))
    )
    # the argmax learner with the same weights decodes to bin values; mean does not
    argmax = FakeMethod(dict(TINY)).new_learner(3)
    argmax.eval()
    assert torch.equal(
        argmax.predict_segment(segment),
        argmax.tokenizer.decode(argmax.tokenizer.encode(argmax.predict_segment(segment))),
    )
    with pytest.raises(ValueError, match="action_selection"):
        FakeMethod({**TINY, "action_selection": "mode"}).new_learner(3)


def _full_logits(learner, segment, tokens, dim):
    """The logits of the current step's dimension ``dim`` from the whole context."""
    hidden = learner._transformer(learner._embed(segment, tokens), segment["mask"].bool())
    return learner.action_head(hidden[:, -1, 1 + dim])


@pytest.mark.parametrize("pool", [False, True])
def test_cached_decoding_gives_the_logits_of_the_whole_context(continual, pool, monkeypatch):
    """Acting puts each token of the context through the blocks once and decodes each
    action dimension from the cached keys and values: every dimension's logits equal the
    whole context's recomputed (left-padded steps, per-sample adapters, a first dimension
    the task lacks), and the actions equal those of the full recomputation."""
    learner = continual.learner if pool else FakeMethod(dict(TINY)).new_learner(3)
    learner.eval()
    segment = eval_segment(make_batch(0, 16, torch.Generator().manual_seed(7)))
    assert not bool(segment["mask"].all())  # some rows start with padded steps
    if pool:  # two tasks' states: the rows pick different adapters
        other = eval_segment(make_batch(1, 16, torch.Generator().manual_seed(8)))
        segment = {k: torch.cat([segment[k], other[k]]) for k in segment}
    index = learner._select(learner.query_embedding(segment), training=False)
    if pool:
        assert len(set(index.tolist())) > 1
    segment = {**segment, "returns_to_go": learner.evaluation_returns(segment, index)}
    real = learner._eval_action_dims(segment, index)
    tokens = learner.action_tokens(segment["actions"], real, segment["mask"])
    tokens[:, -1] = learner.tokenizer.encode(torch.zeros(1)).item()
    with torch.no_grad():
        logits_of = learner._cached_logits(segment, tokens)
        for dim in range(1, ACT):  # dimension 0 skipped, as a task without it would
            cached = logits_of(dim)
            assert torch.allclose(cached, _full_logits(learner, segment, tokens, dim), atol=1e-5)
            tokens[:, -1, dim] = cached.argmax(-1)  # what acting writes before the next one
    segment = eval_segment(make_batch(0, 16, torch.Generator().manual_seed(9)))
    try:
        for rule in ("argmax", "mean", "sample"):
            learner.set_action_selection(rule)
            actions = {}
            for cache in (True, False):
                monkeypatch.setattr(DecisionTransformerLearner, "cache_keys", cache)
                actions[cache] = learner.predict_segment(
                    segment, generator=torch.Generator().manual_seed(1)
                )
            assert torch.allclose(actions[True], actions[False], atol=1e-5), rule
    finally:
        learner.set_action_selection("argmax")


def test_lora_layer_per_sample_adapters_match_a_loop():
    torch.manual_seed(0)
    for source in ("input", "output"):
        layer = LoRALinear(torch.nn.Linear(6, 8), source=source)
        layer.add_adapters(3, rank=2, alpha=4)
        for b in layer.lora_B:
            torch.nn.init.normal_(b)
        x = torch.randn(5, 4, 6)
        index = torch.tensor([2, 0, 2, 1, 0])
        ids, inverse = torch.unique(index, return_inverse=True)
        layer.set_selection(ids.tolist(), inverse)
        batched = layer(x)
        for n in range(5):
            a, b = layer.lora_A[int(index[n])], layer.lora_B[int(index[n])]
            base = layer.base(x[n])
            src = x[n] if source == "input" else base
            assert torch.allclose(batched[n], base + 2.0 * src @ a.t() @ b.t(), atol=1e-5)
        layer.set_selection(None, None)
        assert torch.equal(layer(x), layer.base(x))


def test_scale_width_and_config_defaults():
    scaled = DecisionTransformerLearner.scale_width({"hidden": 768, "heads": 12}, 32)
    assert scaled["hidden"] == 32 and 32 % scaled["heads"] == 0 and scaled["heads"] == 8
    learner = FakeMethod(dict(TINY)).new_learner(0)
    assert learner.config["target_return"] == 1.0 and learner.config["grad_clip"] == 0.25
    assert learner.needs_task_id is False and learner.tokens_per_step == ACT + 3


def test_mlp_activation_is_l2ms_exact_gelu_and_gelu_new_on_request():
    """L2M sets the GPT-2 config's activation_function to gelu (the erf form); gelu_new,
    GPT-2's default tanh form, is an option; another name is refused."""
    x = torch.linspace(-4, 4, 101)
    exact = FakeMethod(dict(TINY)).new_learner(0).blocks[0].mlp.act
    assert torch.allclose(exact(x), x * 0.5 * (1 + torch.erf(x / 2**0.5)), atol=1e-6)
    tanh = FakeMethod({**TINY, "activation": "gelu_new"}).new_learner(0).blocks[0].mlp.act
    cubic = 0.7978845608 * (x + 0.044715 * x**3)
    assert torch.allclose(tanh(x), 0.5 * x * (1 + torch.tanh(cubic)), atol=1e-6)
    assert not torch.allclose(exact(x), tanh(x), atol=1e-5)
    with pytest.raises(ValueError, match="activation"):
        FakeMethod({**TINY, "activation": "relu"}).new_learner(0)


# --------------------------------------------------------------------------------------
class FakeTaskData:
    """The TaskData.sample_segments contract, on raw (unpadded) task spaces."""

    def __init__(self, task_id: int):
        self.task_id = task_id

    def sample_segments(self, batch_size, context, rng, position=0, discount=1.0):
        seed = int(rng.integers(0, 2**31))
        batch = make_batch(self.task_id, batch_size, torch.Generator().manual_seed(seed))
        raw = {k: v.numpy() for k, v in batch.items() if k != "action_mask"}
        raw["observations"] = raw["observations"].astype(np.float32)
        raw["actions"] = raw["actions"][..., :TASK_ACT].astype(np.float32)
        return raw


def test_composed_method_runs_the_pool():
    from corl_bench.methods.composed import ComposedMethod
    from corl_bench.methods.registry import learner_class, strategy_class

    assert (
        learner_class("dt") is DecisionTransformerLearner
        and strategy_class("modulation_pool") is ModulationPool
    )
    tasks = [
        SimpleNamespace(index=i, name=f"task{i}", obs_dim=OBS, act_dim=TASK_ACT) for i in range(2)
    ]
    sequence = SimpleNamespace(
        name="fake", tasks=tasks, max_obs_dim=OBS, max_act_dim=ACT, shared_spaces=True
    )
    config = {
        "method": {
            "name": "l2m",
            "alignment": "pad",
            "learner": "dt",
            "strategy": "modulation_pool",
        },
        "alignment": {},
        "learner": {**TINY, "batch_size": 16, "grad_clip": 0.25},
        "strategy": dict(POOL),
        "run": {"steps_per_task": 3},
    }

    def build():
        return ComposedMethod(sequence, config, seed=0)

    method = build()
    assert method.needs_task_id is False
    for task in tasks:
        method.learn_task(task, FakeTaskData(task.index))
    assert isinstance(method.optimizer, torch.optim.AdamW)
    assert set(method.strategy.selection_history) == {0, 1}

    def rollout(m):
        m.begin_episodes(2, None)
        out = []
        for step in range(4):
            obs = np.full((2, OBS), 3.0 if step % 2 else -3.0, dtype=np.float32)
            actions = m.act(obs, None)
            assert actions.shape == (2, ACT) and np.all(np.abs(actions) <= 1.0)
            m.observe(np.ones(2, dtype=np.float32), np.array([False, step == 2]))
            out.append(actions)
        return np.stack(out)

    first = rollout(method)
    restored = build()
    restored.load_state_dict(method.state_dict())
    assert (
        restored.strategy.frozen
        and restored.strategy.selection_history == method.strategy.selection_history
    )
    np.testing.assert_array_equal(rollout(restored), first)
    footprint = method.footprint()
    assert footprint.parameters == sum(p.numel() for p in method.strategy.learner.parameters())


def test_pretrained_backbone_is_loaded_and_frozen_from_the_first_task(tmp_path):
    from corl_bench.errors import UsageError

    source = FakeMethod(dict(TINY)).new_learner(5).state_dict()
    path = tmp_path / "backbone.pt"
    torch.save(source, path)
    method = FakeMethod(dict(TINY))
    strategy = ModulationPool(
        method, {**POOL, "backbone": "pretrained", "backbone_path": str(path)}
    )
    strategy.setup()
    assert strategy.frozen
    train_task(method, strategy, 0, steps=3, seed=0)
    for name, param in strategy.learner.backbone_named_parameters():
        assert not param.requires_grad and torch.equal(param, source[name]), name
    with pytest.raises(UsageError, match="backbone_path"):
        ModulationPool(method, {"backbone": "pretrained"})
    with pytest.raises(UsageError, match="backbone"):
        ModulationPool(method, {"backbone": "imagenet"})


def test_task_agnostic_evaluation_takes_the_target_of_the_matched_modulator():
    # per-task targets (d4rl-*): with the task id the harness conditions on that task's target
    # (near its data's maximum, not D4RL's expert reference); without it the learner takes
    # the target that came with each sample's matched modulator
    sequence = get_sequence("d4rl-m")
    config = resolve_config("l2m", sequence, "smoke")
    targets = config["learner"]["target_return"]
    assert targets == {"hopper": 3455.5, "walker2d": 2801.0, "halfcheetah": 3552.6}
    method = create_method(config, sequence, seed=0)
    method.begin_episodes(2, 0)
    assert method._history.target_return == pytest.approx(targets["hopper"])
    method.begin_episodes(2, None)
    assert method._history.target_return is None
    method.end_episodes()


def test_each_modulator_brings_the_target_of_the_task_it_learned(continual):
    learner, strategy = continual.learner, continual.strategy
    method = continual.method
    assert (
        strategy.task_target(method.sequence.tasks[0]) == 1.0
    )  # the learner's default: one number
    learner.eval()
    pool = learner.selector
    # the continual fixture trained with one number for every task
    for task_id in (0, 1):
        assert float(pool.targets[strategy.selection_history[task_id]]) == 1.0
    assert torch.isnan(
        pool.targets[
            [i for i in range(POOL["pool_size"]) if all(i not in used(strategy, t) for t in (0, 1))]
        ]
    ).all()
    saved_targets, saved_config = pool.targets.clone(), learner.config
    try:
        _check_matched_targets(learner, strategy, pool)
    finally:
        pool.targets.copy_(saved_targets)
        learner.config = saved_config


def _check_matched_targets(learner, strategy, pool):
    # per-task targets: the task-0 modulator brings 10, the task-1 one 20, an unused one the highest
    pool.targets[strategy.selection_history[0]] = 10.0
    pool.targets[strategy.selection_history[1]] = 20.0
    learner.config = {**learner.config, "target_return": {"task0": 10.0, "task1": 20.0}}
    segment = {
        k: v
        for k, v in eval_segment(make_batch(0, 8, torch.Generator().manual_seed(4))).items()
        if k != "returns_to_go"
    }
    segment["returns_received"] = torch.cumsum(segment["rewards"], dim=1) - segment["rewards"]
    for task_id, target in ((0, 10.0), (1, 20.0)):
        seg = {
            **segment,
            "observations": make_batch(task_id, 8, torch.Generator().manual_seed(4))[
                "observations"
            ],
        }
        index = learner.select_adapters(seg)
        expected = torch.full((8, 1), target)
        rtg = learner.evaluation_returns(seg, index)
        assert torch.allclose(rtg, torch.minimum(expected - seg["returns_received"], expected)), (
            task_id
        )
        assert learner.predict_segment(seg).shape == (8, ACT)
    unused = torch.tensor(
        [i for i in range(POOL["pool_size"]) if torch.isnan(pool.targets[i])][:1] * 8
    )
    if len(unused):
        assert torch.allclose(
            learner.evaluation_returns(segment, unused)[:, 0], torch.full((8,), 20.0)
        )


def test_strategy_records_per_task_targets():
    method = FakeMethod({**TINY, "target_return": {"task0": 7.0, "task1": 9.0}})
    strategy = ModulationPool(method, dict(POOL))
    strategy.setup()
    train_task(method, strategy, 0, steps=5, seed=1)
    train_task(method, strategy, 1, steps=5, seed=2)
    pool = strategy.learner.selector
    assert float(pool.targets[strategy.selection_history[0]]) == 7.0
    assert float(pool.targets[strategy.selection_history[1]]) == 9.0


def test_history_return_to_go_is_l2ms_clipped_rule():
    from corl_bench.methods.history import EpisodeHistory

    history = EpisodeHistory(1, 3, 2, 1, target_return=10.0)
    seen = []
    for reward in (-2.0, 3.0, 4.0):
        history.push_observation(np.zeros((1, 2), dtype=np.float32))
        seen.append(float(history.returns_to_go[0, -1]))
        history.observe(np.array([reward], dtype=np.float32), np.array([False]))
    # min(previous - reward, target): a negative reward never lifts it above the target
    assert seen == [10.0, 10.0, 7.0]
    assert history.returns_received[0].tolist() == [0.0, -2.0, 1.0]
    blind = EpisodeHistory(1, 3, 2, 1, target_return=None)
    blind.push_observation(np.zeros((1, 2), dtype=np.float32))
    blind.observe(np.array([5.0], dtype=np.float32), np.array([False]))
    blind.push_observation(np.zeros((1, 2), dtype=np.float32))
    assert blind.returns_received[0, -1] == 5.0


def test_padded_action_dims_get_the_token_of_zero_and_padded_steps_the_pad_token():
    learner = FakeMethod(dict(TINY)).new_learner(0)
    batch = make_batch(0, 16, torch.Generator().manual_seed(5))
    seen = []
    hook = learner.embed_action.register_forward_hook(
        lambda module, args, out: seen.append(args[0].clone())
    )
    learner.loss(batch)
    hook.remove()
    tokens = seen[0]
    tokenizer = learner.tokenizer
    step = batch["mask"].bool()
    zero = int(tokenizer.encode(torch.zeros(1)))
    assert torch.all(tokens[step][:, TASK_ACT:] == zero)  # a dimension the task lacks: 0.0's token
    assert torch.all(tokens[~step] == tokenizer.pad_token)  # a padded step: the pad token
    assert torch.equal(
        tokens[step][:, :TASK_ACT], tokenizer.encode(batch["actions"][step][:, :TASK_ACT])
    )


@pytest.mark.parametrize("a_pos_embds", [False, True])
def test_a_pos_embds_gives_each_action_dimension_its_own_embedding(a_pos_embds):
    learner = FakeMethod({**TINY, "a_pos_embds": a_pos_embds}).new_learner(0)
    assert hasattr(learner, "embed_action_position") == a_pos_embds
    batch = make_batch(0, 2, torch.Generator().manual_seed(6))
    same = torch.full((2, CONTEXT, ACT), 10, dtype=torch.long)  # one token in every dimension
    tokens = learner._embed(batch, same)
    differs = not torch.allclose(tokens[:, :, 2], tokens[:, :, 3])  # a_1 and a_2 of each step
    assert differs == a_pos_embds


@pytest.mark.parametrize("backbone", ["first-task", "pretrained"])
def test_key_pull_loss_reaches_only_the_keys(backbone, tmp_path):
    # L2M's backbone is frozen whenever its pool trains, so the pull loss only moves keys;
    # in first-task mode the backbone trains on task 0, and the pull must still not reach it
    config = dict(POOL, backbone=backbone)
    if backbone == "pretrained":
        path = tmp_path / "backbone.pt"
        torch.save(FakeMethod(dict(TINY)).new_learner(5).state_dict(), path)
        config["backbone_path"] = str(path)
    method = FakeMethod(dict(TINY))
    strategy = ModulationPool(method, config)
    strategy.setup()
    strategy.on_task_start(method.sequence.tasks[0], None)
    learner = strategy.learner
    learner.train()
    batch = make_batch(0, 16, torch.Generator().manual_seed(3))
    learner.action_logits(batch, learner.tokenizer.encode(batch["actions"], batch["action_mask"]))
    penalty = strategy.penalty(learner)
    learner.zero_grad(set_to_none=True)
    penalty.backward()
    reached = {
        n
        for n, p in learner.named_parameters()
        if p.grad is not None and bool(p.grad.abs().sum() > 0)
    }
    assert reached and all(n.startswith("selector.keys.") for n in reached), sorted(reached)
