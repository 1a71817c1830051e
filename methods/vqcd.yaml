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
  - "x0 is clipped to each task's trained per-dimension range of the aligned states while sampling (clip_denoised auto = data; DD clips to [-1, 1], its normalized data's range) and each DDIM update uses the epsilon recomputed from the clipped x0, so it is the step of the clipped x0's posterior; CoD clamps its intermediate DDIM samples (not x0) to the min / max of each task's normalized actions"
  - "quick and smoke presets: the U-Net predicts x0 (Diffuser's locomotion config) where VQ-CD, DD and CoD predict epsilon: at quick budgets epsilon prediction does not learn (results/learning-budget-d4rl-m.md); the paper preset predicts epsilon"
  - "quick preset: U-Net width 32, K = 100 with 10 DDIM steps, an EMA window of ~100 updates instead of ~2000, one batch of 32 per update instead of DD/CoD's 2 accumulated batches, evaluation at task ends only, QSA fitted 5000 steps per task (the paper: as many as the planner, 5e5) (CPU budget; see _diffuser_learner.yaml and _qsa_alignment.yaml for the measurements)"
  - "the planner diffuses QSA's state latents standardized per task and latent dimension with statistics of the task's own encoded states, fitted in its phase (alignment.standardize_states true): VQ-CD does not say how z_q is scaled for the diffuser, and CoD standardizes the states its planner diffuses (GaussianNormalizer, per task; DD maps each state dim through its empirical CDF onto [-1, 1], CDFNormalizer). Divided by rho instead (standardize_states false) the latents have a per-dimension std of 0.14-0.33, so few diffusion steps have a signal-to-noise ratio above 1, and the diffuser in QSA's space fails HalfCheetah (0.011 at 1000 updates against 0.232 standardized; results/learning-budget-d4rl-m.md, rows diffuser-qsa with and without [alignment.standardize_states=false]). Action latents stay divided by rho (regression targets in [-1, 1])"
  - "the padding variants (method.alignment=pad) diffuse only each task's own state dims: the padded zeros are not noised, not in the loss and stay 0 when sampled (the paper does not say how its padding baselines treat them)"
  - "windows start at every transition and, past an episode's end, repeat its final next-state, which the U-Net diffuses like a real step (protocol/guard.py sample_windows; the inverse dynamics sees only the pairs inside the episode, pair_mask); CoD makes only windows that lie inside an episode (datasets/sequence_dataset.py make_indices), and DD's run on into its buffer's zero rows, diffused and in its inverse-dynamics loss. corl-bench keeps a window for every transition (at horizon 8 an episode's last 7 steps would otherwise start none) and pads with an absorbing final state, one the episode can be in, where a zero row is not"
  - "QSA's squared norms (eq. 4's E||.||^2) are element means (F.mse_loss, as the common VQ-VAE code writes them); sums over each vector would weigh the two VQ terms against the reconstruction by latent width / input width (20 / 11 for Hopper's states, 10 / 3 for its actions). VQ-CD's code, which would settle it, could not be read"
  - "U-Net width 128 (DD's dim and the dim of CoD's config, 59.7M parameters) rather than 256: with dim_mults (1, 4, 8) width 256 gives 239M parameters, far from the 89.1M VQ-CD reports, so Table 3's 'hidden 256' is read as the MLP widths (QSA, inverse dynamics). CoD's return-conditioned inverse-dynamics U-Net is built without its config's dim (continual_diffuser_train.py) and so has width 64 (models/task_return_cond_temporal_unet.py)"
  - "the EMA (0.995 every 10 optimizer updates from update 2000 at the paper preset) counts optimizer updates, as DD's trainer does; CoD's trainer counts batches (self.step, 2 per optimizer update), so its EMA moves every 5 updates from update 1000 and averages over ~1000 updates rather than ~2000. VQ-CD's code could not be read, and the learner counts its schedules in optimizer updates, the harness's steps (run.steps_per_task)"
  - "only the U-Net has an EMA copy: actions come from the online inverse dynamics applied to the EMA U-Net's plan, where DD acts with its EMA model's inverse dynamics (scripts/evaluate_inv_parallel.py) and CoD evaluates its EMA model, which holds its inverse dynamics. The continual strategies (SWA's per-task inverse dynamics, PackNet, the regularizers) freeze or protect a task's weights on the online network, and an EMA copy of a finished task's inverse dynamics would keep moving unless every strategy froze it too; the committed results were made this way. `learner.ema_inverse_dynamics: true` acts with an EMA copy on the U-Net's schedule, as DD and CoD do: it stays still while the online copy is frozen (SWA's frozen_after_first), follows SWA's shared or per-task split, and is refused under PackNet, whose pruning it would not follow; not measured yet, so the card keeps the online one"
  - "actions are not normalized: the inverse dynamics regresses the raw actions, which every benchmark here bounds to [-1, 1] (alignment none or pad; under QSA the action latents divided by rho), and its output is clamped to [-1, 1]; CoD (GaussianNormalizer per task) and DD (CDFNormalizer) normalize the actions and unnormalize the output when acting. Raw actions are already a bounded target of a normalizer's scale, and the clamp to the action space needs no inverse map"
  - "a fresh Adam at every task's start (masks.py on_task_start), corl-bench's choice (VQ-CD's code could not be read): with zero moments and no weight decay, Adam leaves a kernel position whose gradient stays zero (outside the task's mask) where it is, so the live kernels stay 0 outside M_i with no re-zeroing after each update, where moments carried over from the previous task would move the positions it trained"
search_space: {}                # VQ-CD is the method under study: run at its published settings
