"""Continual Diffuser's experience rehearsal (CoD; Hu et al. 2024, github JF-Hu/Continual_Diffuser).

CoD keeps a small share of every finished task's training windows and, while it learns a
later task, gives a whole batch to one past task every ``every``-th learner batch (batches,
not optimizer updates, as CoD's ``self.step`` counts them: at 2 batches per update the first
batch of every 7th update; ``trainer/task_cond_diffuser_trainer.py`` ``get_batch_data``,
FullFineTune branch; ``config/hyperparameter.py``: ``rehearsal_frequency = 14``,
``rehearsal_sample_bound = 0.01``, ``partial_rehearsal = True``). What differs from ``replay``:

- the memory is a share of each task's data, at least ``min_batches`` batches
  (CoD: ``max(int(len(windows) * 0.01), 2 * batch_size)`` windows), not a reservoir of fixed
  capacity over all tasks;
- rehearsal replaces whole batches at a fixed rate, counted over the whole run (CoD's global
  ``step % rehearsal_frequency == 0`` once the second task has started), instead of a share
  of every batch; with ``partial`` (CoD's default) the batch comes from one past task drawn
  uniformly, otherwise each past task contributes a full batch (CoD's
  ``get_rehearsal_buffer_from_all_previous_tasks``);
- a rehearsal batch draws its rows without replacement from that task's kept rows.
"""

from __future__ import annotations

import numpy as np
import torch

from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy
from corl_bench.protocol.memory import ReplayMemory


@register_strategy("rehearsal")
class ExperienceRehearsal(Strategy):
    def setup(self) -> None:
        super().setup()
        self.share = float(self.config.get("keep_share", 0.01))
        self.min_batches = int(self.config.get("min_batches", 2))
        self.every = int(self.config.get("every", 14))
        self.partial = bool(self.config.get("partial", True))
        if not 0.0 < self.share <= 1.0:
            raise ValueError("rehearsal keep_share must be in (0, 1]")
        if self.every < 1 or self.min_batches < 1:
            raise ValueError("rehearsal every and min_batches must be at least 1")
        self.memories: list[ReplayMemory] = []  # one per finished task, in task order
        self.updates = 0  # learner batches drawn over the whole run (CoD's global step)
        self._rng = np.random.default_rng(self.method.seed + 29)

    def kept_rows(self, size: int) -> int:
        """CoD: max(int(windows * rehearsal_sample_bound), 2 * batch_size), at most the data."""
        return min(size, max(int(size * self.share), self.min_batches * self.method.batch_size))

    def rehearsing(self) -> bool:
        """Whether the next learner batch is a rehearsal batch."""
        return bool(self.memories) and self.updates % self.every == 0

    def batch(self, data, rng, batch_size):
        rehearse = self.rehearsing()
        self.updates += 1
        if not rehearse:
            return super().batch(data, rng, batch_size)
        memories = (
            [self.memories[int(self._rng.integers(len(self.memories)))]]
            if self.partial
            else self.memories
        )
        parts = [m.sample(min(batch_size, len(m)), self._rng, replace=False) for m in memories]
        device = self.method.device
        return {
            k: torch.cat([torch.as_tensor(p[k], device=device) for p in parts]) for k in parts[0]
        }

    def on_task_end(self, task, data) -> None:
        memory = ReplayMemory(None, seed=self.method.seed + 1000 + task.index)
        rows = self.kept_rows(sum(data.sizes()))
        batch = self.method.aligned_batch(data, self._rng, rows, position=0)
        memory.add({k: v.detach().cpu().numpy() for k, v in batch.items()})
        self.memories.append(memory)

    def retained(self) -> tuple[int, int]:
        return sum(len(m) for m in self.memories), sum(m.nbytes for m in self.memories)

    def state_dict(self) -> dict:
        return {
            **super().state_dict(),
            "memories": [m.state_dict() for m in self.memories],
            "updates": self.updates,
            "rng": self._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.memories = []
        for memory_state in state["memories"]:
            memory = ReplayMemory(None)
            memory.load_state_dict(memory_state)
            self.memories.append(memory)
        self.updates = int(state["updates"])
        self._rng.bit_generator.state = state["rng"]
