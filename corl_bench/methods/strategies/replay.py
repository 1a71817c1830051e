"""Replay and A-GEM: strategies that keep an episodic memory of past tasks, on any learner.

Replay keeps rows of past tasks' training batches (already aligned, any learner's batch
kind) in the harness's ReplayMemory with a declared capacity, and mixes them into every
batch at ``replay_ratio``. A-GEM keeps the same kind of episodic memory and projects the
gradient when it conflicts with the memory's: g <- g - (g.g_ref / |g_ref|^2) g_ref.
"""

from __future__ import annotations

import numpy as np
import torch

from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy
from corl_bench.protocol.memory import ReplayMemory


def _trainable(learner) -> list[tuple[str, torch.nn.Parameter]]:
    return [(n, p) for n, p in learner.named_parameters() if p.requires_grad]


class _EpisodicMemory(Strategy):
    """Shared by replay and A-GEM: rows of each finished task's batches in a ReplayMemory."""

    def setup(self) -> None:
        super().setup()
        capacity = self.config.get("capacity")
        self.memory = ReplayMemory(
            None if capacity is None else int(capacity), seed=self.method.seed
        )
        self._rng = np.random.default_rng(self.method.seed + 23)

    def on_task_end(self, task, data) -> None:
        rows = int(self.config.get("samples_per_task", 1000))
        batch = self.method.aligned_batch(data, self._rng, rows, position=0)
        self.memory.add({k: v.detach().cpu().numpy() for k, v in batch.items()})

    def memory_batch(self, batch_size: int) -> dict[str, torch.Tensor]:
        rows = self.memory.sample(batch_size, self._rng)
        return {k: torch.as_tensor(v, device=self.method.device) for k, v in rows.items()}

    def retained(self) -> tuple[int, int]:
        return len(self.memory), self.memory.nbytes

    def state_dict(self) -> dict:
        return {
            **super().state_dict(),
            "memory": self.memory.state_dict(),
            "rng": self._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.memory.load_state_dict(state["memory"])
        self._rng.bit_generator.state = state["rng"]


@register_strategy("replay")
class Replay(_EpisodicMemory):
    def batch(self, data, rng, batch_size):
        current = super().batch(data, rng, batch_size)
        if len(self.memory) == 0:
            return current
        replayed = int(round(float(self.config.get("replay_ratio", 0.5)) * batch_size))
        if replayed == 0:
            return current
        keep = batch_size - replayed
        old = self.memory_batch(replayed)
        return {k: torch.cat([current[k][:keep], old[k]]) for k in current}


@register_strategy("agem")
class AGEM(_EpisodicMemory):
    def after_backward(self, learner) -> None:
        if len(self.memory) == 0:
            return
        parameters = [p for _, p in _trainable(learner)]
        grads = [
            p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p)
            for p in parameters
        ]
        learner.zero_grad(set_to_none=True)
        learner.loss(self.memory_batch(self.reference_batch_size())).backward()
        reference = [
            p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p)
            for p in parameters
        ]
        projected = project_gradient(grads, reference)
        for p, g in zip(parameters, projected):
            p.grad = g

    def after_step(self, learner) -> None:
        """Nothing to undo: the projection happened before the step."""

    def reference_batch_size(self) -> int:
        """Rows of the reference gradient's memory batch: ``reference_batch_size``, or, when
        it is None, as many rows as the update's own gradient averages (the learner's batch
        times ``gradient_accumulate_every``: Continual World's 1:1; why 1:1, the card's
        deviations)."""
        size = self.config.get("reference_batch_size")
        if size is None:
            return self.method.batch_size * self.method.gradient_accumulate_every
        return int(size)


def project_gradient(
    grads: list[torch.Tensor], reference: list[torch.Tensor]
) -> list[torch.Tensor]:
    """A-GEM: when g . g_ref < 0, g <- g - (g . g_ref / |g_ref|^2) g_ref."""
    dot = sum((g * r).sum() for g, r in zip(grads, reference))
    norm = sum((r * r).sum() for r in reference)
    if dot >= 0 or norm <= 0:
        return grads
    return [g - (dot / norm) * r for g, r in zip(grads, reference)]
