# vqcd: VQ-CD (Hu et al., "Tackling Continual Offline RL through Selective Weights Activation
# on Aligned Spaces", arXiv 2410.15698). Official code unreachable; code-level details from
# its predecessor CoD (github JF-Hu/Continual_Diffuser) and Decision Diffuser
# (github anuragajay/decision-diffuser). Every deviation is listed under `deviations`.
name: vqcd
description: VQ-CD - QSA alignment + masked temporal U-Net diffuser (SWA) + inverse dynamics
method:
  alignment: vq                 # VQ-CD: QSA, quantized spaces alignment
  learner: diffuser             # VQ-CD: Decision-Diffuser-style planner over (aligned) states
  strategy: masks               # VQ-CD: SWA, disjoint per-task masks over the conv kernels
alignment:
  normalize: true               # CoD: a GaussianNormalizer per task, fitted in its phase
  num_codes: 512                # VQ-CD Table 3: 512 codebook entries per task (states and actions)
  state_latents: 10             # VQ-CD Table 3: q = 10 state latents ...
  action_latents: 5             # VQ-CD Table 3: 5 action latents ...
  latent_dim: 2                 # VQ-CD Table 3: ... of size p = 2 (aligned state 20-d, action 10-d)
  hidden: 256                   # VQ-CD Table 3: QSA MLP hidden 256
  commitment: 0.25              # VQ-CD Table 3: commitment cost 0.25 (VQ-VAE)
  rho: 3.0                      # VQ-CD: codebook vectors clipped to norm <= 3.0 after each update
  lr_start: 1.0e-3              # VQ-CD Table 3: QSA lr decays 1e-3 ...
  lr_end: 1.0e-4                # ... to 1e-4
  batch_size: 256               # corl-bench: not stated for QSA; the learner's default scale
  steps: null                   # corl-bench: null = steps_ratio x run.steps_per_task
  steps_ratio: 0.5              # corl-bench: not stated; QSA's VQ loss needs thousands of steps to settle
  codebook_init: data           # corl-bench: entries from the first batch's encodings (more codes used than U(-1/512, 1/512))
learner:
  horizon: 8                    # VQ-CD Table 3: sequence length T_e = 8
  dim: 128                      # CoD default (59.7M-parameter U-Net); see deviations for Table 3's "hidden 256"
  dim_mults: [1, 4, 8]          # CoD / Decision Diffuser default
  kernel_size: 5                # CoD: conv kernel 5
  n_diffusion_steps: 200        # VQ-CD Table 3: K = 200
  ddim_stride: 20               # VQ-CD: DDIM stride 20 (10 denoising steps)
  condition_dropout: 0.25       # VQ-CD Table 3 / Decision Diffuser: classifier-free guidance dropout
  guidance_scale: 1.2           # VQ-CD Table 3: w = 1.2
  returns_condition: true       # VQ-CD: conditioned on the normalized return
  clip_denoised: true           # Decision Diffuser: x0 clipped to [-1, 1]
  discount: 0.99                # VQ-CD paper: discounted returns-to-go, gamma 0.99 (CoD code: 1.0, undiscounted)
  target_return: 0.95           # VQ-CD Table 3 and CoD code (the paper's Algorithm 2 says 0.8)
  ema_decay: 0.995              # CoD: EMA 0.995 ...
  ema_every: 10                 # ... every 10 steps ...
  ema_start: 2000               # ... from step 2000
  inv_hidden: 256               # CoD / Decision Diffuser: inverse dynamics 2*obs -> 256 -> 256 -> act
  lr: 3.0e-4                    # VQ-CD Table 3: lr 3e-4, Adam (dense)
  batch_size: 32                # VQ-CD Table 3: batch 32
  grad_clip: null               # CoD: none
strategy:
  mask_rate: null               # VQ-CD: 1/I for I tasks (null = 1 / number of tasks)
  unmasked: per_task            # corl-bench: biases, norms and embedding MLPs kept per task (not covered by the paper)
  inverse_dynamics: shared      # VQ-CD: one inverse dynamics model for all tasks (options: per_task, frozen_after_first)
  release_fraction: 0.5         # corl-bench: share of each task's positions released when capacity runs out
overrides:                      # QSA is skipped where all tasks share one space, as in the paper
  cw3: {method.alignment: none}
  cw10: {method.alignment: none}
  cw20: {method.alignment: none}
  antdir-4-18-26-34-42-49: {method.alignment: none}
  antdir-10-15-19-25: {method.alignment: none}
presets:                        # how VQ-CD scales; steps, data and evaluation come from the preset
  smoke: {learner.dim: 8, learner.n_diffusion_steps: 20, learner.ddim_stride: 10, learner.ema_start: 10,
          alignment.num_codes: 16, alignment.hidden: 32, learner.inv_hidden: 32}
  quick: {learner.dim: 16, learner.n_diffusion_steps: 100, learner.ddim_stride: 10, learner.ema_start: 500,
          run.eval_every: 0}
  paper: {run.steps_per_task: 500000}   # VQ-CD Table 3: 500k steps per task
deviations:
  - "unmasked parameters (conv biases, GroupNorm, time/return MLPs) are kept per task; the paper's masks cover only the kernels"
  - "capacity release prunes by magnitude only: the paper's >=90%-of-score check needs evaluation or data the protocol does not give a method"
  - "actions at evaluation come from DDIM (eta 0) with one fixed noise draw per (seed, task), so they are a pure function of the observation"
  - "quick preset: U-Net width 16, K = 100 with 10 DDIM steps, evaluation at task ends only (CPU budget: a width-32 update takes ~0.2 s on this CPU)"
  - "U-Net width 128 (CoD's default, 59.7M parameters) rather than 256: with dim_mults (1, 4, 8) width 256 gives 239M parameters, far from the 89.1M VQ-CD reports, so Table 3's 'hidden 256' is read as the MLP widths (QSA, inverse dynamics)"
search_space: {}                # VQ-CD is the method under study: run at its published settings
