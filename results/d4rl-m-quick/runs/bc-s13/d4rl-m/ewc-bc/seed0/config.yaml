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
  lr: 0.001
  optimizer_reset: moments
method:
  alignment: pad
  learner: bc
  name: ewc-bc
  reference: false
  strategy: regularization
provenance:
  card: ewc.yaml
  card_preset:
    run.eval_every: 0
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
  eval_every: 0
  eval_unseen: false
  num_envs: 5
  precision: fp32
  pretrain_steps: 5000
  quality: null
  reference_scores: d4rl
  steps_per_task: 2000
seed: 0
sequence: d4rl-m
strategy:
  coefficient: 10000.0
  estimator: ewc
  fisher: exact
  fisher_batch_size: 256
  fisher_batches: 10
  fisher_clip: 1.0e-05
  fisher_std: 0.089
  gamma: 1.0
  mode: sum
  per_example_chunk: 16
  reset_optimizer: true
task_agnostic: false
