"""Ant-dir, the goal-direction Ant of PEARL, Prompt-DT and VQ-CD, as a gymnasium env.

Each task is a goal angle theta (radians). The reward is PEARL's ``AntDirEnv`` reward,
computed here (none of gymnasium's own Ant reward terms is used)::

    r = v_xy . (cos theta, sin theta) - 0.5 * ||a||^2 - 0.5e-3 * ||clip(cfrc_ext, -1, 1)||^2 + 1.0

where ``v_xy`` is the torso (root) velocity over one env step, ``(xy_after - xy_before) / dt``
with ``dt = model.opt.timestep * frame_skip``. The survive bonus is paid on every step, as in
PEARL. An episode terminates when the state is not finite or the torso z leaves [0.2, 1.0];
``register_envs`` adds the 200-step time limit. Observation: ``qpos[2:] + qvel`` (27-d).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv

# Prompt-DT's fixed goal angles (radians) for Ant-dir tasks 0..49.
ANTDIR_ANGLES: tuple[float, ...] = (
    1.2034, 0.4266, 4.9448, 4.1239, 4.0057, 3.6166, 0.2454, 2.2482, 5.9419, 0.3773,
    5.4289, 5.5122, 0.3217, 4.0993, 3.4668, 3.7543, 3.0381, 1.7781, 1.8707, 3.5281,
    2.4884, 4.9556, 2.6294, 0.9042, 0.9482, 0.3471, 4.5116, 1.8367, 1.2489, 5.2236,
    3.5688, 0.5174, 3.4243, 0.9988, 4.2522, 0.7444, 2.7960, 5.5794, 5.0094, 0.4271,
    6.0368, 4.1419, 4.5162, 4.6720, 5.5778, 0.8416, 4.8819, 5.2653, 5.2107, 0.1832,
)  # fmt: skip

ANTDIR_ID = "corl_bench/AntDir-v0"
ANTDIR_GOAL_CONDITIONED_ID = "corl_bench/AntDirGoalConditioned-v0"
ANTDIR_GOAL_FRAME_ID = "corl_bench/AntDirGoalFrame-v0"
EPISODE_STEPS = 200

FORWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.5
CONTACT_COST_WEIGHT = 0.5e-3
CONTACT_FORCE_RANGE = (-1.0, 1.0)
SURVIVE_REWARD = 1.0
HEALTHY_Z_RANGE = (0.2, 1.0)


def goal_features(angle: float) -> np.ndarray:
    """The goal part of a goal-conditioned observation: float64 ``[cos(angle), sin(angle)]``."""
    return np.array([math.cos(angle), math.sin(angle)], dtype=np.float64)


def goal_frame_observation(obs: np.ndarray, angle: float | np.ndarray) -> np.ndarray:
    """Ant-dir observations (``qpos[2:] + qvel``, shape ``(..., 27)``) seen from the goal's
    frame: the world turned by ``-angle`` about z, so that goal ``angle`` points along +x.

    The Ant's dynamics and PEARL's reward are invariant under turning the world about z (the
    floor is a plane, gravity is -z): the torso quaternion (obs[1:5], w x y z) is
    left-multiplied by the yaw quaternion of ``-angle``, the world-frame linear velocity
    (obs[13:15]) is turned by ``-angle``; the torso height, the joints and the free joint's
    angular velocity (MuJoCo gives it in the body frame) do not change. The quaternion is
    then given the sign that makes w >= 0 (q and -q are one orientation): without it, goals
    theta and theta + 2 pi would show one state as q and -q. ``angle`` may be one angle or
    one per observation (shape ``(...,)``).
    """
    obs = np.asarray(obs, dtype=np.float64)
    half = -0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    cw, sz = np.cos(half)[..., 0], np.sin(half)[..., 0]
    w, x, y, z = obs[..., 1], obs[..., 2], obs[..., 3], obs[..., 4]
    c, s = cw * cw - sz * sz, 2.0 * cw * sz  # cos(-angle), sin(-angle)
    vx, vy = obs[..., 13], obs[..., 14]
    out = obs.copy()
    out[..., 1] = cw * w - sz * z
    out[..., 2] = cw * x - sz * y
    out[..., 3] = cw * y + sz * x
    out[..., 4] = cw * z + sz * w
    out[..., 1:5] *= np.where(out[..., 1:2] < 0.0, -1.0, 1.0)
    out[..., 13] = c * vx - s * vy
    out[..., 14] = s * vx + c * vy
    return out


class AntDirEnv(AntEnv):
    """Ant that is rewarded for running in direction ``goal_angle``.

    Pass either ``goal`` (an index into ``ANTDIR_ANGLES``) or ``angle`` (radians), not both;
    with neither, ``goal=0``. Other keyword arguments (e.g. ``render_mode``) go to
    gymnasium's ``AntEnv``. ``reset(seed=s)`` is reproducible: the reset noise (uniform
    +-0.1 on qpos, 0.1 * N(0, 1) on qvel, as in PEARL) comes from the env's seeded generator.

    ``train_ctrl_cost_weight`` replaces PEARL's control-cost weight (0.5) in the reward: a
    shaping for TRAINING a behavior policy only (see ``data.behavior.BEHAVIOR_RECIPES``);
    evaluation and datasets use the default, PEARL's reward.
    """

    def __init__(
        self,
        goal: int | None = None,
        angle: float | None = None,
        train_ctrl_cost_weight: float | None = None,
        **kwargs,
    ):
        if goal is not None and angle is not None:
            raise ValueError("AntDirEnv takes either goal= or angle=, not both")
        if angle is None:
            goal = 0 if goal is None else int(goal)
            if not 0 <= goal < len(ANTDIR_ANGLES):
                raise ValueError(f"goal must be in [0, {len(ANTDIR_ANGLES)}), got {goal}")
            angle = ANTDIR_ANGLES[goal]
        self.goal = goal
        self._set_angle(angle)
        self.ctrl_cost_weight = (
            CTRL_COST_WEIGHT if train_ctrl_cost_weight is None else float(train_ctrl_cost_weight)
        )
        super().__init__(
            frame_skip=5,
            exclude_current_positions_from_observation=True,
            include_cfrc_ext_in_observation=False,  # v5's name for use_contact_forces=False
            healthy_z_range=HEALTHY_Z_RANGE,
            contact_force_range=CONTACT_FORCE_RANGE,
            **kwargs,
        )
        # AntEnv recorded its own arguments for pickling/copying; record ours instead.
        utils.EzPickle.__init__(
            self,
            goal=goal,
            angle=None if goal is not None else angle,
            train_ctrl_cost_weight=train_ctrl_cost_weight,
            **kwargs,
        )

    # -- goal ---------------------------------------------------------------------------
    def _set_angle(self, angle: float) -> None:
        angle = float(angle)
        if not math.isfinite(angle):
            raise ValueError(f"goal angle must be finite, got {angle}")
        self._goal_angle = angle
        self._goal_direction = goal_features(angle)

    @property
    def goal_angle(self) -> float:
        return self._goal_angle

    @property
    def goal_direction(self) -> np.ndarray:
        return self._goal_direction.copy()

    def set_goal_angle(self, angle: float) -> None:
        """Switch the task to direction ``angle`` (radians); takes effect on the next step."""
        self._set_angle(angle)
        self.goal = None

    def set_goal(self, goal: int) -> None:
        """Switch the task to Prompt-DT goal ``goal`` (an index into ``ANTDIR_ANGLES``)."""
        self._set_angle(ANTDIR_ANGLES[int(goal)])
        self.goal = int(goal)

    # -- dynamics -----------------------------------------------------------------------
    @property
    def is_healthy(self) -> bool:
        state = self.state_vector()
        low, high = HEALTHY_Z_RANGE
        return bool(np.isfinite(state).all() and low <= state[2] <= high)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        xy_before = self.data.qpos[:2].copy()
        self.do_simulation(action, self.frame_skip)
        xy_after = self.data.qpos[:2].copy()
        x_velocity, y_velocity = (xy_after - xy_before) / self.dt

        forward_reward = FORWARD_WEIGHT * float(
            x_velocity * self._goal_direction[0] + y_velocity * self._goal_direction[1]
        )
        ctrl_cost = self.ctrl_cost_weight * float(np.sum(np.square(action)))
        contact_forces = np.clip(self.data.cfrc_ext, *CONTACT_FORCE_RANGE)
        contact_cost = CONTACT_COST_WEIGHT * float(np.sum(np.square(contact_forces)))
        reward = forward_reward - ctrl_cost - contact_cost + SURVIVE_REWARD

        terminated = not self.is_healthy
        observation = self._get_obs()
        info = {
            "forward_reward": forward_reward,
            "ctrl_cost": ctrl_cost,
            "contact_cost": contact_cost,
            "survive_reward": SURVIVE_REWARD,
            "x_velocity": float(x_velocity),
            "y_velocity": float(y_velocity),
            "x_position": float(xy_after[0]),
            "y_position": float(xy_after[1]),
            "goal_angle": self._goal_angle,
        }
        if self.render_mode == "human":
            self.render()
        return observation, reward, terminated, False, info

    def _get_reset_info(self):
        info = super()._get_reset_info()
        info["goal_angle"] = self._goal_angle
        return info


class AntDirGoalConditioned(gym.Wrapper):
    """Ant-dir with the goal in the observation, for one direction-conditioned policy.

    On every reset a goal angle is drawn, uniformly from [0, 2 pi) or, with ``angles=``,
    uniformly from that list, set on the inner ``AntDirEnv``, and ``(cos, sin)`` of it is
    appended to the observation (29-d). The goal generator is the wrapper's own: ``reset(seed=s)``
    seeds it (from a stream derived from ``s``, distinct from the inner env's reset noise,
    which is seeded with ``s`` as well). ``reset(options={"angle": a})`` forces goal ``a``
    for that episode without drawing. Extra keyword arguments build the inner ``AntDirEnv``
    (e.g. ``render_mode``), or pass a ready one as ``env=``.
    """

    _SEED_SALT = 0x616E7464  # "antd": keeps the goal stream apart from the reset-noise stream

    def __init__(
        self,
        angles: Sequence[float] | None = None,
        env: AntDirEnv | None = None,
        **env_kwargs,
    ):
        if env is None:
            env = AntDirEnv(**env_kwargs)
        elif env_kwargs:
            raise ValueError("pass either env= or keyword arguments for AntDirEnv, not both")
        if not isinstance(env.unwrapped, AntDirEnv):
            raise TypeError("AntDirGoalConditioned wraps an AntDirEnv")
        super().__init__(env)
        if angles is not None:
            angles = tuple(float(a) for a in angles)
            if not angles:
                raise ValueError("angles= must not be empty")
        self.angles = angles
        inner = env.observation_space
        self.observation_space = gym.spaces.Box(
            low=np.concatenate([inner.low, [-1.0, -1.0]]),
            high=np.concatenate([inner.high, [1.0, 1.0]]),
            dtype=np.float64,
        )
        self._goal_rng: np.random.Generator | None = None

    @property
    def goal_angle(self) -> float:
        return self.env.unwrapped.goal_angle

    def _sample_angle(self) -> float:
        if self._goal_rng is None:
            self._goal_rng = np.random.default_rng()
        if self.angles is not None:
            return self.angles[int(self._goal_rng.integers(len(self.angles)))]
        return float(self._goal_rng.uniform(0.0, 2.0 * math.pi))

    def _observation(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, goal_features(self.goal_angle)])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._goal_rng = np.random.default_rng(
                np.random.SeedSequence([int(seed), self._SEED_SALT])
            )
        options = dict(options or {})
        angle = options.pop("angle", None)
        angle = self._sample_angle() if angle is None else float(angle)
        self.env.unwrapped.set_goal_angle(angle)
        obs, info = self.env.reset(seed=seed, options=options or None)
        return self._observation(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs), reward, terminated, truncated, info


class AntDirGoalFrame(AntDirGoalConditioned):
    """:class:`AntDirGoalConditioned` whose observation is the 27-d Ant-dir observation in
    the goal's frame (:func:`goal_frame_observation`) instead of ``obs + (cos, sin)``.

    Running in direction theta is, in the goal's frame, running along +x: a policy of this
    observation solves every goal direction as one task. It is what the shipped Ant-dir
    behavior policy is trained on; the shipped actor applies the same turn to the 29-d
    goal-conditioned observation itself (``BehaviorActor(obs_transform="antdir_goal_frame")``),
    so it acts in ``AntDirGoalConditioned`` and in ``AntDirEnv`` + goal features. Rewards,
    terminations and goal sampling are :class:`AntDirGoalConditioned`'s.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.observation_space = self.env.observation_space

    def _observation(self, obs: np.ndarray) -> np.ndarray:
        return goal_frame_observation(obs, self.goal_angle)


def register_envs() -> None:
    """Register the Ant-dir ids with gymnasium (idempotent); see envs/registration.py."""
    from corl_bench.envs.registration import register_envs as _register

    _register()
