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
  name: cugro-bc-distill
  reference: false
  strategy: cugro
provenance:
  card: cugro-bc-distill.yaml
  card_preset:
    strategy.behavior_generator.batch_size: 256
    strategy.behavior_generator.ddim_eta: 1.0
    strategy.behavior_generator.hidden: &id001
    - 256
    - 128
    - 64
    strategy.behavior_generator.lr: 0.001
    strategy.behavior_generator.n_diffusion_steps: 100
    strategy.samples_per_task: 5000
    strategy.state_generator.batch_size: 256
    strategy.state_generator.hidden: &id002
    - 256
    - 128
    - 64
    strategy.state_generator.n_diffusion_steps: 100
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
seed: 1
sequence: d4rl-m
strategy:
  behavior_generator:
    batch_size: 256
    clip_denoised: data
    ddim_eta: 1.0
    ddim_stride: 10
    ema: false
    embed_dim: 128
    grad_clip: 1.0
    hidden: *id001
    loss: l2
    lr: 0.001
    n_diffusion_steps: 100
    sampler: ddim
  generator_updates_per_step: 1
  replay_ratio: null
  reset_optimizer: true
  samples_per_task: 5000
  state_generator:
    batch_size: 256
    clip_denoised: data
    ddim_eta: 0.0
    ddim_stride: 10
    ema: false
    embed_dim: 128
    grad_clip: 1.0
    hidden: *id002
    loss: l2
    lr: 0.0001
    n_diffusion_steps: 100
    sampler: ddim
task_agnostic: false
