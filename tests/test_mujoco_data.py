"""D4RL-style MuJoCo datasets from behavior snapshots: levels, replay plans, builds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from processes import HAS_PROC
from processes import alive as _alive
from processes import children as _children

from corl_bench.data import store
from corl_bench.data.behavior import SNAPSHOT_FORMAT, BehaviorActor, load_behavior_policy
from corl_bench.data.mujoco_builder import (
    MUJOCO_QUALITIES,
    build_mujoco_dataset,
    export_behavior,
    mujoco_dataset_id,
    plan_segments,
    read_levels,
)
from corl_bench.errors import UsageError
from corl_bench.sequences import get_sequence


def _fake_run(work_dir, returns, env_id="Hopper-v5", obs_dim=11, act_dim=3, every=10_000):
    """A training run's snapshots: small random actors with made-up evaluation returns."""
    snapshots = work_dir / "snapshots"
    snapshots.mkdir(parents=True)
    for k, mean in enumerate(returns, start=1):
        meta = {
            "format": SNAPSHOT_FORMAT,
            "env_id": env_id,
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "action_low": [-1.0] * act_dim,
            "action_high": [1.0] * act_dim,
            "architecture": {
                "hidden_sizes": [16, 16],
                "activation": "relu",
                "log_std_min": -20.0,
                "log_std_max": 2.0,
            },
            "sac_hyperparameters": {"learning_starts": every},
            "step": k * every,
            "eval_return_mean": mean,
            "eval_return_std": 1.0,
        }
        torch.manual_seed(k)
        actor = BehaviorActor.from_metadata(meta)
        torch.save(actor.state_dict(), snapshots / f"step_{k * every}.pt")
        (snapshots / f"step_{k * every}.json").write_text(json.dumps(meta))
    return work_dir


@pytest.fixture()
def behavior_root(tmp_path):
    run = _fake_run(tmp_path / "run", returns=[10.0, 300.0, 600.0, 1000.0, 900.0])
    root = tmp_path / "behavior"
    export_behavior(run, "Hopper-v5", root)
    return root


def test_export_picks_expert_and_a_third_of_it_as_medium(behavior_root):
    levels, snapshot_dir = read_levels("Hopper-v5", behavior_root)
    assert levels["expert"] == "step_40000.pt"  # best return, 1000
    assert levels["medium"] == "step_20000.pt"  # 300 is the closest to 1000 / 3
    assert len(levels["snapshots"]) == 5 and all(
        len(s["sha256"]) == 64 for s in levels["snapshots"]
    )
    actor = load_behavior_policy(snapshot_dir / "step_40000.pt")
    assert actor.act(np.zeros((2, 11)), deterministic=True).shape == (2, 3)


def test_replay_plans_follow_the_training_steps(behavior_root):
    levels, _ = read_levels("Hopper-v5", behavior_root)
    # medium at 20k: warm-up [0, 10k) random; [10k, 20k) half by its start, half by its end snapshot
    medium_replay = plan_segments(levels, "medium-replay", 1000)
    assert [(s.policy, s.transitions) for s in medium_replay] == [
        (None, 500),
        ("step_10000.pt", 250),
        ("step_20000.pt", 250),
    ]
    # full replay to 50k: random 10k, then each 10k stretch split between its two snapshots
    full = plan_segments(levels, "full-replay", 1000)
    assert [(s.policy, s.transitions) for s in full] == [
        (None, 200),
        ("step_10000.pt", 100),
        ("step_20000.pt", 200),
        ("step_30000.pt", 200),
        ("step_40000.pt", 200),
        ("step_50000.pt", 100),
    ]
    medium_expert = plan_segments(levels, "medium-expert", 1001)
    assert [(s.policy, s.transitions) for s in medium_expert] == [
        ("step_20000.pt", 500),
        ("step_40000.pt", 501),
    ]
    with pytest.raises(UsageError):
        plan_segments(levels, "mediocre", 10)


@pytest.mark.parametrize("quality", ["random", "medium-expert", "full-replay"])
def test_builds_have_the_requested_size_and_record_their_policies(behavior_root, quality):
    hopper = get_sequence("d4rl-m").tasks[0]
    dataset = build_mujoco_dataset(
        hopper, quality, 300, num_envs=3, root=behavior_root, progress=False
    )
    data = store.load(dataset)
    assert data.size == 300 and data.observations.shape[1] == 11 and data.actions.shape[1] == 3
    meta = store.info(dataset)
    assert meta["quality"] == quality and meta["transitions"] == 300
    assert sum(s["transitions"] for s in meta["segments"]) == 300
    for segment in meta["segments"]:
        assert (segment["sha256"] is None) == (segment["policy"] is None)
    assert store.verify(dataset) == []
    # every episode ends in a termination or a truncation, including the ones cut at the budget
    ends = data.episode_starts + data.episode_lengths - 1
    assert np.all(data.terminals[ends] | data.timeouts[ends])


def test_a_build_is_a_pure_function_of_its_seed(behavior_root):
    hopper = get_sequence("d4rl-m").tasks[0]
    first = store.load(
        build_mujoco_dataset(hopper, "medium", 200, num_envs=2, root=behavior_root, progress=False)
    )
    again = store.load(
        build_mujoco_dataset(hopper, "medium", 200, num_envs=2, root=behavior_root, progress=False)
    )
    assert np.array_equal(first.actions, again.actions) and np.array_equal(
        first.observations, again.observations
    )


@pytest.mark.parametrize("quality", ["medium", "full-replay"])
def test_a_build_does_not_depend_on_the_number_of_envs(behavior_root, quality):
    """The data is what one env collects running the seeds in order: complete episodes, only
    the last one of each policy's share cut at the budget (parallel envs used to cut every
    running episode there, which biased replay levels toward short, truncated episodes)."""
    hopper = get_sequence("d4rl-m").tasks[0]
    one = store.load(
        build_mujoco_dataset(hopper, quality, 400, num_envs=1, root=behavior_root, progress=False)
    )
    many = store.load(
        build_mujoco_dataset(hopper, quality, 400, num_envs=4, root=behavior_root, progress=False)
    )
    assert np.array_equal(one.episode_lengths, many.episode_lengths)
    # equal up to float rounding: the actor's batched matmuls round differently per batch size
    np.testing.assert_allclose(one.observations, many.observations, atol=1e-4)
    np.testing.assert_allclose(one.actions, many.actions, atol=1e-4)
    # per policy share at most one episode is cut short by the budget
    ends = many.episode_starts + many.episode_lengths - 1
    meta = store.info(mujoco_dataset_id(hopper, quality, 400))
    assert int(np.sum(many.timeouts[ends] & ~many.terminals[ends])) <= len(meta["segments"]) + int(
        np.sum(many.episode_lengths == 1000)
    )


def test_every_quality_is_known():
    assert set(MUJOCO_QUALITIES) == {
        "random",
        "medium",
        "expert",
        "medium-expert",
        "medium-replay",
        "full-replay",
    }


def test_missing_behavior_policy_is_one_line(tmp_path):
    with pytest.raises(UsageError, match="no shipped behavior policy"):
        read_levels("Walker2d-v5", tmp_path)


def test_a_dataset_of_replaced_snapshots_is_rebuilt(behavior_root, tmp_path, monkeypatch):
    """Re-exporting a longer training run replaces snapshot files: data rolled out from the
    old ones is stale (its segments' SHA-256 no longer match) and is rebuilt, not reused."""
    from corl_bench.data import builders, mujoco_builder

    hopper = get_sequence("d4rl-m").tasks[0]
    dataset = build_mujoco_dataset(
        hopper, "medium", 200, num_envs=2, root=behavior_root, progress=False
    )
    assert mujoco_builder.stale_reason(dataset, hopper, behavior_root) is None
    levels_path = behavior_root / "Hopper-v5" / "levels.json"
    levels = json.loads(levels_path.read_text())
    for snapshot in levels["snapshots"]:
        if snapshot["file"] == levels["medium"]:
            snapshot["sha256"] = "0" * 64
    levels_path.write_text(json.dumps(levels))
    reason = mujoco_builder.stale_reason(dataset, hopper, behavior_root)
    assert reason and levels["medium"] in reason
    monkeypatch.setattr(mujoco_builder, "behavior_root", lambda: behavior_root)
    assert builders._stale(hopper, dataset, progress=False)


def test_datasets_built_at_once_equal_those_built_one_after_the_other(tmp_path, monkeypatch):
    """``--jobs 2`` builds two datasets at once in spawned processes: the same arrays as one
    after the other in this process, and a line before and after each build."""
    import io
    import re

    from corl_bench.data.builders import ensure_sequence_data
    from corl_bench.progress import ProgressLog

    sequence = get_sequence("d4rl-m")
    size = {"dataset_transitions": 300, "dataset_episodes": 1}
    built, lines = {}, {}
    for workers in (1, 2):
        monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / f"workers{workers}"))
        stream = io.StringIO()
        ids = ensure_sequence_data(
            sequence, "medium", size, progress=False, log=ProgressLog(stream), workers=workers
        )
        built[workers] = {name: store.load(dataset) for name, dataset in ids.items()}
        lines[workers] = stream.getvalue().splitlines()
    assert built[1].keys() == built[2].keys() == {t.name for t in sequence.tasks}
    for name, one in built[1].items():
        other = built[2][name]
        for field in ("observations", "actions", "rewards", "next_observations", "terminals"):
            assert np.array_equal(getattr(one, field), getattr(other, field)), (name, field)
    for workers, log in lines.items():
        starts = [line for line in log if "] data build " in line]
        ends = [line for line in log if "] data built " in line]
        assert sorted(re.search(r"\((\d)/3\)", line)[1] for line in starts) == ["1", "2", "3"]
        assert len(ends) == 3, (workers, log)
        for task in sequence.tasks:  # each build's end comes after its start
            start = next(i for i, line in enumerate(log) if f"data build {task.name} " in line)
            end = next(i for i, line in enumerate(log) if f"data built {task.name} " in line)
            assert start < end, (workers, log)
    # two at once: the second build starts before the first has ended
    assert "data build " in lines[2][1], lines[2]


@pytest.mark.subprocess
@pytest.mark.skipif(not HAS_PROC, reason="reads the process table from /proc")
def test_killing_a_parallel_build_stops_its_build_processes(tmp_path, monkeypatch):
    """``kill -9`` of a ``data build --jobs 2`` leaves no build process behind to race a
    rebuild of the same dataset (a build cut short has no sidecar, so it counts as absent)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari")}
    command = [sys.executable, "-m", "corl_bench.cli", "data", "build", "--seq", "d4rl-m"]
    process = subprocess.Popen(
        [*command, "--transitions", "200000", "--jobs", "2", "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while len(_children(process.pid)) < 2 and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(2)  # under way: imported, the watch started
    children = _children(process.pid)
    assert len(children) >= 2, "the builds never ran at once"
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    deadline = time.time() + 30
    while any(_alive(pid) for pid in children) and time.time() < deadline:
        time.sleep(0.2)
    alive = [pid for pid in children if _alive(pid)]
    assert not alive, f"build processes {alive} outlived their command"
    # the builds cut short left no dataset that counts as built (no sidecar)
    from corl_bench.data.builders import task_dataset_id

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for task in get_sequence("d4rl-m").tasks:
        assert not store.exists(task_dataset_id(task, "medium", {"dataset_transitions": 200000}))
