"""The Method contract, and the one generic method every named method is built from.

The driver calls ``begin_task`` / ``train_steps`` (in chunks, evaluating in between) /
``end_task`` for each task, then revokes the data handle. ``learn_task`` runs the three
for callers that do not evaluate mid-task. Methods never import the driver, the evaluator
or the results store.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass

import numpy as np

from corl_bench.protocol.guard import TaskData
from corl_bench.sequences import SequenceSpec, TaskSpec


@dataclass
class Footprint:
    """What a method keeps: for comparisons at equal memory."""

    parameters: int  # parameters kept across tasks: learners, per-task copies, generators
    trainable_parameters: int  # parameters updated by the optimizer at some point
    retained_samples: int  # transitions kept across tasks (replay memories)
    retained_bytes: int  # bytes of those samples plus any stored generators (with EMA copies)
    models: int = 1  # independent networks kept (separate: one per task; + each generator)

    def to_dict(self) -> dict:
        return asdict(self)


class Method(ABC):
    """A continual offline RL method, as the driver sees it."""

    name: str = "method"
    needs_task_id: bool = True  # at evaluation time
    needs_all_data: bool = False  # True only for non-continual references (multitask)
    reference: bool = False  # reported apart from continual methods, never ranked

    def __init__(self, sequence: SequenceSpec, config: dict, seed: int, device: str = "cpu"):
        self.sequence = sequence
        self.config = config
        self.seed = seed
        self.device = device

    @abstractmethod
    def begin_task(self, task: TaskSpec, data: TaskData) -> int:
        """Prepare to learn ``task``; return the number of update steps to run."""

    @abstractmethod
    def train_steps(self, steps: int) -> dict[str, float]:
        """Run ``steps`` updates on the current task; return mean losses."""

    def end_task(self) -> None:
        """Finish the task while its data is still readable (Fisher, pruning, ...)."""
        return None

    def learn_task(self, task: TaskSpec, data: TaskData) -> None:
        steps = self.begin_task(task, data)
        self.train_steps(steps)
        self.end_task()

    @abstractmethod
    def act(self, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        """Batched actions for raw observations of task ``task_id``, reproducible: a method
        that samples (a diffusion planner) draws from a stream seeded in ``begin_episodes``."""

    def begin_episodes(self, count: int, task_id: int | None) -> None:
        """Evaluation of ``count`` parallel episodes starts (history-based methods reset)."""
        return None

    def observe(self, rewards: np.ndarray, restarted: np.ndarray) -> None:
        """After each evaluation step: the rewards, and which env slots begin a new episode."""
        return None

    def end_episodes(self) -> None:
        """The evaluation that ``begin_episodes`` started is over (for a method that acts on
        several tasks at once, ``begin_episodes`` is called for each task first)."""
        return None

    acts_on_tasks: bool = False  # act_tasks may serve several tasks in one call
    # each row's action depends on its own observation (and the evaluation's seeded stream)
    # only, not on per-slot state such as a history: the evaluator then asks for the
    # running episodes' rows only
    acts_per_row: bool = False

    def act_tasks(self, groups: list[tuple[np.ndarray, int]]) -> list[np.ndarray]:
        """``act`` for several tasks at once: (raw observations, task id) per task, their actions
        in that order, each as its own ``act`` call would give them (up to float rounding)."""
        return [self.act(observations, task_id) for observations, task_id in groups]

    @abstractmethod
    def state_dict(self) -> dict: ...

    @abstractmethod
    def load_state_dict(self, state: dict) -> None: ...

    @abstractmethod
    def footprint(self) -> Footprint: ...
