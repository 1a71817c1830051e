alignment:
  normalize: true
  obs_width: null
data:
  drop_nonfinite: false
  sources:
    halfcheetah: null
    hopper: null
    walker2d: null
datasets:
  halfcheetah: corl_bench/mujoco/halfcheetah/medium-200000tr-v2
  hopper: corl_bench/mujoco/hopper/medium-200000tr-v2
  walker2d: corl_bench/mujoco/walker2d/medium-200000tr-v2
learner:
  activation: leaky_relu
  adam_eps: 1.0e-07
  batch_size: 128
  conditioning: heads
  grad_clip: null
  hidden:
  - 256
  - 256
  - 256
  - 256
  layer_norm: true
  lr: 0.00012941574319470713
  optimizer_reset: moments
method:
  alignment: pad
  learner: bc
  name: replay-bc
  reference: false
  strategy: replay
provenance:
  card: replay.yaml
  card_preset:
    run.eval_every: 0
  preset: quick
  sequence_overrides: {}
  set: {}
  tuned:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.38168304394303226
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/replay-bc-d4rl-m-quick-s0.journal
    study: replay-bc-d4rl-m-quick-s0
    trial: 9
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00012941574319470713
      strategy.replay_ratio: 0.666458095425259
    workers: 1
run:
  async_envs: false
  compile: 'off'
  dataset_episodes: 50
  dataset_transitions: 200000
  eval_episodes: 5
  eval_every: 0
  eval_unseen: false
  num_envs: 5
  precision: fp32
  pretrain_steps: 5000
  quality: null
  reference_scores: d4rl
  steps_per_task: 2000
seed: 1
sequence: d4rl-m
strategy:
  capacity: 10000
  replay_ratio: 0.666458095425259
  reset_optimizer: true
  samples_per_task: 2000
task_agnostic: false
