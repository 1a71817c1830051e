"""Evaluation: the tasks of the sequence (seen and unseen, or the first ``count``), in
vectorized envs.

Episodes use seeds from ``seeding.eval_episode_seeds`` (disjoint from data seeds), the same
seeds at every evaluation point. Each env step is one batched ``method.act`` call for the
parallel envs: those still running an episode, where the method acts on each row alone
(``method.acts_per_row``: no per-episode history; an env whose episode ended while others
run idles unasked), else all of them. Task-aware by default; task-agnostic runs withhold
the task id.

A method that can act on several tasks in one call (``method.acts_on_tasks``: one network for
every task, no per-episode history) has all tasks of an evaluation stepped in lockstep, one
``method.act_tasks`` call per env step for the envs of every task still running: a diffusion
planner's fixed per-call cost (10 DDIM steps of U-Net calls) is paid once per step instead of
once per task. Each task keeps its own envs, episode seeds and noise stream, so its episodes
are those of a task-by-task evaluation (equal up to the float rounding of a larger batch).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from corl_bench.data.references import (
    goal_reference,
    load_reference_scores,
    reference_for,
    resolve_pair,
)
from corl_bench.envs import make_vector_env
from corl_bench.envs.rollout import EpisodeRunner, run_episodes, run_together
from corl_bench.seeding import eval_episode_seeds
from corl_bench.sequences import SequenceSpec, TaskSpec


@dataclass
class TaskScore:
    score: float
    mean_return: float
    episodes: int
    normalized: float | None = None  # second value, where the task has one (normalized_score)
    lengths: tuple[int, ...] = ()  # each episode's steps, in seed order (a fall shows here)


def score_episodes(
    task: TaskSpec,
    returns: np.ndarray,
    successes: np.ndarray,
    references: dict,
    pair: str | None = None,
) -> float:
    """The task's score from its episodes: success rate, mean return, or D4RL-normalized
    return against the ``pair`` of reference returns (default: the file's default pair)."""
    if task.score == "success_rate":
        return float(np.mean(successes))
    if task.score == "mean_return":
        return float(np.mean(returns))
    if task.score == "d4rl_normalized":
        low, high = reference_for(references, task.env_id, resolve_pair(references, pair))
        return float((np.mean(returns) - low) / (high - low))
    raise ValueError(f"unknown score '{task.score}' for task {task.name}")


def normalized_score(task: TaskSpec, returns: np.ndarray, references: dict) -> float | None:
    """A second reported value for tasks scored by their mean return whose goal has reference
    returns (Ant-dir): ``(R - random) / (behavior - random)``, 0 at uniform random actions and
    1 at the shipped behavior policy (datasets/reference_scores.yaml); None for other tasks."""
    if task.score != "mean_return":
        return None
    reference = goal_reference(references, task.env_id, task.env_kwargs.get("goal"))
    if reference is None:
        return None
    low, high = reference
    return float((np.mean(returns) - low) / (high - low))


class Evaluator:
    def __init__(
        self,
        sequence: SequenceSpec,
        episodes: int,
        num_envs: int,
        run_seed: int,
        task_agnostic: bool = False,
        asynchronous: bool = False,
        progress: bool = False,
        reference_scores: str | None = None,
    ):
        self.sequence = sequence
        self.episodes = int(episodes)
        self.num_envs = max(1, min(int(num_envs), self.episodes))
        self.run_seed = run_seed
        self.task_agnostic = task_agnostic
        self.asynchronous = asynchronous
        self.progress = progress
        self.references = load_reference_scores()
        self.reference_pair = resolve_pair(self.references, reference_scores)
        self._envs: dict[int, object] = {}
        self.together = True  # lockstep evaluation for methods that act on several tasks at once
        self.skip_idle = True  # ask for the running episodes' rows only, where the method may
        self.env_steps = 0
        self.seconds = 0.0

    def _venv(self, task: TaskSpec):
        if task.index not in self._envs:
            self._envs[task.index] = make_vector_env(task, self.num_envs, self.asynchronous)
        return self._envs[task.index]

    def evaluate(self, method, count: int | None = None) -> list[TaskScore]:
        """The first ``count`` tasks of the sequence (all by default), in order."""
        tasks = self.sequence.tasks[:count]
        if self.together and len(tasks) > 1 and not self.task_agnostic and method.acts_on_tasks:
            return self.evaluate_together(method, tasks)
        tasks = tqdm(tasks, desc="evaluate", unit="task", leave=False, disable=not self.progress)
        return [self.evaluate_task(method, task) for task in tasks]

    def evaluate_together(self, method, tasks: list[TaskSpec]) -> list[TaskScore]:
        """Every task's episodes in lockstep, one ``method.act_tasks`` call per env step."""
        started = time.perf_counter()
        runners = []
        for task in tasks:
            venv = self._venv(task)
            method.begin_episodes(venv.num_envs, task.index)  # the task's own noise stream
            runners.append(
                EpisodeRunner(venv, eval_episode_seeds(self.run_seed, task.index, self.episodes))
            )

        def act_all(indices, observations):
            actions = method.act_tasks(
                [(obs, tasks[i].index) for i, obs in zip(indices, observations)]
            )
            return [np.asarray(a)[:, : tasks[i].act_dim] for i, a in zip(indices, actions)]

        try:
            run_together(runners, act_all, skip_idle=self.skip_idle and method.acts_per_row)
        finally:
            method.end_episodes()
        self.seconds += time.perf_counter() - started
        scores = []
        for task, runner in zip(tasks, runners):
            episodes = runner.episodes()
            self.env_steps += sum(e.length for e in episodes)
            scores.append(self._score(task, episodes))
        return scores

    def evaluate_task(self, method, task: TaskSpec) -> TaskScore:
        started = time.perf_counter()
        task_id = None if self.task_agnostic else task.index

        def act(observations, _rngs):  # the method's actions are deterministic
            return np.asarray(method.act(observations, task_id))[:, : task.act_dim]

        venv = self._venv(task)
        method.begin_episodes(venv.num_envs, task_id)
        try:
            episodes = run_episodes(
                venv,
                act,
                eval_episode_seeds(self.run_seed, task.index, self.episodes),
                observe=method.observe,
                skip_idle=self.skip_idle and method.acts_per_row,
            )
        finally:
            method.end_episodes()
        self.env_steps += sum(e.length for e in episodes)
        self.seconds += time.perf_counter() - started
        return self._score(task, episodes)

    def _score(self, task: TaskSpec, episodes) -> TaskScore:
        ordered = sorted(episodes, key=lambda e: e.seed)
        returns = np.array([e.episode_return for e in ordered])
        successes = np.array([e.success for e in ordered], dtype=float)
        return TaskScore(
            score=score_episodes(task, returns, successes, self.references, self.reference_pair),
            mean_return=float(returns.mean()),
            episodes=len(episodes),
            normalized=normalized_score(task, returns, self.references),
            lengths=tuple(int(e.length) for e in ordered),
        )

    @property
    def steps_per_second(self) -> float:
        return self.env_steps / self.seconds if self.seconds else 0.0

    def close(self) -> None:
        for venv in self._envs.values():
            venv.close()
        self._envs.clear()
