alignment:
  normalize: false
  obs_width: null
data:
  drop_nonfinite: false
  sources:
    halfcheetah: null
    hopper: null
    walker2d: null
datasets:
  halfcheetah: corl_bench/mujoco/halfcheetah/full-replay-200000tr-v2
  hopper: corl_bench/mujoco/hopper/full-replay-200000tr-v2
  walker2d: corl_bench/mujoco/walker2d/full-replay-200000tr-v2
learner:
  action_selection: argmax
  batch_size: 64
  bins: 64
  context: 5
  decode: lower
  discount: 1.0
  dropout: 0.1
  grad_clip: 0.25
  heads: 4
  hidden: 128
  layers: 2
  lr: 0.0006
  max_episode_length: 1000
  return_scale: 1000.0
  target_return: &id001
    halfcheetah: 6262.2
    hopper: 3559.0
    walker2d: 3327.4
  weight_decay: 0.01
method:
  alignment: pad
  learner: dt
  name: l2m
  reference: false
  strategy: modulation_pool
provenance:
  card: l2m.yaml
  card_preset:
    learner.batch_size: 64
    learner.heads: 4
    learner.hidden: 128
    learner.layers: 2
    learner.lr: 0.0006
    strategy.pool_size: 10
    strategy.pretrain_lr: 0.0006
    strategy.pretrain_warmup_steps: 20
  preset: quick
  sequence_overrides:
    learner.target_return: *id001
  set: {}
  tuned:
    values: {}
run:
  async_envs: false
  compile: 'off'
  dataset_episodes: 50
  dataset_transitions: 200000
  eval_episodes: 5
  eval_every: 1000
  eval_unseen: false
  num_envs: 5
  precision: fp32
  pretrain_steps: 5000
  quality: null
  reference_scores: d4rl
  steps_per_task: 2000
seed: 1
sequence: d4rl-fr
strategy:
  alpha: null
  backbone: first-task
  backbone_path: null
  count_penalty: true
  ff_source: output
  key_init: uniform
  pool_size: 10
  pretrain_lr: 0.0006
  pretrain_lr_min: 1.0e-06
  pretrain_source: null
  pretrain_warmup_steps: 20
  pretrain_weight_decay: 0.01
  pull_coefficient: 0.5
  rank: 8
task_agnostic: false
