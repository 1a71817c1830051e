"""The strategy contract: what ``ComposedMethod`` calls on a strategy, and the parameters a
strategy may touch.

A strategy is what makes a method continual (which batch to train on, a penalty, gradient
or weight surgery, what to keep when a task ends). It derives from ``Strategy``, registers
its card name with ``@register_strategy`` and overrides the hooks it needs; the defaults
below are plain sequential fine-tuning. Construction is always ``cls(method, config)`` with
the card's ``strategy`` section.
"""

from __future__ import annotations

import numpy as np
import torch


def head_parameter_names(learner) -> set[str]:
    """Names of the learner's per-task output heads (``head_parameter_names()``, empty for a
    learner without heads): the parameters Continual World's ``common_variables`` leave out."""
    names = getattr(learner, "head_parameter_names", None)
    return set(names()) if names is not None else set()


def shared_parameters(learner) -> list[tuple[str, torch.nn.Parameter]]:
    """The trainable parameters shared by every task: all but the per-task heads, which a
    regularizer or PackNet never touches (CW: ``common_variables``; PackNet "does not touch
    heads")."""
    heads = head_parameter_names(learner)
    return [(n, p) for n, p in learner.named_parameters() if p.requires_grad and n not in heads]


class Strategy:
    """Hooks a strategy may override; the defaults are plain sequential fine-tuning."""

    name = "strategy"  # set by @register_strategy
    # card keys of this strategy that take one of a few values (checked as Learner.choices)
    choices: dict[str, tuple] = {}
    needs_all_data = False
    needs_task_id = False
    reference = False
    # one network acts for every task with no per-task state to swap in, so the evaluator may
    # batch all tasks' envs into one call (False where learner_for swaps weights or masks)
    shared_network = True

    @classmethod
    def config_error(cls, config: dict) -> str | None:
        """Why a resolved config cannot run under this strategy (None: it can); checked when
        the config is resolved, so the refusal is one line and exit 2 before any job."""
        return None

    def __init__(self, method, config: dict):
        self.method = method
        self.config = config

    # learners -------------------------------------------------------------------------
    def setup(self) -> None:
        self.learner = self.method.new_learner(0)

    def learner_for(self, task_id: int | None):
        return self.learner

    def learners(self) -> list:
        return [self.learner]

    # the task's phase ---------------------------------------------------------------
    def on_task_start(self, task, data) -> None:
        if self.config.get("reset_optimizer", True) or self.method.optimizer is None:
            self.method.reset_optimizer(self.learner_for(task.index))

    def batch(self, data, rng: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return self.method.aligned_batch(data, rng, batch_size, position=0)

    def penalty(self, learner) -> torch.Tensor | float:
        return 0.0

    def after_backward(self, learner) -> None:
        """Gradient surgery (A-GEM, PackNet) goes here."""

    def after_step(self, learner) -> None:
        """Weight surgery after the optimizer step (SWA's freezing) goes here."""

    def parameters_kept(self) -> int:
        """Extra parameters the strategy stores (per-task copies), for the footprint."""
        return 0

    def retained(self) -> tuple[int, int]:
        """Samples kept across tasks and their bytes (replay memories), for the footprint."""
        return 0, 0

    def generators(self) -> list:
        """Generative models kept across tasks (generative replay), for the footprint."""
        return []

    def on_task_end(self, task, data) -> None:
        """Importance estimates, pruning, memory updates go here."""

    # persistence ----------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"learners": [learner.state_dict() for learner in self.learners()]}

    def load_state_dict(self, state: dict) -> None:
        for learner, learner_state in zip(self.learners(), state["learners"]):
            learner.load_state_dict(learner_state)
