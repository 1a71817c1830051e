# vqcd: VQ-CD (Hu et al., "Tackling Continual Offline RL through Selective Weights Activation
# on Aligned Spaces", arXiv 2410.15698). The paper names its code (JFHu/Vector_Quantized_Continual_Diffuser),
# which this project could not fetch; code-level details from
# its predecessor CoD (github JF-Hu/Continual_Diffuser) and Decision Diffuser
# (github anuragajay/decision-diffuser). Every deviation is listed under `deviations`.
name: vqcd
description: VQ-CD - QSA alignment + masked temporal U-Net diffuser (SWA) + inverse dynamics
include: [_diffuser_learner.yaml, _qsa_alignment.yaml]   # shared with every diffuser / QSA variant
method:
  alignment: vq                 # VQ-CD: QSA, quantized spaces alignment
  learner: diffuser             # VQ-CD: Decision-Diffuser-style planner over (aligned) states
  strategy: masks               # VQ-CD: SWA, disjoint per-task masks over the conv kernels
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
presets:                        # the learner's and QSA's scaling are in their part files
  paper: {run.steps_per_task: 500000}   # VQ-CD Table 3: 500k steps per task
deviations:
  - "unmasked parameters (conv biases, GroupNorm, time/return MLPs) are kept per task; the paper's masks cover only the kernels"
  - "capacity release prunes by magnitude only: the paper's >=90%-of-score check needs evaluation or data the protocol does not give a method"
  - "actions at evaluation come from DDIM (eta 1, as CoD) drawing from one noise stream per evaluation, seeded by (seed, task), so an evaluation is reproducible whatever was evaluated before"
  - "x0 is clipped to each task's trained per-dimension range of the aligned states while sampling (clip_denoised auto = data; DD clips to [-1, 1], its normalized data's range) and each DDIM update uses the epsilon recomputed from the clipped x0, so it is the step of the clipped x0's posterior; CoD clamps its intermediate DDIM samples (not x0) to each task's normalized range"
  - "quick and smoke presets: the U-Net predicts x0 (Diffuser's locomotion config) where VQ-CD, DD and CoD predict epsilon: at quick budgets epsilon prediction does not learn (results/learning-budget-d4rl-m.md); the paper preset predicts epsilon"
  - "quick preset: U-Net width 32, K = 100 with 10 DDIM steps, an EMA window of ~100 updates instead of ~2000, one batch of 32 per update instead of DD/CoD's 2 accumulated batches, evaluation at task ends only, QSA fitted 5000 steps per task (the paper: as many as the planner, 5e5) (CPU budget; see _diffuser_learner.yaml and _qsa_alignment.yaml for the measurements)"
  - "the planner diffuses QSA's state latents standardized per task and latent dimension with statistics of the task's own encoded states, fitted in its phase (alignment.standardize_states true): VQ-CD does not say how z_q is scaled for the diffuser, and CoD and DD standardize the states their planner diffuses (GaussianNormalizer). Divided by rho instead (standardize_states false) the latents have a per-dimension std of 0.14-0.33, so few diffusion steps have a signal-to-noise ratio above 1, and the diffuser in QSA's space fails HalfCheetah (0.011 at 1000 updates against 0.232 standardized; results/learning-budget-d4rl-m.md, rows diffuser-qsa with and without [alignment.standardize_states=false]). Action latents stay divided by rho (regression targets in [-1, 1])"
  - "the padding variants (method.alignment=pad) diffuse only each task's own state dims: the padded zeros are not noised, not in the loss and stay 0 when sampled (the paper does not say how its padding baselines treat them)"
  - "the inverse dynamics trains on a window's consecutive pairs inside its episode only (pair_mask); DD's zero-padded windows also train it on pairs past an episode's end"
  - "QSA's squared norms (eq. 4's E||.||^2) are element means (F.mse_loss, as the common VQ-VAE code writes them); sums over each vector would weigh the two VQ terms against the reconstruction by latent width / input width (20 / 11 for Hopper's states, 10 / 3 for its actions). VQ-CD's code, which would settle it, could not be read"
  - "U-Net width 128 (CoD's default, 59.7M parameters) rather than 256: with dim_mults (1, 4, 8) width 256 gives 239M parameters, far from the 89.1M VQ-CD reports, so Table 3's 'hidden 256' is read as the MLP widths (QSA, inverse dynamics)"
search_space: {}                # VQ-CD is the method under study: run at its published settings
