"""D4RL-style MuJoCo (and Ant-dir) datasets rebuilt offline from shipped behavior policies.

The behavior policies are SAC snapshots (``corl_bench.data.behavior``) exported into
``datasets/behavior/<name>/``: every snapshot of the training run plus ``levels.json``
naming the medium and expert snapshots. Quality levels (D4RL's definitions, and where we
approximate them):

- ``random``: uniform random actions (D4RL rolls out a randomly initialized policy);
- ``medium`` / ``expert``: rollouts of the medium snapshot (about a third of the expert's
  return) / the best snapshot, with SAC's stochastic actions;
- ``medium-expert``: half medium, half expert (D4RL concatenates two full datasets, so its
  medium-expert is twice the size of the others);
- ``medium-replay`` / ``full-replay``: D4RL ships the training replay buffer, which is too
  large to ship. We rebuild it by rolling out, for each stretch of training, the snapshot
  taken at the start of that stretch (random actions for SAC's warm-up), each stretch
  contributing transitions in proportion to the training steps it covered, up to the
  medium snapshot (medium-replay) or the end of training (full-replay).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from corl_bench import __version__
from corl_bench.atomic import file_sha256
from corl_bench.data import store
from corl_bench.envs import make_vector_env
from corl_bench.envs.rollout import run_episodes
from corl_bench.errors import UsageError, unknown_choice
from corl_bench.paths import DATASETS_SPEC_DIR
from corl_bench.seeding import data_episode_seed
from corl_bench.sequences import TaskSpec

MUJOCO_QUALITIES = ("random", "medium", "expert", "medium-expert", "medium-replay", "full-replay")
LEVELS_FILE = "levels.json"
# v2: replay stretches are split between the snapshots at their start and end (v1: start only).
# v1: each policy's share is the seed-order prefix one env would collect (complete episodes,
# the last one cut at the budget); v0 builds cut every episode running in a parallel env.
BUILD_VERSION = 2


def mujoco_dataset_id(task: TaskSpec, quality: str, transitions: int) -> str:
    return store.dataset_id(
        task.kind, task.name, quality, f"{int(transitions)}tr", version=BUILD_VERSION
    )


def behavior_root() -> Path:
    return DATASETS_SPEC_DIR / "behavior"


def behavior_name(task: TaskSpec) -> str:
    """Which shipped behavior policy serves a task: one per MuJoCo env, one for all Ant-dir
    goals."""
    return "AntDirGoalConditioned-v0" if task.kind == "antdir" else str(task.env_id)


def export_behavior(work_dir: Path, name: str, dest_root: Path | None = None) -> Path:
    """Copy a training run's snapshots into datasets/behavior/<name>/ with levels.json."""
    from corl_bench.data.behavior import select_levels

    source = Path(work_dir) / "snapshots"
    levels = select_levels(source)
    dest = (dest_root or behavior_root()) / name
    (dest / "snapshots").mkdir(parents=True, exist_ok=True)
    for _step, _mean, _std, pt in levels["snapshots"]:
        for suffix in (".pt", ".json"):
            shutil.copy2(pt.with_suffix(suffix), dest / "snapshots" / pt.with_suffix(suffix).name)
    first = json.loads(levels["snapshots"][0][3].with_suffix(".json").read_text())
    record = {
        "env_id": first["env_id"],
        "expert": levels["expert"].name,
        "medium": levels["medium"].name if levels["medium"] else None,
        "learning_starts": int(first.get("sac_hyperparameters", {}).get("learning_starts", 0)),
        "snapshots": [
            {
                "file": pt.name,
                "step": step,
                "eval_return_mean": mean,
                "eval_return_std": std,
                "sha256": file_sha256(pt),
            }
            for step, mean, std, pt in levels["snapshots"]
        ],
    }
    (dest / LEVELS_FILE).write_text(json.dumps(record, indent=2) + "\n")
    return dest


def read_levels(name: str, root: Path | None = None) -> tuple[dict, Path]:
    directory = (root or behavior_root()) / name
    path = directory / LEVELS_FILE
    if not path.exists():
        raise UsageError(
            f"no shipped behavior policy for {name} (missing {path}); train one with "
            f"`corl-bench data train-behavior {name}` and export it"
        )
    return json.loads(path.read_text()), directory / "snapshots"


def stale_reason(dataset: str, task: TaskSpec, root: Path | None = None) -> str | None:
    """Why a built dataset no longer matches the shipped behavior policies (a snapshot it was
    rolled out from changed or is gone, e.g. after a longer training run was re-exported);
    None when it still matches."""
    levels, _ = read_levels(behavior_name(task), root)
    shipped = {s["file"]: s["sha256"] for s in levels["snapshots"]}
    for segment in store.info(dataset).get("segments", []):
        policy, digest = segment.get("policy"), segment.get("sha256")
        if policy is not None and shipped.get(policy) != digest:
            return (
                f"{dataset} was rolled out from {policy} ({str(digest)[:12]}), "
                f"which the shipped {levels['env_id']} policy no longer has"
            )
    return None


@dataclass
class Segment:
    policy: str | None  # snapshot file name, None = uniform random actions
    transitions: int
    step: int | None  # the training step of the snapshot


def plan_segments(levels: dict, quality: str, transitions: int) -> list[Segment]:
    """Which policy produces how many transitions for a quality level."""
    if quality not in MUJOCO_QUALITIES:
        raise unknown_choice("quality", quality, list(MUJOCO_QUALITIES))
    steps = {s["file"]: s["step"] for s in levels["snapshots"]}
    if quality == "random":
        return [Segment(None, transitions, None)]
    if quality in ("medium", "expert"):
        name = levels[quality]
        if name is None:
            raise UsageError(f"{levels['env_id']}: no {quality} snapshot in levels.json")
        return [Segment(name, transitions, steps[name])]
    if quality == "medium-expert":
        half = transitions // 2
        return plan_segments(levels, "medium", half) + plan_segments(
            levels, "expert", transitions - half
        )
    end_file = levels["medium"] if quality == "medium-replay" else max(steps, key=steps.get)
    return _replay_segments(levels, steps[end_file], transitions)


def _replay_segments(levels: dict, end_step: int, transitions: int) -> list[Segment]:
    """A stretch of training between two snapshots is rolled out half by the snapshot at its
    start and half by the one at its end (SAC's policy improves along the stretch; the start
    snapshot alone lags it: ``corl-bench data replay-check`` compares both with the real
    buffer, datasets/README.md). The warm-up is uniform random actions."""
    warmup = min(int(levels.get("learning_starts", 0)), end_step)
    snapshots = sorted((s["step"], s["file"]) for s in levels["snapshots"] if s["step"] <= end_step)
    stretches: list[tuple[tuple, int]] = []  # ((policy, step) for each half, span)
    if warmup > 0:
        stretches.append((((None, None),), warmup))
    for (step, name), (following, next_name) in zip(snapshots, snapshots[1:]):
        start = max(step, warmup)
        if following > start:
            stretches.append((((name, step), (next_name, following)), following - start))
    if snapshots and snapshots[-1][0] < end_step:  # training past the last snapshot
        step, name = snapshots[-1]
        stretches.append((((name, step),), end_step - max(step, warmup)))
    covered = sum(span for _, span in stretches)
    if covered == 0:
        raise UsageError(f"{levels['env_id']}: no training stretch before step {end_step}")
    counts = [int(transitions * span // covered) for _, span in stretches]
    counts[-1] += transitions - sum(counts)
    segments: list[Segment] = []
    for (halves, _), count in zip(stretches, counts):
        shares = [count // len(halves)] * len(halves)
        shares[-1] += count - sum(shares)
        for (name, step), share in zip(halves, shares):
            if share <= 0:
                continue
            if segments and segments[-1].policy == name:
                segments[-1].transitions += share
            else:
                segments.append(Segment(name, share, step))
    return segments


def _policy_fn(actor, task: TaskSpec, act_dim: int):
    """Stochastic SAC actions, noise drawn from each env slot's episode generator."""
    extra = None
    if task.kind == "antdir":
        from corl_bench.envs.antdir import ANTDIR_ANGLES, goal_features

        extra = goal_features(ANTDIR_ANGLES[task.env_kwargs["goal"]]).astype(np.float32)

    def act(observations, rngs):
        inputs = np.asarray(observations, dtype=np.float32)
        if extra is not None:
            inputs = np.concatenate([inputs, np.broadcast_to(extra, (len(inputs), 2))], axis=1)
        with torch.no_grad():
            mean, log_std = actor(torch.as_tensor(inputs))
        eps = np.stack([rng.standard_normal(act_dim) for rng in rngs]).astype(np.float32)
        squashed = torch.tanh(mean + log_std.exp() * torch.as_tensor(eps)).numpy()
        return actor.rescale(squashed)

    return act


def _random_fn(low: np.ndarray, high: np.ndarray):
    def act(observations, rngs):
        return np.stack([rng.uniform(low, high) for rng in rngs])

    return act


def build_mujoco_dataset(
    task: TaskSpec,
    quality: str,
    transitions: int,
    build_seed: int = 0,
    num_envs: int = 8,
    root: Path | None = None,
    progress: bool = True,
) -> str:
    from corl_bench.data.behavior import load_behavior_policy

    name = behavior_name(task)
    levels, snapshot_dir = read_levels(name, root)
    segments = plan_segments(levels, quality, transitions)
    dataset = mujoco_dataset_id(task, quality, transitions)
    venv = make_vector_env(task, num_envs)
    low, high = venv.single_action_space.low, venv.single_action_space.high
    started = time.perf_counter()
    episodes, records, next_episode = [], [], 0
    bar = tqdm(
        total=transitions,
        desc=f"build {task.name} [{quality}]",
        unit="tr",
        disable=not progress,
        leave=False,
    )
    for segment in segments:
        if segment.policy is None:
            act = _random_fn(low, high)
            digest = None
        else:
            actor = load_behavior_policy(snapshot_dir / segment.policy)
            act = _policy_fn(actor, task, task.act_dim)
            digest = file_sha256(snapshot_dir / segment.policy)
        # more seeds than episodes can possibly be needed: every episode has >= 1 step
        seeds = [
            data_episode_seed(build_seed, next_episode + k) for k in range(segment.transitions)
        ]
        rolled = run_episodes(venv, act, seeds, record=True, max_transitions=segment.transitions)
        next_episode += len(rolled)
        episodes += [e.as_arrays() for e in rolled]
        records.append(
            {
                "policy": segment.policy,
                "step": segment.step,
                "sha256": digest,
                "transitions": segment.transitions,
                "episodes": len(rolled),
                "return_mean": float(np.mean([e.episode_return for e in rolled])),
            }
        )
        bar.update(segment.transitions)
    bar.close()
    venv.close()
    elapsed = time.perf_counter() - started
    returns = np.array([e["rewards"].sum() for e in episodes])
    metadata = {
        "builder": "sac-behavior-rollouts",
        "builder_version": __version__,
        "description": f"{task.name}: D4RL-style {quality} data rebuilt from shipped SAC snapshots",
        "task": task.name,
        "env_id": task.env_id,
        "env_kind": task.kind,
        "quality": quality,
        "behavior": name,
        "segments": records,
        "episodes": len(episodes),
        "transitions": int(sum(len(e["actions"]) for e in episodes)),
        "build_seed": build_seed,
        "num_envs": num_envs,
        "first_episode_seed": data_episode_seed(build_seed, 0),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "success_rate": None,
        "build_seconds": round(elapsed, 3),
        "transitions_per_second": round(transitions / max(elapsed, 1e-9), 1),
    }
    env = venv.envs[0] if hasattr(venv, "envs") else None
    observation_space = env.observation_space if env is not None else venv.single_observation_space
    store.write_dataset(dataset, episodes, observation_space, venv.single_action_space, metadata)
    return dataset
