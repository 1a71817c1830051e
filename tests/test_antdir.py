"""Ant-dir env: PEARL reward and termination, registration, goal-conditioned wrapper."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from corl_bench.envs.antdir import (
    ANTDIR_ANGLES,
    AntDirEnv,
    AntDirGoalConditioned,
    goal_features,
    register_envs,
)

ACTION = np.array([0.5, -0.3, 0.8, -1.0, 0.2, 0.7, -0.6, 0.1])


def _hand_step(goal: int, seed: int = 3):
    env = AntDirEnv(goal=goal)
    env.reset(seed=seed)
    xy_before = env.data.qpos[:2].copy()
    _, reward, terminated, truncated, info = env.step(ACTION)
    xy_after = env.data.qpos[:2].copy()
    velocity = (xy_after - xy_before) / (env.model.opt.timestep * 5)
    direction = np.array([math.cos(ANTDIR_ANGLES[goal]), math.sin(ANTDIR_ANGLES[goal])])
    forward = float(velocity @ direction)
    costs = 0.5 * np.sum(ACTION**2) + 0.5e-3 * np.sum(np.clip(env.data.cfrc_ext, -1, 1) ** 2)
    expected = forward - costs + 1.0
    env.close()
    return reward, expected, forward, velocity, info, terminated, truncated


def test_angles():
    assert len(ANTDIR_ANGLES) == 50
    assert all(isinstance(a, float) for a in ANTDIR_ANGLES)
    assert ANTDIR_ANGLES[4] == 4.0057
    assert ANTDIR_ANGLES[49] == 0.1832


def test_check_env_and_goal_attributes():
    env = AntDirEnv(goal=4)
    assert env.goal_angle == 4.0057
    np.testing.assert_allclose(env.goal_direction, [math.cos(4.0057), math.sin(4.0057)])
    assert env.observation_space.shape == (27,)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    first, _ = env.reset(seed=11)
    again, _ = env.reset(seed=11)
    np.testing.assert_array_equal(first, again)
    env.close()
    assert AntDirEnv(angle=1.0).goal_angle == 1.0
    assert AntDirEnv().goal_angle == ANTDIR_ANGLES[0]
    with pytest.raises(ValueError):
        AntDirEnv(goal=1, angle=1.0)


def test_registered_env_truncates_at_200():
    register_envs()
    register_envs()  # idempotent
    env = gym.make("corl_bench/AntDir-v0", goal=10)
    assert env.unwrapped.goal_angle == ANTDIR_ANGLES[10]
    obs, _ = env.reset(seed=0)
    assert obs.shape == (27,)
    zero = np.zeros(env.action_space.shape)
    for step in range(1, 201):
        obs, _, terminated, truncated, _ = env.step(zero)
        assert obs.shape == (27,)
        assert not terminated
        assert truncated == (step == 200)
    env.close()


def test_reward_matches_pearl_formula_for_two_goals():
    ra, ea, fa, va, info_a, term_a, trunc_a = _hand_step(goal=4)
    rb, eb, fb, vb, info_b, _, _ = _hand_step(goal=6)
    assert ra == pytest.approx(ea, abs=1e-6)
    assert rb == pytest.approx(eb, abs=1e-6)
    assert not term_a and not trunc_a
    # same seed and action: same motion, so only the forward term differs, by v . (d_a - d_b)
    np.testing.assert_allclose(va, vb)
    assert np.linalg.norm(va) > 1e-3
    assert info_a["forward_reward"] == pytest.approx(fa, abs=1e-9)
    assert info_b["forward_reward"] == pytest.approx(fb, abs=1e-9)
    delta = goal_features(ANTDIR_ANGLES[4]) - goal_features(ANTDIR_ANGLES[6])
    assert fa - fb == pytest.approx(float(va @ delta), abs=1e-9)
    assert ra - rb == pytest.approx(fa - fb, abs=1e-9)
    assert abs(fa - fb) > 1e-3
    assert info_a["ctrl_cost"] == pytest.approx(0.5 * np.sum(ACTION**2))
    assert info_a["survive_reward"] == 1.0
    assert (info_a["x_velocity"], info_a["y_velocity"]) == pytest.approx(tuple(va))
    assert info_a["goal_angle"] == ANTDIR_ANGLES[4]
    assert set(info_a) >= {"forward_reward", "ctrl_cost", "contact_cost", "survive_reward"}


def _step_from_height(env, z):
    env.reset(seed=0)
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    qpos[2] = z
    env.unwrapped.set_state(qpos, qvel)
    return env.step(np.zeros(8))


def test_torso_out_of_z_range_terminates():
    env = AntDirEnv(goal=0)
    # With floor contacts on, a torso put at z=0.1 has its legs deep in the floor and is
    # shoved back above 0.2 within one env step, so switch contacts off for the low case.
    flags = env.model.opt.disableflags
    env.model.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONTACT
    _, _, terminated, truncated, _ = _step_from_height(env, 0.1)
    assert env.data.qpos[2] < 0.2
    assert terminated and not truncated
    env.model.opt.disableflags = flags
    _, _, terminated, truncated, _ = _step_from_height(env, 1.5)
    assert terminated and not truncated
    _, _, terminated, _, _ = _step_from_height(env, 0.6)
    assert not terminated
    env.close()


def test_goal_conditioned_wrapper():
    register_envs()
    env = gym.make("corl_bench/AntDirGoalConditioned-v0")
    assert env.observation_space.shape == (29,)

    def first_angle(seed):
        obs, _ = env.reset(seed=seed)
        assert obs.shape == (29,)
        angle = env.unwrapped.goal_angle
        assert 0.0 <= angle < 2 * math.pi
        np.testing.assert_allclose(obs[-2:], goal_features(angle))
        return angle, obs

    a1, o1 = first_angle(5)
    a2, o2 = first_angle(5)
    assert a1 == a2
    np.testing.assert_array_equal(o1, o2)
    assert first_angle(6)[0] != a1
    obs, *_ = env.step(np.zeros(8))
    np.testing.assert_allclose(obs[-2:], goal_features(env.unwrapped.goal_angle))
    env.close()

    fixed = AntDirGoalConditioned(angles=ANTDIR_ANGLES[:3])
    seen = {fixed.reset(seed=s)[0][-2:].tobytes() for s in range(10)}
    assert seen <= {goal_features(a).tobytes() for a in ANTDIR_ANGLES[:3]}
    obs, _ = fixed.reset(options={"angle": 1.5})
    assert fixed.goal_angle == 1.5
    np.testing.assert_allclose(obs[-2:], goal_features(1.5))
