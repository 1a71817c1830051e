"""Dataset builders that need no internet.

Continual World: Meta-World's scripted expert policies rolled out with Gaussian action
noise. The noise level defines the quality; the measured success rates are recorded in
every dataset's metadata (see datasets/README.md for the levels and the rates measured).
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np
from tqdm import tqdm

from corl_bench import __version__
from corl_bench.data import store
from corl_bench.envs import make_env
from corl_bench.errors import UsageError, unknown_choice
from corl_bench.progress import format_duration
from corl_bench.seeding import data_episode_seed
from corl_bench.sequences import SequenceSpec, TaskSpec

# Gaussian action-noise std per quality (actions in [-1, 1], clipped after the noise).
# "mixed" alternates expert and medium episodes (half each), like D4RL's medium-expert.
METAWORLD_NOISE = {"expert": 0.1, "medium": 1.0}
METAWORLD_QUALITIES = ("expert", "medium", "mixed")


def scripted_policy(task_name: str):
    """Meta-World's scripted expert for a v3 task (``push-wall-v3`` -> SawyerPushWallV3Policy)."""
    from metaworld import policies

    stem = "".join(part.capitalize() for part in task_name.split("-")[:-1])
    aliases = {"PegInsertSide": "PegInsertionSide"}
    name = f"Sawyer{aliases.get(stem, stem)}V3Policy"
    if not hasattr(policies, name):
        raise ValueError(f"Meta-World has no scripted policy {name} for {task_name}")
    return getattr(policies, name)()


def episode_noise(quality: str, episode: int) -> float:
    if quality == "mixed":
        return METAWORLD_NOISE["expert" if episode % 2 == 0 else "medium"]
    return METAWORLD_NOISE[quality]


def rollout_scripted_episode(env, policy, seed: int, noise: float, episode_length: int) -> dict:
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, success_steps = [obs], [], [], [False]
    terminations, truncations = [], []
    for _ in range(episode_length):
        action = policy.get_action(obs) + noise * rng.standard_normal(env.action_space.shape)
        action = np.clip(action, env.action_space.low, env.action_space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(float(reward))
        success_steps.append(bool(info.get("success", 0.0) >= 1.0))
        terminations.append(bool(terminated))
        truncations.append(bool(truncated))
        if terminated or truncated:
            break
    truncations[-1] = truncations[-1] or not terminations[-1]
    return {
        "seed": seed,
        "observations": np.asarray(observations),
        "actions": np.asarray(actions),
        "rewards": np.asarray(rewards),
        "terminations": np.asarray(terminations),
        "truncations": np.asarray(truncations),
        "success_steps": np.asarray(success_steps),
        "success": any(success_steps),
    }


def build_metaworld_dataset(
    task: TaskSpec, quality: str, episodes: int, build_seed: int = 0, progress: bool = True
) -> str:
    if quality not in METAWORLD_QUALITIES:
        raise unknown_choice("quality", quality, list(METAWORLD_QUALITIES))
    dataset = store.dataset_id(task.kind, task.name, quality, f"{episodes}ep")
    env = make_env(task)
    policy = scripted_policy(task.name)
    started = time.perf_counter()
    rollouts = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the scripted policies warn about their own gains
        for e in tqdm(
            range(episodes),
            desc=f"build {task.name} [{quality}]",
            disable=not progress,
            leave=False,
            unit="ep",
        ):
            seed = data_episode_seed(build_seed, e)
            rollouts.append(
                rollout_scripted_episode(
                    env, policy, seed, episode_noise(quality, e), task.episode_length
                )
            )
    env.close()
    elapsed = time.perf_counter() - started
    returns = np.array([r["rewards"].sum() for r in rollouts])
    successes = np.array([r["success"] for r in rollouts], dtype=float)
    transitions = int(sum(len(r["actions"]) for r in rollouts))
    metadata = {
        "builder": "metaworld-scripted-expert",
        "builder_version": __version__,
        "description": (
            f"{task.name}: Meta-World scripted expert with Gaussian action noise ({quality})"
        ),
        "task": task.name,
        "env_kind": task.kind,
        "quality": quality,
        "noise_std": {q: METAWORLD_NOISE[q] for q in METAWORLD_NOISE}
        if quality == "mixed"
        else METAWORLD_NOISE[quality],
        "episode_length": task.episode_length,
        "episodes": episodes,
        "transitions": transitions,
        "build_seed": build_seed,
        "episode_seeds": [int(r["seed"]) for r in rollouts],
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "success_rate": float(successes.mean()),
        "build_seconds": round(elapsed, 3),
        "transitions_per_second": round(transitions / max(elapsed, 1e-9), 1),
    }
    env_for_spaces = make_env(task)
    store.write_dataset(
        dataset, rollouts, env_for_spaces.observation_space, env_for_spaces.action_space, metadata
    )
    env_for_spaces.close()
    return dataset


def task_dataset_id(task: TaskSpec, quality: str, size: dict) -> str:
    """Our dataset id for a task: Meta-World data is sized in episodes, MuJoCo in transitions."""
    if task.kind == "metaworld":
        return store.dataset_id(task.kind, task.name, quality, f"{int(size['dataset_episodes'])}ep")
    from corl_bench.data.mujoco_builder import mujoco_dataset_id

    return mujoco_dataset_id(task, quality, int(size["dataset_transitions"]))


def build_task_dataset(task: TaskSpec, quality: str, size: dict, progress: bool = True) -> str:
    if task.kind == "metaworld":
        return build_metaworld_dataset(
            task, quality, int(size["dataset_episodes"]), progress=progress
        )
    from corl_bench.data.mujoco_builder import build_mujoco_dataset

    return build_mujoco_dataset(task, quality, int(size["dataset_transitions"]), progress=progress)


def missing_inputs(sequence: SequenceSpec, sources: dict | None = None) -> str | None:
    """Why a sequence's data cannot be built here yet (None when it can)."""
    from corl_bench.data.mujoco_builder import behavior_name, behavior_root

    sources = sources or {}
    lacking = sorted(
        {
            behavior_name(t)
            for t in sequence.tasks
            if t.kind != "metaworld"
            and not (t.source or sources.get(t.name))
            and not (behavior_root() / behavior_name(t) / "levels.json").exists()
        }
    )
    if lacking:
        return (
            f"no shipped behavior policy for {', '.join(lacking)} (datasets/behavior/); "
            "name a source per task"
        )
    return None


def _stale(task: TaskSpec, dataset: str, progress: bool) -> bool:
    """A MuJoCo dataset built from behavior snapshots that were since replaced is rebuilt."""
    if task.kind == "metaworld":
        return False
    from corl_bench.data.mujoco_builder import stale_reason

    reason = stale_reason(dataset, task)
    if reason:
        print(f"corl-bench: rebuilding {reason}", file=sys.stderr)
    return reason is not None


def default_quality(sequence: SequenceSpec) -> str:
    return sequence.tasks[0].quality or "expert"


def build_sequence_data(
    sequence: SequenceSpec,
    quality: str | None,
    size: dict,
    force: bool = False,
    progress: bool = True,
    workers: int = 1,
    log=None,
) -> list[str]:
    """Build each distinct task's dataset that is missing (all of them with ``force``),
    up to ``workers`` at once (``log``: a line before and after each build)."""
    return list(
        ensure_sequence_data(
            sequence, quality, size, progress, force, log=log, workers=workers
        ).values()
    )


def ensure_sequence_data(
    sequence: SequenceSpec,
    quality: str | None,
    size: dict,
    progress: bool = True,
    force: bool = False,
    sources: dict[str, str | None] | None = None,
    log=None,
    workers: int = 1,
) -> dict[str, str]:
    """Source per task name: the task's named source (sequences.yaml or ``--set
    data.sources.TASK=...``) or our built dataset, building whatever is missing.
    ``size`` holds ``dataset_episodes`` (Meta-World) and ``dataset_transitions`` (MuJoCo).
    ``log`` (a ``corl_bench.progress.ProgressLog``): one line before and after each build;
    ``workers``: how many datasets are built at once (:func:`build_missing`)."""
    sequence.require_available()
    quality = quality or default_quality(sequence)
    sources = {t.name: t.source for t in sequence.tasks} | {
        k: v for k, v in (sources or {}).items() if v
    }
    ids: dict[str, str] = {name: source for name, source in sources.items() if source}
    distinct = {t.name: t for t in sequence.tasks if t.name not in ids}
    missing = [
        t
        for t in distinct.values()
        if force
        or not store.exists(task_dataset_id(t, quality, size))
        or _stale(t, task_dataset_id(t, quality, size), progress)
    ]
    build_missing(
        [(t, quality) for t in missing],
        size,
        progress,
        log,
        workers,
        desc=f"datasets {sequence.name} [{quality}]",
    )
    for task in distinct.values():
        ids[task.name] = task_dataset_id(task, quality, size)
    return {task.name: ids[task.name] for task in sequence.tasks}


def _start_line(task: TaskSpec, quality: str, size: dict, which: str) -> str:
    return (
        f"data build {task.name} [{quality}]{f' ({which})' if which else ''}: "
        f"{task_dataset_id(task, quality, size)}"
    )


def _done_line(task: TaskSpec, quality: str, seconds: float) -> str:
    return f"data built {task.name} [{quality}] in {format_duration(seconds)}"


def build_logged(
    task: TaskSpec, quality: str, size: dict, progress: bool, log=None, which: str = ""
) -> str:
    """:func:`build_task_dataset` with one ``log`` line before the build and one after it
    (``log``: a ``corl_bench.progress.ProgressLog``; ``which``: e.g. "2/3")."""
    started = time.monotonic()
    if log is not None:
        log.line(_start_line(task, quality, size, which), always=True)
    dataset = build_task_dataset(task, quality, size, progress)
    if log is not None:
        log.line(_done_line(task, quality, time.monotonic() - started), always=True)
    return dataset


def _start_build_worker(threads: int, parent: int) -> None:
    """A spawned build process's set-up: the torch threads a job worker gets, and a stop if
    the command that started it dies, as a job worker does (a dataset is complete only once
    its sidecar is written, so a build cut short counts as absent)."""
    from corl_bench.executors import exit_with_parent
    from corl_bench.threads import set_torch_threads

    exit_with_parent(parent)
    set_torch_threads(threads, interop=True)


def _build_in_worker(task: TaskSpec, quality: str, size: dict) -> str:
    """A spawned process's build (no progress bar: several would share one terminal)."""
    return build_task_dataset(task, quality, size, progress=False)


def build_missing(
    builds: list[tuple[TaskSpec, str]],
    size: dict,
    progress: bool = True,
    log=None,
    workers: int = 1,
    desc: str = "datasets",
) -> None:
    """Build each ``(task, quality)`` dataset of ``builds``, with a ``log`` line before and
    after each (:func:`build_logged`). With ``workers`` > 1, up to that many are built at
    once, each in its own spawned process with the torch threads a job worker gets
    (``CORL_BENCH_THREADS``, else 1): a build is a single-core rollout, so one build leaves
    the other cores of the machine idle. A dataset is a pure function of its
    task, quality and size (its seeds are derived from them), so its bytes do not depend on
    the process or the order it was built in. A failed build raises its error once the
    builds already under way have finished (each is written atomically, so none is left
    half-written); the ones not yet begun are not started."""
    if workers < 1:
        raise UsageError(f"--jobs must be at least 1, got {workers}")
    bar = tqdm(total=len(builds), desc=desc, unit="task", disable=not progress or not builds)
    count = len(builds)
    if workers == 1 or count < 2:
        for number, (task, quality) in enumerate(builds, start=1):
            build_logged(task, quality, size, progress, log, f"{number}/{count}")
            bar.update(1)
        bar.close()
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from corl_bench.threads import torch_threads

    waiting = list(enumerate(builds, start=1))
    running: dict = {}
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=min(workers, count),
        mp_context=spawn,
        initializer=_start_build_worker,
        initargs=(torch_threads(), os.getpid()),
    ) as pool:

        def start_next() -> None:
            number, (task, quality) = waiting.pop(0)
            if log is not None:
                log.line(_start_line(task, quality, size, f"{number}/{count}"), always=True)
            future = pool.submit(_build_in_worker, task, quality, size)
            running[future] = (task, quality, time.monotonic())

        try:
            while waiting and len(running) < min(workers, count):
                start_next()
            while running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    task, quality, started = running.pop(future)
                    future.result()  # a failed build raises here
                    if log is not None:
                        log.line(_done_line(task, quality, time.monotonic() - started), always=True)
                    bar.update(1)
                    if waiting:
                        start_next()
        finally:
            waiting.clear()
            bar.close()
