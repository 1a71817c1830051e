"""Gymnasium ids of corl-bench's own envs, registered on ``import corl_bench``.

Entry points are strings, so registering imports neither MuJoCo nor the env modules.
"""

from __future__ import annotations

ENV_ENTRY_POINTS = {
    "corl_bench/AntDir-v0": "corl_bench.envs.antdir:AntDirEnv",
    "corl_bench/AntDirGoalConditioned-v0": "corl_bench.envs.antdir:AntDirGoalConditioned",
    "corl_bench/AntDirGoalFrame-v0": "corl_bench.envs.antdir:AntDirGoalFrame",
}
EPISODE_STEPS = 200  # PEARL / Prompt-DT Ant-dir episodes


def register_envs() -> None:
    """Register the ids with gymnasium (idempotent)."""
    import gymnasium as gym

    for env_id, entry_point in ENV_ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=EPISODE_STEPS)
