"""Seeding: one home for every seed the harness uses, with disjoint streams.

Offline data episodes, evaluation episodes and tuning runs draw their env seeds from
disjoint integer ranges, so no evaluation episode ever repeats a training episode.
"""

from __future__ import annotations

import random

import numpy as np
import torch

DATA_SEED_BASE = 0  # data episodes: [0, 10**8)
EVAL_SEED_BASE = 10**8  # evaluation episodes: [10**8, 2 * 10**8)
TUNING_SEED_OFFSET = 10_000  # tuning runs use run seeds >= this (evaluation seeds < it)
_STRIDE_RUN = 10**5
_STRIDE_TASK = 10**3


class RowStreams:
    """The noise of a batch whose consecutive row groups each draw from their own generator:
    ``randn((n1 + n2 + ..., *rest))`` is ``cat(randn((n1, *rest), generator=g1), ...)``, the
    draws each group's generator would make for its rows alone. Lets one batched sampler call
    serve several tasks, each on its own reproducible stream (evaluation of all tasks at once)."""

    def __init__(self, groups: list[tuple[torch.Generator, int]]):
        self.groups = [(generator, int(rows)) for generator, rows in groups]
        self.rows = sum(rows for _, rows in self.groups)

    def expanded(self, factor: int) -> RowStreams:
        """The streams of the same batch with every row repeated ``factor`` times in place
        (``repeat_interleave``, e.g. a learner's candidate actions per state): each group then
        has ``factor`` times its rows, still consecutive, drawn from its own generator as a
        task-by-task call that expanded its rows the same way draws them."""
        return RowStreams([(generator, rows * int(factor)) for generator, rows in self.groups])

    def multinomial(self, probabilities: torch.Tensor, samples: int) -> torch.Tensor:
        """``torch.multinomial`` without replacement, each group's rows on its own generator."""
        if probabilities.shape[0] != self.rows:
            raise ValueError(
                f"RowStreams serves batches of {self.rows} rows, not {probabilities.shape[0]}"
            )
        parts = probabilities.split([rows for _, rows in self.groups])
        return torch.cat(
            [
                torch.multinomial(part, samples, replacement=False, generator=generator)
                for part, (generator, _) in zip(parts, self.groups)
            ]
        )

    def randn(self, shape, device=None, dtype=None) -> torch.Tensor:
        shape = tuple(shape)
        if not shape or shape[0] != self.rows:
            raise ValueError(f"RowStreams serves batches of {self.rows} rows, not shape {shape}")
        return torch.cat(
            [
                torch.randn((rows, *shape[1:]), generator=generator, device=device, dtype=dtype)
                for generator, rows in self.groups
            ]
        )


def global_rng_state() -> dict:
    """The process-wide generators' states (torch's CPU, numpy's legacy, Python's): what a
    resumed job restores to draw what the uninterrupted one would have drawn."""
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_global_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def data_episode_seed(build_seed: int, episode: int) -> int:
    seed = DATA_SEED_BASE + build_seed * _STRIDE_RUN + episode
    if not DATA_SEED_BASE <= seed < EVAL_SEED_BASE:
        raise ValueError(f"data seed {seed} leaves the data range")
    return seed


def eval_episode_seeds(run_seed: int, task_index: int, episodes: int) -> list[int]:
    """The same seeds at every evaluation point of a run, so curves compare like with like."""
    if episodes > _STRIDE_TASK:
        raise ValueError(f"at most {_STRIDE_TASK} evaluation episodes per task")
    start = EVAL_SEED_BASE + (run_seed % 1000) * _STRIDE_RUN + task_index * _STRIDE_TASK
    return list(range(start, start + episodes))


def torch_generator(seed: int) -> torch.Generator:
    generator = torch.Generator()
    generator.manual_seed(seed)
    return generator
