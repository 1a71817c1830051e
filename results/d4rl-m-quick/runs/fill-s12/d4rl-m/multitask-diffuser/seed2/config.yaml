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
  batch_size: 32
  clip_denoised: auto
  condition_dropout: 0.25
  ddim_eta: 1.0
  ddim_stride: 10
  dim: 32
  dim_mults:
  - 1
  - 4
  - 8
  discount: 0.99
  ema_decay: 0.99
  ema_every: 1
  ema_inverse_dynamics: false
  ema_start: 500
  grad_clip: null
  gradient_accumulate_every: 1
  guidance_scale: 1.2
  horizon: 8
  inv_hidden: 256
  kernel_size: 5
  lr: 0.0003
  min_snr_gamma: null
  n_diffusion_steps: 100
  noise_scale: 1.0
  prediction: x0
  returns_condition: true
  target_return: 0.95
  termination_penalty: -100.0
method:
  alignment: pad
  learner: diffuser
  name: multitask-diffuser
  reference: true
  strategy: multitask
provenance:
  card: multitask-diffuser.yaml
  card_preset:
    learner.ddim_stride: 10
    learner.dim: 32
    learner.ema_decay: 0.99
    learner.ema_every: 1
    learner.ema_start: 500
    learner.gradient_accumulate_every: 1
    learner.n_diffusion_steps: 100
    learner.prediction: x0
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
seed: 2
sequence: d4rl-m
strategy: {}
task_agnostic: false
