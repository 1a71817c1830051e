"""Shipped behavior policies load without stable-baselines3 and reproduce their stated returns."""

from __future__ import annotations

import builtins
import json

import gymnasium as gym
import numpy as np
import pytest

from corl_bench.data.mujoco_builder import behavior_root

SHIPPED = sorted(p.parent.name for p in behavior_root().glob("*/levels.json"))


@pytest.mark.parametrize("name", SHIPPED)
def test_expert_snapshot_loads_without_sb3_and_matches_its_json(name, monkeypatch):
    real_import = builtins.__import__

    def no_sb3(module, *args, **kwargs):
        if module.startswith("stable_baselines3"):
            raise ImportError("stable-baselines3 is not needed to load a snapshot")
        return real_import(module, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sb3)
    from corl_bench.data.behavior import _evaluate, load_behavior_policy

    levels = json.loads((behavior_root() / name / "levels.json").read_text())
    actor = load_behavior_policy(behavior_root() / name / "snapshots" / levels["expert"])
    meta = actor.metadata
    # the JSON's own evaluation, re-run the same way (its episodes in lockstep, one batched
    # actor call per step): the same returns, bit for bit up to float printing
    replayed, _ = _evaluate(actor, meta["env_id"], len(meta["eval_returns"]))
    np.testing.assert_allclose(replayed, meta["eval_returns"], rtol=1e-6)
    # one episode at a time the actor's matmuls round differently, and Walker2d amplifies that
    # into other trajectories: the mean return of such episodes lies in the stated band
    env = gym.make(meta["env_id"])
    returns = []
    for seed in meta["eval_seeds"][:2]:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(actor.act(obs, deterministic=True))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    band = meta["eval_return_mean"] + np.array([-3, 3]) * max(meta["eval_return_std"], 1.0)
    assert band[0] <= np.mean(returns) <= band[1]


def test_at_least_one_policy_is_shipped():
    assert "Hopper-v5" in SHIPPED


@pytest.mark.skipif("AntDirGoalConditioned-v0" not in SHIPPED, reason="no shipped Ant-dir policy")
def test_antdir_policy_runs_toward_its_goals_without_sb3():
    """The shipped Ant-dir expert, loaded with stable-baselines3 unimportable, drives
    corl_bench/AntDir-v0 (27-d observation + goal features, as the dataset builder feeds it)
    toward two sequence goals: positive velocity along the goal over 100 steps."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['stable_baselines3'] = None\n"
        "import json, numpy as np, gymnasium as gym, corl_bench\n"
        "from corl_bench.data.behavior import load_behavior_policy\n"
        "from corl_bench.data.mujoco_builder import behavior_root\n"
        "from corl_bench.envs.antdir import ANTDIR_ANGLES, goal_features\n"
        "root = behavior_root() / 'AntDirGoalConditioned-v0'\n"
        "levels = json.loads((root / 'levels.json').read_text())\n"
        "actor = load_behavior_policy(root / 'snapshots' / levels['expert'])\n"
        "out = []\n"
        "for goal in (10, 42):\n"
        "    env = gym.make('corl_bench/AntDir-v0', goal=goal)\n"
        "    obs, _ = env.reset(seed=0)\n"
        "    forward = []\n"
        "    for _ in range(100):\n"
        "        inputs = np.concatenate([obs, goal_features(ANTDIR_ANGLES[goal])]).astype(np.float32)\n"
        "        obs, reward, terminated, truncated, info = env.step(actor.act(inputs))\n"
        "        forward.append(info['forward_reward'])\n"
        "        if terminated or truncated:\n"
        "            break\n"
        "    out.append(float(np.mean(forward)))\n"
        "print(json.dumps(out))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    forward = json.loads(result.stdout.strip().splitlines()[-1])
    assert all(v > 0.3 for v in forward), forward
