"""What the benchmarks build and time, written once: the diffuser learner at its two sizes,
its training batch, and one training update.

``update_call`` is one update as ``ComposedMethod.train_steps`` runs it, without a
strategy's hooks: the loss (under the fast path's autocast when one is given), the backward
of its fp32 value, the optimizer step, then ``after`` (the learner's EMA step, a strategy's
restore). The shapes are d4rl-m's padded space (17 state, 6 action dims, 3 tasks). Used by
``roofline.py``, the ``test_bench_*.py`` files, ``gpu_check.py`` and ``scripts/``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from corl_bench.methods.learners.diffuser import DiffuserLearner
from corl_bench.methods.optim import adam

OBS, ACT, TASKS = 17, 6, 3
# quick: the quick preset's width; paper: VQ-CD / Decision Diffuser (dim 128, K = 200, stride 20)
DIFFUSER_SIZES = {
    "quick": {"dim": 32, "n_diffusion_steps": 100, "ddim_stride": 10, "horizon": 8},
    "paper": {"dim": 128, "n_diffusion_steps": 200, "ddim_stride": 20, "horizon": 8},
}


def update_call(
    optimizer: torch.optim.Optimizer,
    loss_fn: Callable[[], torch.Tensor],
    after: Callable[[], object] | None = None,
    fast=None,
    after_backward: Callable[[], object] | None = None,
) -> Callable[[], None]:
    """The update as a call without arguments; ``fast`` is a ``corl_bench.methods.accel``
    ``FastPath`` (None: eager fp32); ``after_backward`` runs between the backward and the
    optimizer step (SWA's gradient mask)."""

    def update() -> None:
        if fast is None:
            loss = loss_fn()
        else:
            with fast.autocast():
                loss = loss_fn()
        optimizer.zero_grad(set_to_none=True)
        loss.float().backward()
        if after_backward is not None:
            after_backward()
        optimizer.step()
        if after is not None:
            after()

    return update


def diffuser_learner(size: str, **config) -> DiffuserLearner:
    """The diffuser learner at ``size`` (``DIFFUSER_SIZES``, with ``config`` over it),
    seeded."""
    torch.manual_seed(0)
    return DiffuserLearner(OBS, ACT, TASKS, {**DIFFUSER_SIZES[size], **config})


def diffuser_batch(
    horizon: int, rows: int = 32, obs: int = OBS, act: int = ACT
) -> dict[str, torch.Tensor]:
    """A seeded ``windows`` batch of ``rows`` state windows of ``horizon`` steps."""
    g = torch.Generator().manual_seed(0)
    window = torch.rand(rows, horizon, obs, generator=g) * 2 - 1
    return {
        "window": window,
        "returns": torch.rand(rows, 1, generator=g),
        "obs": window[:, 0],
        "next_obs": window[:, 1],
        "actions": torch.rand(rows, act, generator=g) * 2 - 1,
        "action_mask": torch.ones(rows, act),
        "window_actions": torch.rand(rows, horizon - 1, act, generator=g) * 2 - 1,
        "pair_mask": torch.ones(rows, horizon - 1, act),
    }


def diffuser_update(
    learner: DiffuserLearner,
    batch: dict[str, torch.Tensor],
    after=None,
    fast=None,
    after_backward=None,
) -> Callable[[], None]:
    """One diffuser update: ``after_backward`` after the backward, Adam at lr 2e-4, the EMA
    step, then ``after``."""
    optimizer = adam([p for p in learner.parameters() if p.requires_grad], lr=2e-4)

    def after_step() -> None:
        learner.after_step()
        if after is not None:
            after()

    return update_call(optimizer, lambda: learner.loss(batch), after_step, fast, after_backward)
