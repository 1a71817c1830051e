# Reference returns for D4RL-normalized scores: score = (R - random) / (expert - random).
# Two pairs per env (corl_bench/data/references.py):
#   d4rl: D4RL's constants (Fu et al. 2020, d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE),
#         measured on the v2 envs (mujoco-py). Comparable with published numbers.
#   v5:   measured here on gymnasium's v5 envs (MuJoCo 3.3.0): `random` = uniform random
#         actions (D4RL's REF_MIN protocol) over seeded evaluation-range episodes
#         (`corl-bench data measure-references ENV`); `expert` = the shipped expert
#         snapshot's deterministic return over 10 seeded episodes (levels.json).
# `default` is what runs use; `--set run.reference_scores=v5` picks the other, and every
# run's config.yaml and report say which pair was used. The v5 envs differ from v2
# (Walker2d and Ant most), so d4rl-normalized scores of v5 envs are a convention.
default: d4rl
Hopper-v5:
  d4rl: {random: -20.272305, expert: 3234.3, source: "D4RL hopper REF_MIN/REF_MAX (v2 env)"}
  v5: {random: 16.176, expert: 3418.385, random_std: 12.389, random_episodes: 100, random_seeds: "100000000..100000099", expert_std: 13.582, expert_snapshot: "step_280000.pt (step 280000)", expert_episodes: 10, expert_seeds: "10000..10009", source: "corl-bench measured (v5 env)"}
Walker2d-v5:
  d4rl: {random: 1.629008, expert: 4592.3, source: "D4RL walker2d REF_MIN/REF_MAX (v2 env)"}
  v5: {random: 0.96, expert: 2715.913, random_std: 4.841, random_episodes: 100, random_seeds: "100000000..100000099", expert_std: 324.956, expert_snapshot: "step_290000.pt (step 290000)", expert_episodes: 10, expert_seeds: "10000..10009", source: "corl-bench measured (v5 env)"}
HalfCheetah-v5:
  d4rl: {random: -280.178953, expert: 12135.0, source: "D4RL halfcheetah REF_MIN/REF_MAX (v2 env)"}
  v5: {random: -290.676, expert: 6504.497, random_std: 87.063, random_episodes: 100, random_seeds: "100000000..100000099", expert_std: 158.322, expert_snapshot: "step_160000.pt (step 160000)", expert_episodes: 10, expert_seeds: "10000..10009", source: "corl-bench measured (v5 env)"}
Ant-v5:
  d4rl: {random: -325.6, expert: 3879.7, source: "D4RL ant REF_MIN/REF_MAX (v2 env)"}
# Ant-dir is scored by its mean return (VQ-CD). Its second reported value, per goal:
# normalized = (R - random) / (behavior - random), random = uniform random actions, behavior =
# the shipped behavior policy's expert snapshot (`corl-bench data measure-references corl_bench/AntDir-v0`).
corl_bench/AntDir-v0:
  goals:  # random: uniform actions, seeds 100000000..100000099; behavior: step_270000.pt (step 270000), deterministic, seeds 10000..10009
    4: {random: -32.988, behavior: 294.612, random_std: 32.532, behavior_std: 131.642, random_episodes: 100, behavior_episodes: 10}
    10: {random: -29.739, behavior: 353.396, random_std: 33.357, behavior_std: 47.415, random_episodes: 100, behavior_episodes: 10}
    15: {random: -32.961, behavior: 284.596, random_std: 31.917, behavior_std: 92.889, random_episodes: 100, behavior_episodes: 10}
    18: {random: -27.997, behavior: 284.045, random_std: 35.089, behavior_std: 106.123, random_episodes: 100, behavior_episodes: 10}
    19: {random: -32.753, behavior: 331.237, random_std: 31.611, behavior_std: 31.743, random_episodes: 100, behavior_episodes: 10}
    25: {random: -26.413, behavior: 361.619, random_std: 30.923, behavior_std: 43.789, random_episodes: 100, behavior_episodes: 10}
    26: {random: -32.4, behavior: 330.708, random_std: 33.877, behavior_std: 90.609, random_episodes: 100, behavior_episodes: 10}
    34: {random: -32.804, behavior: 309.228, random_std: 33.238, behavior_std: 131.518, random_episodes: 100, behavior_episodes: 10}
    42: {random: -32.391, behavior: 338.023, random_std: 33.886, behavior_std: 91.019, random_episodes: 100, behavior_episodes: 10}
    49: {random: -26.686, behavior: 326.431, random_std: 30.788, behavior_std: 98.022, random_episodes: 100, behavior_episodes: 10}
# Continual World tasks are scored by success rate in [0, 1]: no reference needed.
