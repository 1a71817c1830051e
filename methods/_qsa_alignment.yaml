# QSA (VQ-CD's quantized spaces alignment), shared by vqcd and every `-vq` variant.
# Source: VQ-CD Table 3 (arXiv 2410.15698) unless marked corl-bench.
alignment:
  normalize: true               # CoD: a GaussianNormalizer per task, fitted in its phase; here the states only, before QSA's state encoder (QSA encodes the raw [-1, 1] actions; CoD also normalizes its actions)
  num_codes: 512                # VQ-CD Table 3: 512 codebook entries per task (states and actions)
  state_latents: 10             # VQ-CD Table 3: q = 10 state latents ...
  action_latents: 5             # VQ-CD Table 3: 5 action latents ...
  latent_dim: 2                 # VQ-CD Table 3: ... of size p = 2 (aligned state 20-d, action 10-d)
  hidden: 256                   # VQ-CD Table 3: QSA MLP hidden 256
  commitment: 0.25              # VQ-CD Table 3: "commitment cost coefficient 0.25"; its eq. 4, L_QSA = E||x - f_VQD(z_q)||^2 + E||sg(z_q) - z_e||^2 + E||sg(z_e) - z_q||^2, prints no coefficient, so it is read as VQ-VAE's beta (van den Oord et al. 2017, eq. 3): 0.25 on the encoder's commitment term ||z_e - sg(z_q)||^2, 1 on the codebook term ||sg(z_e) - z_q||^2 (element means: see vqcd's deviations)
  rho: 3.0                      # VQ-CD Table 3: codebook embedding limit rho 3.0; its text clips "the quantized vector z_q" after every codebook update. Eq. 4's constraint itself is a display formula we could not read (a norm or a per-entry bound): corl-bench rescales each codebook row to norm <= rho
  lr_start: 1.0e-3              # VQ-CD Table 3: QSA lr decays 1e-3 ...
  lr_end: 1.0e-4                # ... to 1e-4 (Appendix A.2 names no schedule shape: corl-bench decays by a cosine)
  batch_size: 256               # corl-bench: not stated for QSA; the learner's default scale
  steps: null                   # corl-bench: null = steps_ratio x run.steps_per_task
  steps_ratio: 0.5              # corl-bench: half the task's steps (VQ-CD's loss analysis, Appendix B.1, trains QSA 5e5 steps per task, the SWA diffuser's 500k); QSA's VQ loss needs thousands of steps to settle
  aligned_states: quantized     # VQ-CD: the planner diffuses the quantized states z_q; `encoded` = the encoder's z_e (an ablation)
  standardize_states: true      # corl-bench: the planner's state latents standardized per task with the task's own statistics (CoD's GaussianNormalizer, applied to the space the planner diffuses); false = divided by rho (per-dim std 0.14-0.33: HalfCheetah scores 0.011 against 0.232 standardized, results/learning-budget-d4rl-m.md; see vqcd's deviations)
  codebook_init: data           # corl-bench: entries from the first batch's encodings (more codes used than U(-1/512, 1/512))
presets:
  smoke: {alignment.num_codes: 16, alignment.hidden: 32}
  quick: {alignment.steps: 5000}   # corl-bench: half of quick's 2000 steps per task (1000) leaves QSA unsettled: HalfCheetah state recon 0.031 / VQ loss 0.069 / 49% of the codes used at 1000 steps, 0.0035 / 0.0044 / 98% at 5000, 0.0027 / 0.0055 / 98% at 10000 (Walker2d alike); about 100 s per task on one core
  paper: {alignment.steps_ratio: 1.0}   # VQ-CD Appendix B.1: QSA trains as many steps as the planner (5e5 per task)
