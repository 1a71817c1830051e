"""Dataset builders that need no internet.

Continual World: Meta-World's scripted expert policies rolled out with Gaussian action
noise. The noise level defines the quality; the measured success rates are recorded in
every dataset's metadata (see datasets/README.md for the levels and the rates measured).
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np
from tqdm import tqdm

from corl_bench import __version__
from corl_bench.data import store
from corl_bench.envs import make_env
from corl_bench.errors import unknown_choice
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
) -> list[str]:
    """Build each distinct task's dataset that is missing (all of them with ``force``)."""
    return list(ensure_sequence_data(sequence, quality, size, progress, force).values())


def build_logged(
    task: TaskSpec, quality: str, size: dict, progress: bool, log=None, which: str = ""
) -> str:
    """:func:`build_task_dataset` with one ``log`` line before the build and one after it
    (``log``: a ``corl_bench.progress.ProgressLog``; ``which``: e.g. "2/3")."""
    started = time.monotonic()
    if log is not None:
        log.line(
            f"data build {task.name} [{quality}]{f' ({which})' if which else ''}: "
            f"{task_dataset_id(task, quality, size)}",
            always=True,
        )
    dataset = build_task_dataset(task, quality, size, progress)
    if log is not None:
        log.line(
            f"data built {task.name} [{quality}] in {format_duration(time.monotonic() - started)}",
            always=True,
        )
    return dataset


def ensure_sequence_data(
    sequence: SequenceSpec,
    quality: str | None,
    size: dict,
    progress: bool = True,
    force: bool = False,
    sources: dict[str, str | None] | None = None,
    log=None,
) -> dict[str, str]:
    """Source per task name: the task's named source (sequences.yaml or ``--set
    data.sources.TASK=...``) or our built dataset, building whatever is missing.
    ``size`` holds ``dataset_episodes`` (Meta-World) and ``dataset_transitions`` (MuJoCo).
    ``log`` (a ``corl_bench.progress.ProgressLog``): one line before and after each build."""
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
    bar = tqdm(
        total=len(missing),
        desc=f"datasets {sequence.name} [{quality}]",
        unit="task",
        disable=not progress or not missing,
    )
    for task in distinct.values():
        if task in missing:
            which = f"{missing.index(task) + 1}/{len(missing)}"
            build_logged(task, quality, size, progress, log, which)
            bar.update(1)
        ids[task.name] = task_dataset_id(task, quality, size)
    bar.close()
    return {task.name: ids[task.name] for task in sequence.tasks}
