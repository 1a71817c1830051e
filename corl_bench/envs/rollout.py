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
    """Run one episode per seed, in completion order; ``observe(rewards, restarted)`` is
    told after every step which slots start anew.

    With ``max_transitions`` the result is what ONE env would collect running the seeds in
    order until that many steps: the complete episodes of the shortest seed-order prefix
    that reaches the budget, the last one cut there (marked truncated), in seed order. A
    slot starts the next seed only while the steps of the finished and running episodes are
    below the budget, and running episodes finish, so every episode of that prefix is run
    in full; the result does not depend on the number of parallel envs (at the cost of at
    most ``num_envs - 1`` episodes run and dropped)."""
    n = venv.num_envs
    queue = list(enumerate(seeds))
    slots: list[Episode | None] = [None] * n
    order: dict[int, int] = {}  # id(episode) -> its index in ``seeds``
    rngs: list[np.random.Generator] = [np.random.default_rng(0)] * n
    committed = 0  # steps of the finished and running episodes

    def start(i: int) -> int:
        if not queue or (max_transitions is not None and committed >= max_transitions):
            slots[i] = None
            return 0
        index, seed = queue.pop(0)
        slots[i] = Episode(seed=seed)
        order[id(slots[i])] = index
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
    while any(slot is not None for slot in slots):
        actions = np.clip(np.asarray(act(observations, rngs), dtype=np.float64), low, high)
        observations, rewards, terminated, truncated, infos = venv.step(actions)
        success = np.asarray(infos["success"], dtype=float) >= 1.0 if "success" in infos else np.zeros(n, bool)
        for i, episode in enumerate(slots):
            if episode is None:
                continue
            committed += 1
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
    if max_transitions is None:
        return finished
    return _seed_order_prefix(sorted(finished, key=lambda e: order[id(e)]), max_transitions, record)


def _seed_order_prefix(episodes: list[Episode], budget: int, record: bool) -> list[Episode]:
    kept, total = [], 0
    for episode in episodes:
        if total >= budget:
            break
        cut = budget - total
        if episode.length > cut:
            _truncate(episode, cut, record)
        kept.append(episode)
        total += episode.length
    return kept


def _truncate(episode: Episode, length: int, record: bool) -> None:
    """Cut an episode to its first ``length`` steps (a time-out at the last kept step)."""
    if not record:
        raise ValueError("cutting an episode to a transition budget needs record=True")
    episode.length = length
    episode.observations = episode.observations[: length + 1]
    episode.success_steps = episode.success_steps[: length + 1]
    for name in ("actions", "rewards", "terminations", "truncations"):
        setattr(episode, name, getattr(episode, name)[:length])
    episode.truncations[-1] = not episode.terminations[-1]
    episode.episode_return = float(np.sum(episode.rewards))
    episode.success = bool(np.any(episode.success_steps))
