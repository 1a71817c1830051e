"""Regularization (EWC, MAS, L2): one strategy that works on any learner.

Regularization is one mechanism with three importance estimators, as Continual World
computes them (awarelab/continual_world, ``methods/{regularization,ewc,mas,l2}.py``):
penalty = coef * sum_k w_k (theta_k - theta*_k)^2 over the learner's shared parameters,
theta* the parameters at the end of the previous task, and w accumulated over tasks
(``mode: sum``; ``online`` decays the old weights by ``gamma`` first, online EWC). The
importance is taken per example, without labels, from the outputs the learner names in
``importance_output(batch)``, and averaged over ``fisher_batches`` x ``fisher_batch_size``
examples of the finished task:

- ``ewc``: the Fisher information of the learner's output distribution. For Gaussian
  outputs of fixed std sigma (``{"mean": ...}``) it is sum_k (d mu_k / d theta)^2 / sigma^2
  per example (``fisher: exact``, CW's form without the std term), or its one-sample
  estimate (d log p(y | x) / d theta)^2 with y drawn from the model (``fisher: sampled``,
  the same expectation at one backward pass per example); for categorical outputs
  (``{"logits": ...}``) the sampled form. Clipped below at ``fisher_clip`` per example.
- ``mas``: |d ||f(x)||^2 / d theta| per example, f the learner's output (Aljundi et al.).
- ``l2``: w = 1.

Shared parameters are the trainable ones outside the learner's per-task heads
(``head_parameter_names``): CW's ``common_variables``, so no task's head is ever pulled
toward another task's values.

Replay and A-GEM live in ``strategies/replay.py``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, grad, jacrev, vmap

from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy, shared_parameters

ESTIMATORS = ("ewc", "mas", "l2")
MODES = ("sum", "online")  # importance summed over tasks, or decayed by gamma first (online EWC)
FISHER_FORMS = ("exact", "sampled")


def _trainable(learner) -> list[tuple[str, torch.nn.Parameter]]:
    return [(n, p) for n, p in learner.named_parameters() if p.requires_grad]


class _OutputView(nn.Module):
    """The learner's ``importance_output`` as a module's forward, for ``functional_call``."""

    def __init__(self, learner: nn.Module):
        super().__init__()
        self.learner = learner

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.learner.importance_output(batch)


def _one_output(outputs: dict[str, torch.Tensor]) -> tuple[str, torch.Tensor]:
    if len(outputs) != 1 or next(iter(outputs)) not in ("mean", "logits"):
        raise ValueError(
            "importance_output must return {'mean': tensor} or {'logits': tensor}, "
            f"not keys {sorted(outputs)}"
        )
    return next(iter(outputs.items()))


def per_example_importance(
    learner: nn.Module,
    batch: dict[str, torch.Tensor],
    estimator: str,
    names: list[str],
    fisher: str = "exact",
    std: float = 1.0,
    clip: float = 1e-5,
    chunk: int | None = None,
) -> dict[str, torch.Tensor]:
    """The mean over the batch's examples of each example's importance for the parameters
    ``names`` of ``learner`` (``ewc``: the Fisher information of its output distribution;
    ``mas``: |d ||output||^2 / d theta|), computed with per-example gradients (torch.func)."""
    view = _OutputView(learner)
    wanted = set(names)
    params = {f"learner.{n}": p.detach() for n, p in learner.named_parameters() if n in wanted}
    fixed = {f"learner.{n}": p.detach() for n, p in learner.named_parameters() if n not in wanted}

    def outputs(theta, example):
        single = {k: v.unsqueeze(0) for k, v in example.items()}
        kind, value = _one_output(functional_call(view, {**fixed, **theta}, (single,)))
        return kind, value[0]

    def squared_norm(theta, example):
        return outputs(theta, example)[1].pow(2).sum()

    def mean(theta, example):
        kind, value = outputs(theta, example)
        if kind != "mean":
            raise ValueError(
                "fisher: exact needs Gaussian outputs ({'mean': ...}); use fisher: sampled"
            )
        return value.reshape(-1)

    def sampled_log_likelihood(theta, example):
        kind, value = outputs(theta, example)
        if kind == "mean":  # y ~ N(mu, std^2): log p(y) = -|y - mu|^2 / (2 std^2) + const
            target = value.detach() + std * torch.randn_like(value)
            return -((target - value) ** 2).sum() / (2.0 * std**2)
        # y ~ softmax(logits) by Gumbel-max, per position over the last dimension
        gumbel = -torch.log(-torch.log(torch.rand_like(value).clamp(1e-20, 1.0)))
        choice = (value.detach() + gumbel).argmax(dim=-1, keepdim=True)
        return torch.log_softmax(value, dim=-1).gather(-1, choice).sum()

    def per_example(fn):
        return vmap(fn, in_dims=(None, 0), randomness="different", chunk_size=chunk)(params, batch)

    if estimator == "mas":
        result = {n: g.abs().mean(0) for n, g in per_example(grad(squared_norm)).items()}
    elif fisher == "exact":
        jacobians = per_example(jacrev(mean))  # name -> (B, outputs, *shape)
        result = {
            n: (j**2).sum(1).div(std**2).clamp_min(clip).mean(0) for n, j in jacobians.items()
        }
    else:
        grads = per_example(grad(sampled_log_likelihood))
        result = {n: (g**2).clamp_min(clip).mean(0) for n, g in grads.items()}
    return {n.removeprefix("learner."): value for n, value in result.items()}


@register_strategy("regularization")
class Regularization(Strategy):
    choices = {"estimator": ESTIMATORS, "fisher": FISHER_FORMS, "mode": MODES}

    def setup(self) -> None:
        super().setup()
        estimator = self.config.get("estimator", "ewc")
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, not {estimator}")
        fisher = self.config.get("fisher", "exact")
        if fisher not in FISHER_FORMS:
            raise ValueError(f"fisher must be one of {FISHER_FORMS}, not {fisher}")
        self.estimator, self.fisher = estimator, fisher
        self.anchor: dict[str, torch.Tensor] | None = None
        self.importance: dict[str, torch.Tensor] | None = None

    def penalty(self, learner) -> torch.Tensor | float:
        if self.anchor is None:
            return 0.0
        coefficient = float(self.config.get("coefficient", 1e4))
        total = 0.0
        for name, parameter in shared_parameters(learner):
            if name in self.anchor:
                total = total + (self.importance[name] * (parameter - self.anchor[name]) ** 2).sum()
        return coefficient * total

    def estimate_importance(self, data) -> dict[str, torch.Tensor]:
        learner = self.learner
        parameters = shared_parameters(learner)
        if self.estimator == "l2":
            return {name: torch.ones_like(p) for name, p in parameters}
        names = [name for name, _ in parameters]
        sums = {name: torch.zeros_like(p) for name, p in parameters}
        batches = int(self.config.get("fisher_batches", 10))
        chunk = self.config.get("per_example_chunk")
        rng = np.random.default_rng(self.method.seed + 17)
        for _ in range(batches):
            batch = self.batch(data, rng, int(self.config.get("fisher_batch_size", 256)))
            batch_importance = per_example_importance(
                learner,
                batch,
                self.estimator,
                names,
                fisher=self.fisher,
                std=float(self.config.get("fisher_std", 1.0)),
                clip=float(self.config.get("fisher_clip", 1e-5)),
                chunk=None if chunk is None else int(chunk),
            )
            for name in names:
                sums[name] += batch_importance[name]
        return {name: value / batches for name, value in sums.items()}

    def on_task_end(self, task, data) -> None:
        new = self.estimate_importance(data)
        if self.importance is None:
            self.importance = new
        else:
            decay = (
                float(self.config.get("gamma", 1.0))
                if self.config.get("mode", "sum") == "online"
                else 1.0
            )
            self.importance = {k: decay * self.importance[k] + new[k] for k in new}
        self.anchor = {name: p.detach().clone() for name, p in shared_parameters(self.learner)}

    def state_dict(self) -> dict:
        return {**super().state_dict(), "anchor": self.anchor, "importance": self.importance}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.anchor, self.importance = state["anchor"], state["importance"]
