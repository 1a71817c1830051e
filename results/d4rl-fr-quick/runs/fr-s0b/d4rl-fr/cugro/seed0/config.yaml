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
  halfcheetah: corl_bench/mujoco/halfcheetah/full-replay-200000tr-v2
  hopper: corl_bench/mujoco/hopper/full-replay-200000tr-v2
  walker2d: corl_bench/mujoco/walker2d/full-replay-200000tr-v2
learner:
  alpha: 100.0
  batch_size: 256
  behavior:
    clip_denoised: data
    ddim_eta: 1.0
    ddim_stride: 10
    ema: false
    embed_dim: 128
    grad_clip: 1.0
    hidden: &id001
    - 256
    - 128
    - 64
    loss: l2
    loss_reduction: sum
    n_diffusion_steps: 100
    sampler: ddim
  candidates: 32
  critic_batch_size: 256
  critic_hidden: 512
  critic_layers: 3
  critic_lr: 0.001
  discount: 0.99
  grad_clip: null
  horizon: 1
  logit_cap: 40.0
  lr: 0.0008
  select: 4
method:
  alignment: pad
  learner: cugro
  name: cugro
  reference: false
  strategy: cugro
provenance:
  card: cugro.yaml
  card_preset:
    learner.batch_size: 256
    learner.behavior.ddim_eta: 1.0
    learner.behavior.hidden: *id001
    learner.behavior.n_diffusion_steps: 100
    learner.critic_batch_size: 256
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
seed: 0
sequence: d4rl-fr
strategy:
  critic_distill: 1.0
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
    loss_reduction: sum
    lr: 0.0008
    n_diffusion_steps: 100
    sampler: ddim
task_agnostic: false
