alignment:
  normalize: true
  obs_width: null
data:
  drop_nonfinite: false
  sources:
    faucet-close-v3: null
    hammer-v3: null
    handle-press-side-v3: null
    peg-unplug-side-v3: null
    push-back-v3: null
    push-v3: null
    push-wall-v3: null
    shelf-place-v3: null
    stick-pull-v3: null
    window-close-v3: null
datasets:
  faucet-close-v3: corl_bench/metaworld/faucet-close-v3/expert-50ep-v0
  hammer-v3: corl_bench/metaworld/hammer-v3/expert-50ep-v0
  handle-press-side-v3: corl_bench/metaworld/handle-press-side-v3/expert-50ep-v0
  peg-unplug-side-v3: corl_bench/metaworld/peg-unplug-side-v3/expert-50ep-v0
  push-back-v3: corl_bench/metaworld/push-back-v3/expert-50ep-v0
  push-v3: corl_bench/metaworld/push-v3/expert-50ep-v0
  push-wall-v3: corl_bench/metaworld/push-wall-v3/expert-50ep-v0
  shelf-place-v3: corl_bench/metaworld/shelf-place-v3/expert-50ep-v0
  stick-pull-v3: corl_bench/metaworld/stick-pull-v3/expert-50ep-v0
  window-close-v3: corl_bench/metaworld/window-close-v3/expert-50ep-v0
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
  reference_scores: null
  steps_per_task: 2000
seed: 0
sequence: cw10
strategy:
  capacity: 10000
  replay_ratio: 0.5
  reset_optimizer: true
  samples_per_task: 2000
task_agnostic: false
