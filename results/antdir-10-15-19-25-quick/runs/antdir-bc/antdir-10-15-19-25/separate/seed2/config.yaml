alignment:
  obs_width: null
data:
  drop_nonfinite: false
  sources:
    goal10: null
    goal15: null
    goal19: null
    goal25: null
datasets:
  goal10: corl_bench/antdir/goal10/expert-200000tr-v2
  goal15: corl_bench/antdir/goal15/expert-200000tr-v2
  goal19: corl_bench/antdir/goal19/expert-200000tr-v2
  goal25: corl_bench/antdir/goal25/expert-200000tr-v2
learner:
  activation: leaky_relu
  adam_eps: 1.0e-07
  batch_size: 128
  conditioning: none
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
  name: separate
  reference: true
  strategy: separate
provenance:
  card: separate.yaml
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
  reference_scores: null
  steps_per_task: 2000
seed: 2
sequence: antdir-10-15-19-25
strategy: {}
task_agnostic: false
