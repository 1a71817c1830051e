# Reference returns for normalized scores: score = (R - random) / (expert - random).
# D4RL (Fu et al. 2020, d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE) for the v2 envs.
# Gymnasium's v5 envs differ from D4RL's v2 envs (Walker2d and Ant most), so these
# numbers are a convention, not an exact calibration; the datasets issue re-measures them.
Hopper-v5: {random: -20.272305, expert: 3234.3, source: "D4RL hopper REF_MIN/REF_MAX (v2 env)"}
Walker2d-v5: {random: 1.629008, expert: 4592.3, source: "D4RL walker2d REF_MIN/REF_MAX (v2 env)"}
HalfCheetah-v5: {random: -280.178953, expert: 12135.0, source: "D4RL halfcheetah REF_MIN/REF_MAX (v2 env)"}
Ant-v5: {random: -325.6, expert: 3879.7, source: "D4RL ant REF_MIN/REF_MAX (v2 env)"}
# Continual World tasks are scored by success rate in [0, 1]: no reference needed.
