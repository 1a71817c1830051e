"""The learner contract: what ``ComposedMethod`` and the strategies call on a learner.

A learner is the network a strategy trains and acts with (bc, diffuser, dt). It derives
from ``Learner``, registers its card name with ``@register_learner`` and overrides what it
needs; the defaults below describe a learner on plain transitions that acts without a task
id and has no per-update or per-phase bookkeeping. Construction is always
``cls(obs_dim, act_dim, num_tasks, config)`` with the card's ``learner`` section.
"""

from __future__ import annotations

import torch
from torch import nn


class Learner(nn.Module):
    """Hooks a learner may override; ``loss`` and ``predict`` (or ``predict_segment``) it must."""

    name = "learner"  # set by @register_learner
    # what the trainer samples: "transitions" (observations, actions), "windows" (state
    # windows of ``horizon`` steps with their returns, for planners) or "segments"
    # (``context``-step histories with returns-to-go, for sequence models)
    batch_kind = "transitions"
    # card keys of this learner that take one of a few values: checked when a config is
    # resolved (corl_bench/config.py check_ranges), so a bad --set is one line and exit 2
    # before any job starts, not a job that fails when it builds its learner
    choices: dict[str, tuple] = {}
    # card keys read only when the learner acts: they never change what it learns, so a
    # pre-trained backbone's cache key leaves them out (corl_bench/pretraining.py)
    evaluation_only: tuple[str, ...] = ("target_return",)
    needs_task_id = (
        False  # True when ``predict`` needs the task id (a one-hot input, a head per task)
    )

    # the card ------------------------------------------------------------------------
    @classmethod
    def resolve_config(cls, config: dict) -> dict:
        """The card's ``learner`` section with the learner's own symbolic values resolved
        (the diffuser's ``clip_denoised: auto``); ComposedMethod keeps the result."""
        return dict(config)

    @staticmethod
    def scale_width(config: dict, width: int) -> dict:
        """The config at network width ``width`` (presets and --param-budget); a learner
        without a width knob returns it unchanged."""
        return dict(config)

    def set_observation_masks(self, masks: torch.Tensor) -> None:
        """The aligned observation dimensions each task's states occupy, (num_tasks, obs_dim)
        of 0/1 (ones except under padding); ComposedMethod calls it once on every learner it
        builds. A learner that models states (the diffuser) keeps the padded dimensions out
        of what it generates; the default ignores it."""

    # training ------------------------------------------------------------------------
    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The scalar training loss on one batch of ``batch_kind``."""
        raise NotImplementedError(f"learner {self.name} defines no loss")

    def parameter_groups(self, lr: float) -> list[dict]:
        """The optimizer's parameter groups: every parameter at the card's ``lr`` (a learner
        whose parts train at their own rates, as CuGRO's behavior model and critic, overrides)."""
        return [{"params": list(self.parameters()), "lr": float(lr)}]

    def clip_gradients(self, max_norm: float | None) -> None:
        """Called between backward and the optimizer step: the whole learner's gradient norm
        clipped at the card's ``grad_clip`` (a learner that clips only some parts overrides)."""
        if max_norm:
            torch.nn.utils.clip_grad_norm_(self.parameters(), float(max_norm))

    def after_step(self) -> None:
        """Called after every optimizer step (the diffuser's EMA update goes here)."""

    def end_phase(self) -> None:
        """Called when a task's phase ends, for every learner the strategy keeps (the
        diffuser freezes the clip ranges trained so far)."""

    # acting --------------------------------------------------------------------------
    def predict(
        self,
        observations: torch.Tensor,
        task: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Actions (B, act_dim) in [-1, 1] for aligned observations (B, obs_dim); ``task``
        (B,) when the task is known; ``generator`` the evaluation's noise stream."""
        raise NotImplementedError(f"learner {self.name} defines no predict")

    def predict_segment(
        self, segment: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Actions (B, act_dim) for the current step of each history (``batch_kind``
        "segments"); ``generator`` the evaluation's stream, for a learner that samples."""
        raise NotImplementedError(f"learner {self.name} acts on observations, not histories")

    def label_actions(
        self,
        observations: torch.Tensor,
        next_observations: torch.Tensor | None,
        task: torch.Tensor | None,
    ) -> torch.Tensor:
        """Actions for generated states or transitions (generative replay labels them with
        the previous learner)."""
        raise NotImplementedError(f"learner {self.name} cannot label generated samples")
