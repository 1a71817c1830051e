"""EWC's Fisher, MAS's importance, per-task heads, PackNet's schedule and the optimizer reset,
against what Continual World's code computes (awarelab/continual_world, methods/ewc.py,
mas.py, regularization.py, packnet.py, sac/models.py ``common_variables``,
utils.reset_optimizer)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from corl_bench.config import resolve_config
from corl_bench.methods.catalog import create_method
from corl_bench.methods.learners.diffuser import DiffuserLearner
from corl_bench.methods.learners.dt import DecisionTransformerLearner
from corl_bench.methods.strategies.regularization import per_example_importance
from corl_bench.protocol.guard import TaskData
from tests.test_baselines import FISHER, TINY, learn, synthetic


class TinyLinear(nn.Module):
    """mu = W x + b on the aligned observation: the per-example Fisher has a closed form."""

    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.lin = nn.Linear(obs_dim, act_dim)

    def loss(self, batch):
        return ((self.lin(batch["observations"]) - batch["actions"]) ** 2).mean()

    def importance_output(self, batch):
        return {"mean": self.lin(batch["observations"]) * batch["action_mask"]}


def _strategy_with(method, learner):
    """The method's regularization strategy with ``learner`` in place, recording its batches."""
    strategy = method.strategy
    strategy.learner = learner
    drawn, original = [], strategy.batch

    def batch(data, rng, size):
        drawn.append(original(data, rng, size))
        return drawn[-1]

    strategy.batch = batch
    return strategy, drawn


def _handle(sequence, index=0, seed=0):
    task = sequence.tasks[index]
    return TaskData([task], [synthetic(task, seed)], index)


def test_ewc_importance_is_the_per_example_fisher_of_a_linear_model(cw3):
    torch.set_num_threads(1)
    config = resolve_config("ewc-bc", cw3, "smoke", TINY + FISHER + ["strategy.fisher_std=0.5"])
    method = create_method(config, cw3, seed=0)
    method.alignment.fit(cw3.tasks[0], _handle(cw3))
    learner = TinyLinear(method.alignment.obs_dim, method.alignment.act_dim)
    strategy, drawn = _strategy_with(method, learner)
    importance = strategy.estimate_importance(_handle(cw3))
    # d mu_k / d W_kj = x_j and d mu_k / d b_k = 1 for every example: F = x_j^2 / std^2 per
    # example (clipped below at 1e-5, as CW), averaged over the examples of every batch
    clip, std = 1e-5, 0.5
    weight = torch.stack(
        [
            torch.clamp_min(
                b["action_mask"][:, :, None] * b["observations"][:, None, :] ** 2 / std**2, clip
            ).mean(0)
            for b in drawn
        ]
    ).mean(0)
    bias = torch.stack(
        [torch.clamp_min(b["action_mask"] / std**2, clip).mean(0) for b in drawn]
    ).mean(0)
    torch.testing.assert_close(importance["lin.weight"], weight)
    torch.testing.assert_close(importance["lin.bias"], bias)
    # the mean-loss gradient squared (the old estimate) is another quantity
    learner.zero_grad()
    learner.loss(drawn[0]).backward()
    assert not torch.allclose(learner.lin.weight.grad**2, weight, rtol=0.5)


def test_sampled_fisher_estimates_the_exact_one():
    torch.manual_seed(0)
    learner = TinyLinear(3, 2)
    x = torch.randn(4, 3).repeat(3000, 1)
    batch = {"observations": x, "action_mask": torch.ones(len(x), 2)}
    names = ["lin.weight", "lin.bias"]
    exact = per_example_importance(learner, batch, "ewc", names, fisher="exact", std=0.5, clip=0.0)
    sampled = per_example_importance(
        learner, batch, "ewc", names, fisher="sampled", std=0.5, clip=0.0, chunk=4000
    )
    for name in names:
        torch.testing.assert_close(sampled[name], exact[name], rtol=0.1, atol=0.0)


def test_mas_importance_is_the_label_free_output_norm_gradient(cw3):
    torch.set_num_threads(1)
    method = create_method(resolve_config("mas-bc", cw3, "smoke", TINY + FISHER), cw3, seed=0)
    method.alignment.fit(cw3.tasks[0], _handle(cw3))
    learner = TinyLinear(method.alignment.obs_dim, method.alignment.act_dim)
    strategy, drawn = _strategy_with(method, learner)
    importance = strategy.estimate_importance(_handle(cw3))
    expected = []
    for b in drawn:  # d ||W x + b||^2 / d W_kj = 2 mu_k x_j, per example, then |.| and the mean
        mu = learner.importance_output(b)["mean"].detach()
        expected.append((2 * mu[:, :, None] * b["observations"][:, None, :]).abs().mean(0))
    torch.testing.assert_close(importance["lin.weight"], torch.stack(expected).mean(0))
    # the same observations with other actions: the same importance (no labels enter)
    relabelled = create_method(resolve_config("mas-bc", cw3, "smoke", TINY + FISHER), cw3, seed=0)
    relabelled.alignment.fit(cw3.tasks[0], _handle(cw3))
    other, _ = _strategy_with(relabelled, learner)
    original = other.batch
    other.batch = lambda data, rng, size: {
        **(b := original(data, rng, size)),
        "actions": -b["actions"] + 0.3,
    }
    again = other.estimate_importance(_handle(cw3))
    for name in importance:
        torch.testing.assert_close(again[name], importance[name])


def _flipped(draw):
    def batch(data, rng, size):
        drawn = draw(data, rng, size)
        return {**drawn, "actions": -drawn["actions"]}

    return batch


@pytest.mark.parametrize("name", ["ewc-bc", "mas-bc"])
def test_bc_importance_ignores_the_actions(name, cw3):
    torch.set_num_threads(1)
    values = []
    for flip in (False, True):
        method = create_method(resolve_config(name, cw3, "smoke", TINY + FISHER), cw3, seed=0)
        method.alignment.fit(cw3.tasks[0], _handle(cw3))
        strategy = method.strategy
        if flip:
            strategy.batch = _flipped(strategy.batch)
        values.append(strategy.estimate_importance(_handle(cw3)))
    for key in values[0]:
        torch.testing.assert_close(values[0][key], values[1][key])


def _tiny_segments(obs_dim=3, act_dim=2, batch=3, steps=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "observations": torch.randn(batch, steps, obs_dim, generator=g),
        "actions": torch.rand(batch, steps, act_dim, generator=g) * 2 - 1,
        "action_mask": torch.ones(batch, steps, act_dim),
        "returns_to_go": torch.rand(batch, steps, generator=g),
        "rewards": torch.rand(batch, steps, generator=g),
        "timesteps": torch.arange(steps).repeat(batch, 1),
        "mask": torch.ones(batch, steps),
        "task": torch.zeros(batch, dtype=torch.long),
    }


def _tiny_windows(obs_dim=3, act_dim=2, batch=3, horizon=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    window = torch.randn(batch, horizon, obs_dim, generator=g)
    return {
        "window": window,
        "obs": window[:, 0],
        "next_obs": window[:, 1],
        "returns": torch.rand(batch, 1, generator=g),
        "actions": torch.rand(batch, act_dim, generator=g),
        "action_mask": torch.ones(batch, act_dim),
        "observations": window[:, 0],
        "task": torch.zeros(batch, dtype=torch.long),
    }


@pytest.mark.parametrize("kind", ["diffuser", "dt"])
@pytest.mark.parametrize("estimator, fisher", [("ewc", "sampled"), ("mas", "exact")])
def test_every_learner_gives_a_label_free_importance(kind, estimator, fisher):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    if kind == "dt":
        learner = DecisionTransformerLearner(
            3,
            2,
            1,
            {
                "hidden": 8,
                "heads": 2,
                "layers": 1,
                "context": 4,
                "bins": 5,
                "max_episode_length": 10,
                "dropout": 0.0,
            },
        )
        batch = _tiny_segments()
        other = {**batch, "actions": batch["actions"].clone()}
        other["actions"][:, -1, -1] = -other["actions"][
            :, -1, -1
        ]  # the last token is only ever a target
    else:
        learner = DiffuserLearner(
            3,
            2,
            1,
            {
                "horizon": 4,
                "dim": 8,
                "dim_mults": [1, 2],
                "n_diffusion_steps": 10,
                "inv_hidden": 8,
                "clip_denoised": False,
            },
        )
        batch = _tiny_windows()
        other = {**batch, "actions": -batch["actions"]}
    names = [n for n, p in learner.named_parameters() if p.requires_grad]
    values = []
    for each in (batch, other):
        torch.manual_seed(1)  # the same noise draws for both
        values.append(
            per_example_importance(learner, each, estimator, names, fisher=fisher, chunk=2)
        )
    assert set(values[0]) == set(names)
    assert all(torch.isfinite(v).all() for v in values[0].values())
    assert sum(float(v.sum()) for v in values[0].values()) > 0
    for (
        name
    ) in names:  # no target enters (the diffuser's actions; the DT's last, target-only token)
        torch.testing.assert_close(values[0][name], values[1][name])


@pytest.mark.parametrize("name", ["ewc-bc", "mas-bc", "l2-bc"])
def test_regularizers_never_touch_a_task_head(name, cw3):
    torch.set_num_threads(1)
    extra = [] if name == "l2-bc" else FISHER
    method = create_method(resolve_config(name, cw3, "smoke", TINY + extra), cw3, seed=0)
    learner = method.strategy.learner
    assert learner.conditioning == "heads"  # CW's default: multihead_archs=True
    learn(method, cw3, 0)
    assert not {"head.weight", "head.bias"} & set(method.strategy.importance)
    before = float(method.strategy.penalty(learner).detach())
    with torch.no_grad():  # move every head (a later task's head learning its task)
        learner.head.weight.add_(0.5)
        learner.head.bias.add_(0.5)
    assert float(method.strategy.penalty(learner).detach()) == before
    learner.zero_grad(set_to_none=True)
    penalty = method.strategy.penalty(learner)
    if isinstance(penalty, torch.Tensor) and penalty.requires_grad:
        penalty.backward()
        assert (
            learner.head.weight.grad is None or float(learner.head.weight.grad.abs().sum()) == 0.0
        )


def test_packnet_never_prunes_freezes_or_masks_a_head(cw3):
    torch.set_num_threads(1)
    method = create_method(
        resolve_config("packnet-bc", cw3, "smoke", TINY + ["strategy.retrain_steps=2"]), cw3, seed=0
    )
    strategy, learner = method.strategy, method.strategy.learner
    assert learner.head not in strategy.owned
    act = learner.act_dim
    for index in range(3):
        rows = slice(index * act, (index + 1) * act)  # the head rows of this task
        before = (
            learner.head.bias.detach()[rows].clone(),
            learner.head.weight.detach()[rows].clone(),
        )
        learn(method, cw3, index)
        assert learner.head.bias.requires_grad and learner.head.weight.requires_grad
        assert not torch.equal(
            learner.head.bias.detach()[rows], before[0]
        )  # the task's head trained
        assert not torch.equal(learner.head.weight.detach()[rows], before[1])
    assert int((learner.head.weight.detach() == 0).sum()) == 0  # nothing pruned


def test_packnet_skips_pruning_and_retraining_after_the_last_task(cw3):
    torch.set_num_threads(1)
    method = create_method(
        resolve_config("packnet-bc", cw3, "smoke", TINY + ["strategy.retrain_steps=2"]), cw3, seed=0
    )
    calls = []
    original = method.train_steps
    method.train_steps = lambda steps: calls.append(steps) or original(steps)
    for index in range(3):
        calls.clear()
        learn(method, cw3, index)
        assert calls == (
            [3, 2] if index < 2 else [3]
        )  # the task's steps, then the retraining (not after the last)
    strategy = method.strategy
    assert all(int((o == -1).sum()) == 0 for o in strategy.owner)
    weights = strategy._weights(strategy.owned)
    last = sum(int(((o == 2) & (w.detach() == 0)).sum()) for o, w in zip(strategy.owner, weights))
    assert last == 0  # the last task's positions were not pruned


def test_packnet_zeroes_the_gradient_of_positions_the_update_may_not_change(cw3):
    torch.set_num_threads(1)
    method = create_method(
        resolve_config("packnet-bc", cw3, "smoke", TINY + ["strategy.retrain_steps=2"]), cw3, seed=0
    )
    learn(method, cw3, 0)
    strategy = method.strategy
    seen = []
    original = strategy.after_backward

    def check(learner):
        original(learner)
        for weight, owner in zip(strategy._weights(strategy.owned), strategy.owner):
            seen.append(float(weight.grad[owner == 0].abs().sum()))

    strategy.after_backward = check
    method.begin_task(cw3.tasks[1], _handle(cw3, 1))
    method.train_steps(2)
    assert seen and max(seen) == 0.0


def test_optimizer_reset_zeroes_the_moments_and_keeps_the_step(cw3):
    torch.set_num_threads(1)
    method = create_method(resolve_config("finetune", cw3, "smoke", TINY), cw3, seed=0)
    assert method.config["learner"]["optimizer_reset"] == "moments"  # CW: utils.reset_optimizer
    learn(method, cw3, 0)
    optimizer = method.optimizer
    method.begin_task(cw3.tasks[1], _handle(cw3, 1))
    assert method.optimizer is optimizer
    states = list(method.optimizer.state.values())
    assert states and all(float(s["step"]) == 3 for s in states)
    assert all(
        float(s["exp_avg"].abs().sum()) == 0 and float(s["exp_avg_sq"].abs().sum()) == 0
        for s in states
    )
    assert all(
        group["eps"] == pytest.approx(1e-7) for group in method.optimizer.param_groups
    )  # Keras' default
    rebuilt = create_method(
        resolve_config("finetune", cw3, "smoke", TINY + ["learner.optimizer_reset=rebuild"]),
        cw3,
        seed=0,
    )
    learn(rebuilt, cw3, 0)
    first = rebuilt.optimizer
    rebuilt.begin_task(cw3.tasks[1], _handle(cw3, 1))
    assert rebuilt.optimizer is not first and not rebuilt.optimizer.state


@pytest.mark.parametrize("assignments, slope", [([], 0.01), (["learner.negative_slope=0.2"], 0.2)])
def test_the_bc_learners_leaky_relu_has_the_cards_slope(cw3, assignments, slope):
    """The card keeps torch's slope 0.01 (a declared departure: CW's tf.nn.leaky_relu has
    0.2), and ``learner.negative_slope`` sets it in every hidden layer after the first."""
    method = create_method(
        resolve_config("finetune", cw3, "smoke", TINY + assignments), cw3, seed=0
    )
    learner = method.strategy.learner_for(0)
    slopes = [m.negative_slope for m in learner.modules() if isinstance(m, nn.LeakyReLU)]
    assert slopes and all(s == pytest.approx(slope) for s in slopes)
    assert len(slopes) == len(method.config["learner"]["hidden"]) - 1  # the first layer: LN + tanh
