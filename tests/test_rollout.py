"""The episode loop: with ``skip_idle`` a policy whose rows are independent is asked for the
running episodes' rows only, and the episodes are the same as when it is asked for every
slot; a method with a per-episode history always sees every slot."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.spaces import Box

from corl_bench.envs.rollout import EpisodeRunner, run_episodes, run_together


class CountdownEnvs:
    """A vector env whose episode with seed s lasts s % 7 + 1 steps; the observation is
    (seed, steps so far), the reward the action's first entry plus the seed."""

    def __init__(self, n: int):
        self.num_envs = n
        self.single_action_space = Box(-1.0, 1.0, (2,), np.float32)
        self.seeds = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)

    def _observations(self):
        return np.stack([self.seeds, self.steps], axis=1).astype(np.float64)

    def reset(self, seed, options=None):
        mask = np.ones(self.num_envs, bool) if options is None else options["reset_mask"]
        for i in np.flatnonzero(mask):
            self.seeds[i], self.steps[i] = seed[i], 0
        return self._observations(), {}

    def step(self, actions):
        self.steps += 1
        rewards = np.asarray(actions)[:, 0] + self.seeds
        terminated = self.steps >= self.seeds % 7 + 1
        return self._observations(), rewards, terminated, np.zeros(self.num_envs, bool), {}


def _policy(asked: list[int]):
    def act(observations, rngs):
        asked.append(len(observations))
        assert len(rngs) == len(observations)
        # depends on each row alone: the episode's seed and its step
        return np.tanh(np.stack([observations[:, 1] * 0.1, observations[:, 0] * 0.01], axis=1))

    return act


def _summary(episodes):
    return sorted((e.seed, e.length, e.episode_return) for e in episodes)


def _same_episodes(a, b) -> bool:
    """The same seeds and lengths, and returns within 1e-9 (not their bits: numpy's tanh may
    take another vector path for another row count)."""
    first, second = _summary(a), _summary(b)
    return [x[:2] for x in first] == [x[:2] for x in second] and [
        x[2] for x in first
    ] == pytest.approx([x[2] for x in second], abs=1e-9)


def test_skip_idle_asks_for_the_running_rows_only_and_changes_no_episode():
    seeds = [3, 10, 4, 20]  # lengths 4, 4, 5, 7 on 3 envs: slots idle at the end
    everyone, running = [], []
    full = run_episodes(CountdownEnvs(3), _policy(everyone), seeds)
    skipped = run_episodes(CountdownEnvs(3), _policy(running), seeds, skip_idle=True)
    assert _same_episodes(full, skipped)
    assert set(everyone) == {3} and len(everyone) == len(running)
    assert min(running) == 1 and sum(running) == sum(e.length for e in full) < sum(everyone)


def test_run_together_skips_each_runners_idle_slots():
    def runners():
        return [EpisodeRunner(CountdownEnvs(3), [1, 5]), EpisodeRunner(CountdownEnvs(2), [6])]

    def act_all(asked):
        def act(indices, observations):
            asked.append([len(o) for o in observations])
            return [_policy([])(o, [None] * len(o)) for o in observations]

        return act

    plain, skipped = runners(), runners()
    asked_plain, asked_skipped = [], []
    run_together(plain, act_all(asked_plain))
    run_together(skipped, act_all(asked_skipped), skip_idle=True)
    for a, b in zip(plain, skipped):
        assert _same_episodes(a.episodes(), b.episodes())
    assert asked_plain[0] == [3, 2] and asked_skipped[0] == [2, 1]  # one of 3 and 2 slots idle
    assert sum(map(sum, asked_skipped)) == sum(e.length for r in skipped for e in r.episodes())


@pytest.mark.parametrize(
    "name, per_row", [("ewc", True), ("finetune", True), ("vqcd", True), ("l2m", False)]
)
def test_only_methods_without_a_history_are_asked_for_the_running_rows(cw3, name, per_row):
    from corl_bench.config import resolve_config
    from corl_bench.methods.catalog import create_method

    method = create_method(resolve_config(name, cw3, "smoke"), cw3, 0, "cpu")
    assert method.acts_per_row is per_row
    compiled = create_method(resolve_config(name, cw3, "smoke", ["run.compile=default"]), cw3, 0)
    assert compiled.acts_per_row is False  # compiled per batch shape: every row, every step
