"""Running seeded episodes in a vector env: one home for the loop the evaluator and the
dataset builders share.

Each episode has its own seed (from ``corl_bench.seeding``); a finished env is reset with
the next seed (autoreset is disabled, so nothing runs unseeded). ``act`` is called once
per env step for all parallel envs, with one generator per env slot seeded by that slot's
current episode seed, so stochastic actions depend on the episode, not on its slot.

Once the seeds run out, a slot whose episode ended idles: the vector env still steps it, but
nothing it does is recorded. With ``skip_idle`` the policy is asked for the running slots'
actions only (the idle ones get zeros): for a policy whose rows do not depend on each other
this is the same actions for less work, which an evaluation whose episodes end at different
steps (a hopper falls at 40 steps, another runs 1000) spends mostly on idle slots otherwise.
A policy that keeps per-slot state (a history) must see every slot, so it is off by default.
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


class EpisodeRunner:
    """The episode loop of one vector env, one step at a time (``run_episodes`` drives one;
    the evaluator drives several in lockstep, so one batched action call serves them all).

    ``observations`` are the envs' current observations, ``rngs`` each slot's generator;
    ``step(actions)`` advances every env once; ``done`` is True when no slot runs an episode.
    """

    def __init__(
        self,
        venv,
        seeds: list[int],
        record: bool = False,
        max_transitions: int | None = None,
        observe: Callable[[np.ndarray, np.ndarray], None] | None = None,
    ):
        self.venv = venv
        self.n = venv.num_envs
        self.record = record
        self.max_transitions = max_transitions
        self.observe = observe
        self.queue = list(enumerate(seeds))
        self.slots: list[Episode | None] = [None] * self.n
        self.order: dict[int, int] = {}  # id(episode) -> its index in ``seeds``
        self.rngs: list[np.random.Generator] = [np.random.default_rng(0)] * self.n
        self.committed = 0  # steps of the finished and running episodes
        self.finished: list[Episode] = []
        initial = [self._start(i) for i in range(self.n)]
        self.observations, _ = venv.reset(seed=initial)
        for i, episode in enumerate(self.slots):
            if episode is not None and record:
                episode.observations.append(self.observations[i])
                episode.success_steps.append(False)
        self.low, self.high = venv.single_action_space.low, venv.single_action_space.high

    def _start(self, i: int) -> int:
        if not self.queue or (
            self.max_transitions is not None and self.committed >= self.max_transitions
        ):
            self.slots[i] = None
            return 0
        index, seed = self.queue.pop(0)
        self.slots[i] = Episode(seed=seed)
        self.order[id(self.slots[i])] = index
        self.rngs[i] = np.random.default_rng(seed)
        return seed

    @property
    def done(self) -> bool:
        return all(slot is None for slot in self.slots)

    @property
    def active(self) -> np.ndarray:
        """(n,) bool: the slots running an episode (the others idle)."""
        return np.array([slot is not None for slot in self.slots], dtype=bool)

    def act_on_active(self, act: Callable[[np.ndarray, list], np.ndarray]) -> np.ndarray:
        """``act(observations, rngs)`` on the running slots only, zeros for the idle ones."""
        active = self.active
        if active.all():
            return np.asarray(act(self.observations, self.rngs))
        rows = np.asarray(
            act(self.observations[active], [r for r, a in zip(self.rngs, active) if a])
        )
        actions = np.zeros((self.n, *rows.shape[1:]), dtype=rows.dtype)
        actions[active] = rows
        return actions

    def step(self, actions) -> None:
        record, n = self.record, self.n
        actions = np.clip(np.asarray(actions, dtype=np.float64), self.low, self.high)
        observations, rewards, terminated, truncated, infos = self.venv.step(actions)
        success = (
            np.asarray(infos["success"], dtype=float) >= 1.0
            if "success" in infos
            else np.zeros(n, bool)
        )
        for i, episode in enumerate(self.slots):
            if episode is None:
                continue
            self.committed += 1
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
        if self.observe is not None:
            self.observe(np.asarray(rewards, dtype=np.float64), done)
        self.observations = observations
        if not done.any():
            return
        new_seeds = [0] * n
        for i in np.flatnonzero(done):
            if self.slots[i] is not None:
                self.finished.append(self.slots[i])
            new_seeds[i] = self._start(i)  # idle slots are reset too, so the vector env may step on
        self.observations, _ = self.venv.reset(seed=new_seeds, options={"reset_mask": done})
        for i in np.flatnonzero(done):
            if self.slots[i] is not None and record:
                self.slots[i].observations.append(self.observations[i])
                self.slots[i].success_steps.append(False)

    def episodes(self) -> list[Episode]:
        """The finished episodes: in completion order, or the seed-order prefix of the budget."""
        if self.max_transitions is None:
            return self.finished
        return _seed_order_prefix(
            sorted(self.finished, key=lambda e: self.order[id(e)]),
            self.max_transitions,
            self.record,
        )


def run_episodes(
    venv,
    act: ActFn,
    seeds: list[int],
    record: bool = False,
    max_transitions: int | None = None,
    observe: Callable[[np.ndarray, np.ndarray], None] | None = None,
    skip_idle: bool = False,
) -> list[Episode]:
    """Run one episode per seed, in completion order; ``observe(rewards, restarted)`` is
    told after every step which slots start anew; ``skip_idle``: ``act`` sees the running
    slots only (module docstring).

    With ``max_transitions`` the result is what ONE env would collect running the seeds in
    order until that many steps: the complete episodes of the shortest seed-order prefix
    that reaches the budget, the last one cut there (marked truncated), in seed order. A
    slot starts the next seed only while the steps of the finished and running episodes are
    below the budget, and running episodes finish, so every episode of that prefix is run
    in full; the result does not depend on the number of parallel envs (at the cost of at
    most ``num_envs - 1`` episodes run and dropped)."""
    runner = EpisodeRunner(venv, seeds, record, max_transitions, observe)
    while not runner.done:
        if skip_idle:
            runner.step(runner.act_on_active(act))
        else:
            runner.step(act(runner.observations, runner.rngs))
    return runner.episodes()


def run_together(
    runners: list[EpisodeRunner],
    act_all: Callable[[list[int], list[np.ndarray]], list],
    skip_idle: bool = False,
) -> None:
    """Step several runners in lockstep until each is done: every step, one
    ``act_all(indices, observations)`` call for the runners still running (their indices in
    ``runners`` and their current observations: with ``skip_idle``, their running slots'
    only, the idle ones stepped with zeros) returns their actions, in that order."""
    while True:
        running = [i for i, runner in enumerate(runners) if not runner.done]
        if not running:
            return
        masks = [runners[i].active if skip_idle else None for i in running]
        observations = [
            runners[i].observations if mask is None else runners[i].observations[mask]
            for i, mask in zip(running, masks)
        ]
        actions = act_all(running, observations)
        for i, mask, action in zip(running, masks, actions):
            if mask is not None and not mask.all():
                rows = np.asarray(action)
                full = np.zeros((runners[i].n, *rows.shape[1:]), dtype=rows.dtype)
                full[mask] = rows
                action = full
            runners[i].step(action)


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
