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
