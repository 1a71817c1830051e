"""Running seeded episodes in a vector env: one home for the loop the evaluator and the
dataset builders share.

Each episode has its own seed (from ``corl_bench.seeding``); a finished env is reset with
the next seed (autoreset is disabled, so nothing runs unseeded). ``act`` is called once
per env step for all parallel envs, with one generator per env slot seeded by that slot's
current episode seed, so stochastic actions depend on the episode, not on its slot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

ActFn = Callable[[np.ndarray, list[np.random.Generator]], np.ndarray]


@dataclass
class Episode:
    seed: int
    episode_return: float = 0.0
    success: bool = False
    length: int = 0
    observations: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminations: list = field(default_factory=list)
    truncations: list = field(default_factory=list)
    success_steps: list = field(default_factory=list)

    def as_arrays(self) -> dict:
        return {
            "seed": self.seed,
            "observations": np.asarray(self.observations),
            "actions": np.asarray(self.actions, dtype=np.float32),
            "rewards": np.asarray(self.rewards, dtype=np.float64),
            "terminations": np.asarray(self.terminations, dtype=bool),
            "truncations": np.asarray(self.truncations, dtype=bool),
            "success_steps": np.asarray(self.success_steps, dtype=bool),
            "success": self.success,
        }


def run_episodes(
    venv,
    act: ActFn,
    seeds: list[int],
    record: bool = False,
    max_transitions: int | None = None,
    observe: Callable[[np.ndarray, np.ndarray], None] | None = None,
) -> list[Episode]:
    """Run one episode per seed (or until ``max_transitions`` steps, cutting the episodes
    still running then, marked as truncated). Returns the episodes in completion order.
    ``observe(rewards, restarted)`` is told after every step which slots start anew."""
    n = venv.num_envs
    queue = list(seeds)
    slots: list[Episode | None] = [None] * n
    rngs: list[np.random.Generator] = [np.random.default_rng(0)] * n

    def start(i: int) -> int:
        if not queue:
            slots[i] = None
            return 0
        seed = queue.pop(0)
        slots[i] = Episode(seed=seed)
        rngs[i] = np.random.default_rng(seed)
        return seed

    initial = [start(i) for i in range(n)]
    observations, _ = venv.reset(seed=initial)
    for i, episode in enumerate(slots):
        if episode is not None and record:
            episode.observations.append(observations[i])
            episode.success_steps.append(False)
    low, high = venv.single_action_space.low, venv.single_action_space.high
    finished: list[Episode] = []
    taken = 0
    while any(slot is not None for slot in slots):
        actions = np.clip(np.asarray(act(observations, rngs), dtype=np.float64), low, high)
        observations, rewards, terminated, truncated, infos = venv.step(actions)
        success = np.asarray(infos["success"], dtype=float) >= 1.0 if "success" in infos else np.zeros(n, bool)
        budget_hit = False
        for i, episode in enumerate(slots):
            if episode is None:
                continue
            taken += 1
            episode.length += 1
            episode.episode_return += float(rewards[i])
            episode.success |= bool(success[i])
            if record:
                episode.observations.append(observations[i])
                episode.actions.append(np.asarray(actions[i], dtype=np.float32))
                episode.rewards.append(float(rewards[i]))
                episode.terminations.append(bool(terminated[i]))
                episode.truncations.append(bool(truncated[i]))
                episode.success_steps.append(bool(success[i]))
            if max_transitions is not None and taken >= max_transitions:
                budget_hit = True
                break
        if budget_hit:
            for episode in slots:
                if episode is not None and episode.length:
                    if record and not episode.terminations[-1]:
                        episode.truncations[-1] = True
                    finished.append(episode)
            return finished
        done = np.logical_or(terminated, truncated)
        if observe is not None:
            observe(np.asarray(rewards, dtype=np.float64), done)
        if not done.any():
            continue
        new_seeds = [0] * n
        for i in np.flatnonzero(done):
            if slots[i] is not None:
                finished.append(slots[i])
            new_seeds[i] = start(i)  # idle slots are reset too, so the vector env may step on
        observations, _ = venv.reset(seed=new_seeds, options={"reset_mask": done})
        for i in np.flatnonzero(done):
            if slots[i] is not None and record:
                slots[i].observations.append(observations[i])
                slots[i].success_steps.append(False)
    return finished
