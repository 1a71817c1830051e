alignment:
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
  lr: 0.001
  negative_slope: 0.01
  optimizer_reset: moments
method:
  alignment: pad
  learner: bc
  name: multitask
  reference: true
  strategy: multitask
provenance:
  card: multitask.yaml
  card_preset: {}
  preset: quick
  sequence_overrides: {}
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
seed: 2
sequence: d4rl-fr
strategy: {}
task_agnostic: false
