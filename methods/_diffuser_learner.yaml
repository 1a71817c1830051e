# The diffuser learner (VQ-CD's SWA planner without its masks), shared by vqcd and by every
# diffuser-based baseline so that the continual strategy is the only difference between them.
# Sources: VQ-CD Table 3 (arXiv 2410.15698), CoD (github JF-Hu/Continual_Diffuser),
# Decision Diffuser (github anuragajay/decision-diffuser).
learner:
  horizon: 8                    # VQ-CD Table 3: sequence length T_e = 8
  dim: 128                      # DD locomotion config and CoD config dim = 128 (59.7M-parameter U-Net); CoD builds its return-conditioned inverse-dynamics U-Net without dim, so it has its default 64 (see vqcd's deviations, also for Table 3's "hidden 256")
  dim_mults: [1, 4, 8]          # CoD / Decision Diffuser default
  kernel_size: 5                # CoD: conv kernel 5
  n_diffusion_steps: 200        # VQ-CD Table 3: K = 200
  ddim_stride: 20               # VQ-CD: DDIM stride 20 (10 denoising steps)
  ddim_eta: 1.0                 # CoD: DDIMSampler(eta=1), the stochastic DDIM (the paper only says "DDIM"); 0 = deterministic
  noise_scale: 1.0              # CoD: DDIMSampler draws x_T and each step's noise from N(0, I); DD samples them at 0.5 N(0, I)
  prediction: epsilon           # VQ-CD / DD / CoD: predict_epsilon True; x0 = Diffuser's locomotion config (predict_epsilon False)
  min_snr_gamma: null           # VQ-CD / DD / CoD: every step weighted 1; 5 = Min-SNR-gamma (Hang et al. 2023, arXiv 2303.09556)
  condition_dropout: 0.25       # VQ-CD Table 3 / Decision Diffuser: classifier-free guidance dropout
  guidance_scale: 1.2           # VQ-CD Table 3: w = 1.2
  returns_condition: true       # VQ-CD: conditioned on the normalized return
  clip_denoised: auto           # corl-bench: auto = data: x0 clipped to the per-dimension range of the windows each task trained on in its phase (DD's rule, see below); false / true (= 1) / a number c = [-c, c]
  discount: 0.99                # VQ-CD paper: discounted returns-to-go, gamma 0.99 (CoD code: 1.0, undiscounted)
  termination_penalty: -100.0   # DD locomotion config and CoD base_parameters: -100 added to a terminal step's reward before returns-to-go (CoD's ant_dir config: 0, see overrides)
  target_return: 0.95           # VQ-CD Table 3 and CoD code (the paper's Algorithm 2 says 0.8)
  ema_decay: 0.995              # DD / CoD: EMA decay 0.995 ...
  ema_every: 10                 # ... every 10 optimizer updates (DD's trainer counts optimizer steps; CoD's 10 counts batches, 2 per update: every 5 updates) ...
  ema_start: 2000               # ... from update 2000 (DD; CoD's 2000 batches = update 1000)
  inv_hidden: 256               # CoD / Decision Diffuser: inverse dynamics 2*obs -> 256 -> 256 -> act
  ema_inverse_dynamics: false   # corl-bench: act with the online inverse dynamics (DD and CoD act with their EMA model, which holds it: true; refused under packnet; see vqcd's deviations)
  lr: 3.0e-4                    # VQ-CD Table 3: lr 3e-4, Adam (dense)
  batch_size: 32                # VQ-CD Table 3: batch 32
  gradient_accumulate_every: 2  # DD / CoD trainers: the gradients of 2 batches of 32 per optimizer step (64 windows)
  grad_clip: null               # CoD: none
overrides:                      # CoD's continual_diffuser (ant_dir) config: termination_penalty = 0
  antdir-4-18-26-34-42-49: {learner.termination_penalty: 0.0}
  antdir-10-15-19-25: {learner.termination_penalty: 0.0}
presets:                        # how the diffuser scales on a CPU; steps, data and episodes come from the preset
  smoke: {learner.dim: 8, learner.n_diffusion_steps: 20, learner.ddim_stride: 10, learner.ema_start: 10,
          learner.inv_hidden: 32, learner.gradient_accumulate_every: 1, learner.prediction: x0}
  quick: {learner.dim: 32, learner.n_diffusion_steps: 100, learner.ddim_stride: 10, learner.ema_start: 500,
          learner.ema_every: 1, learner.ema_decay: 0.99,
          learner.prediction: x0,   # Diffuser's locomotion config: at quick budgets epsilon prediction does not learn (see below)
          learner.gradient_accumulate_every: 1,   # one batch per update, as quick was measured (the learning-budget study compares)
          run.eval_every: 0}      # width-32 U-Net, 10 DDIM steps, EMA window ~100 updates; evaluation at task ends only
# Why x0 prediction at quick (and smoke, so tests run the path quick runs): the one-step plan
# s_hat_{t+1} of an epsilon-predicting U-Net passes through x0 = (x - sqrt(1 - a) eps) / sqrt(a),
# which scales its epsilon error by up to ~7 at the first DDIM step; an x0-predicting U-Net
# regresses the window itself, as behaviour cloning regresses the action, and learns at a
# comparable number of updates. DD, CoD and VQ-CD predict epsilon (the paper preset keeps it);
# Diffuser's locomotion config (jannerm/diffuser, predict_epsilon False) predicts x0. The
# learning-budget study compares the two per task and update count, against BC on the same data:
# results/learning-budget-d4rl-m.md (`python benchmarks/scripts/learning_budget.py`).
# Why the quick EMA differs: the paper preset's EMA (DD's: 0.995 every 10 optimizer updates)
# averages over the last ~2000 updates, the whole quick task (CoD's, every 10 batches = 5
# updates, over ~1000, half of it), so it samples from a blend of half-trained weights. Measured on
# Hopper-v5 medium (`python benchmarks/scripts/diffuser_single_task.py`, width 32, 3000 updates,
# one trained model): one-step plan error (RMSE of s_hat_{t+1}, normalized units; predicting no
# change scores 0.209) 1.66 from that EMA's U-Net (0.995 every 10 updates) and 0.50 from the
# online U-Net (DDIM eta 0).
# With the quick EMA above: 0.51 (eta 0) and 0.27 (eta 1), Hopper score 0.107 and 0.129 after
# 3000 updates, 0.150 and 0.178 after 4000. Why eta 1: the same 3000-update model gives 0.28
# (eta 1) against 0.50 (eta 0) with the online U-Net. Clipping x0 to [-1, 1] (DD's clip; CoD
# clamps its intermediate DDIM samples, not x0, to the min / max of the task's normalized
# actions) helps only a lagging EMA (0.62 against 1.19) and hurts the online U-Net (0.41
# against 0.28).
# Why width 32 at quick: the first U-Net level carries every state dim at full resolution, so
# a width below the state width (QSA 20, CW 39) is a bottleneck. Measured on cw3 hammer
# (`python benchmarks/scripts/diffuser_loss.py --dim 16|32`, batch 32, lr 3e-4): loss after 1000 updates
# 0.789 at width 16 and 0.669 at width 32, at about the same time per update on this CPU
# (Python overhead dominates both).
# Why clip_denoised auto (= data): Decision Diffuser clips x0 to [-1, 1], the range of its
# CDFNormalizer (each dim mapped through its empirical CDF onto [-1, 1]), i.e. to the data's
# range. corl-bench's spaces (Gaussian-normalized states,
# QSA's z_q / rho) have no fixed range, so the learner records each task's per-dimension
# min / max over the windows it trains on in the task's own phase and clips x0 to the task's
# own range (the union when acting task-agnostically). The range is frozen when the phase
# ends: replayed rows of a past task (a memory, or DGR's generated windows, which the
# generator clips only to its union range over all tasks) do not widen it. Without a clip,
# x0 = (x - sqrt(1 - a_t) eps) / sqrt(a_t) scales any epsilon error by sqrt(1 - a_t) / sqrt(a_t):
# about 7.1 at the first DDIM step actually taken (t = K - stride = 90 at K = 100, stride 10;
# 6.7 at t = 180 for K = 200, stride 20), and 2029 at t = K - 1 = 99, which only the full
# ancestral chain visits.
# Measured with `python benchmarks/scripts/diffuser_single_task.py --eta 1 --ema-every 1
# --ema-decay 0.99 --clip X` on Hopper-v5 medium (width 32): in QSA's space (--align vq) after
# 3000 updates, plan error 3.86 (no clip) / 0.57 (clip 1: z_q / rho lies in [-1, 1]) / 0.21
# (data), Hopper score 0.029 / 0.032 / 0.095; on raw states after 2000 updates 0.43 / - / 0.39,
# score 0.130 / - / 0.131 (a clip of x0 to [-1, 1] cuts 36% of Gaussian-normalized Hopper values
# and raised the plan error from 0.28 to 0.41; CoD clamps its intermediate DDIM samples, not x0,
# to the min / max of each task's normalized actions).
# Why padded dims are masked: under pad alignment (every baseline on D4RL's different state
# widths) a task's padded zeros would be noised, fitted by the loss and sampled as noise, so the
# U-Net carries noise channels it must learn to ignore; the learner takes each task's dims from
# the alignment (Learner.set_observation_masks) and diffuses only those.
