# cugro-bc-distill: an ablation of CuGRO (card cugro.yaml; github NJU-RL/CuGRO): CuGRO's dual
# generative replay (the state generator and the behavior generator, replayed as in CuGRO) with
# the harness's BC MLP as the policy, distilled from the current data plus the generated
# (state, action) pairs, in place of CuGRO's agent (the behavior model's sampled actions picked
# by a multi-head critic). It asks how much of CuGRO's result is the critic's selection.
name: cugro-bc-distill
description: "CuGRO ablation - dual diffusion replay distilled into a BC policy (no critic, no action selection)"
include: _bc_learner.yaml       # the policy learns single (state, action) pairs: the MLP learner
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: bc                   # the ablation: the harness's BC policy (CuGRO acts with its behavior model + critic: card cugro)
  strategy: cugro
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # CuGRO normalizes per task (LimitsNormalizer); corl-bench's per-task GaussianNormalizer
strategy:
  replay_ratio: null            # null = CuGRO: batches uniform over the new data and k generated sets of its size, k / (k + 1) generated at task k
  samples_per_task: null        # null = CuGRO: as many generated pairs per past task as the new task has transitions (data_len)
  generator_updates_per_step: 1 # corl-bench: each generator takes one step per learner update (CuGRO: 600 epochs each, behavior model first)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True (CuGRO builds the generators' Adams anew per task too)
  state_generator:
    hidden: [512, 256, 128]     # CuGRO GenerateNet / ScoreNet: residual blocks 512, 256, 128 (down), 128 (middle), 256, 512 (up)
    embed_dim: 128              # CuGRO: the width the blocks read (64-wide step and condition embeddings, raised to 128 by the shared sort_t MLP)
    n_diffusion_steps: 1000     # corl-bench: discrete cosine schedule, K = 1000 (CuGRO: continuous VP-SDE, linear schedule)
    loss: l2                    # CuGRO: denoising score matching (equivalent to the epsilon MSE)
    sampler: ddim               # corl-bench: DDIM ...
    ddim_stride: 10             # ... 100 steps (CuGRO: DPM-Solver, --diffusion_steps 100)
    ddim_eta: 0.0               # corl-bench: deterministic DDIM given the initial noise (DPM-Solver is deterministic too)
    ema: false                  # CuGRO: no EMA
    lr: 1.0e-4                  # CuGRO: --lr 1e-4 per DDP process (see deviations)
    batch_size: 4096            # CuGRO: --batch_size 4096 per DDP process
    grad_clip: 1.0              # CuGRO: clip_grad_norm_ 1.0
    clip_denoised: data         # corl-bench: x0 clipped at every DDIM step to the range of the states trained on (CuGRO's DPM-Solver does not clip inside its steps; state_sample clips the final sample to [-1, 1]); Hopper at quick: W1 0.144 against 0.160 unclipped, max |x| 4.05 against 6.92 (real 3.72)
  behavior_generator:           # CuGRO: the same network family and training settings as the state generator
    hidden: [512, 256, 128]     # CuGRO GenerateNet / ScoreNet: residual blocks 512, 256, 128 (down), 128 (middle), 256, 512 (up)
    embed_dim: 128              # CuGRO: the width the blocks read (64-wide step and condition embeddings, raised to 128 by the shared sort_t MLP)
    n_diffusion_steps: 1000     # corl-bench: discrete cosine schedule, K = 1000 (CuGRO: continuous VP-SDE, linear schedule)
    loss: l2                    # CuGRO: denoising score matching (equivalent to the epsilon MSE)
    sampler: ddim               # corl-bench: DDIM ...
    ddim_stride: 10             # ... 100 steps (CuGRO: DPM-Solver, --diffusion_steps 100)
    ddim_eta: 0.0               # corl-bench: deterministic DDIM given the initial noise (DPM-Solver is deterministic too)
    ema: false                  # CuGRO: no EMA
    lr: 1.0e-4                  # CuGRO: --lr 1e-4 per DDP process (see deviations)
    batch_size: 4096            # CuGRO: --batch_size 4096 per DDP process
    grad_clip: 1.0              # CuGRO: clip_grad_norm_ 1.0
    clip_denoised: data         # corl-bench: x0 clipped to the range of the actions trained on (CuGRO clips the sampled actions to [-1, 1] of its per-task min-max normalizer: see deviations)
overrides: {}
presets:                        # the generators' CPU scaling (the learner's is in its part file)
  smoke: {strategy.state_generator.hidden: [32, 16], strategy.state_generator.embed_dim: 16,
          strategy.state_generator.n_diffusion_steps: 20, strategy.state_generator.batch_size: 32,
          strategy.behavior_generator.hidden: [32, 16], strategy.behavior_generator.embed_dim: 16,
          strategy.behavior_generator.n_diffusion_steps: 20, strategy.behavior_generator.batch_size: 32,
          strategy.samples_per_task: 256}
  quick: {strategy.state_generator.hidden: [256, 128, 64], strategy.state_generator.n_diffusion_steps: 100,
          strategy.state_generator.batch_size: 256, strategy.behavior_generator.hidden: [256, 128, 64],
          strategy.behavior_generator.n_diffusion_steps: 100, strategy.behavior_generator.batch_size: 256,
          strategy.behavior_generator.lr: 1.0e-3, strategy.behavior_generator.ddim_eta: 1.0,
          strategy.samples_per_task: 5000}   # the behavior generator's lr and eta: measured below
# Why the quick behavior generator differs (lr 1e-3, stochastic DDIM): its replayed labels were
# the weak link. `python benchmarks/scripts/generator_fidelity.py --method cugro-bc-distill --steps 2000`
# (Hopper-v5 medium, 2000 updates, 2000 real states; one seed): the state generator is close
# (W1 0.144, std ratio 0.89), but the behavior generator's actions for real states had an MSE
# to the data's actions of 0.234 at CuGRO's lr 1e-4 with deterministic DDIM, against 0.050 for
# the BC policy's (a sampler pays the data's own action noise on top); 0.199 with eta 1, 0.144
# with lr 1e-3, 0.119 with both. In the d4rl-m quick run with the old labels Hopper fell from
# 0.305 to 0.023 after Walker2d despite the replay.
deviations:
  - "the ablated part: no critic and no Q-weighted action selection (CuGRO, card cugro: 32 sampled actions picked by softmax(100 Q) of a multi-head critic distilled on generated pairs); the harness's BC learner is the policy, trained on the new data plus the generated pairs, and acts deterministically"
  - "the generators train at lr 1e-4 on batches of 4096 with the element-mean loss: one DDP process's --lr and --batch_size, where CuGRO's Adam step is lr 8e-4 (lr x world size 8) on the gradient averaged over 8 x 4096 rows, of a loss summed over the dims (the card cugro follows that step: lr 8e-4, batch 32768, loss_reduction sum); (1e-4, 4096) is that step's equivalent under the linear-scaling rule CuGRO applies. Kept because the measurements above were made with them (the state generator at 1e-4 at quick); so this ablation's replay differs from cugro's in these settings as well as in the policy"
  - "a discrete cosine-schedule epsilon diffusion (the diffuser learner's GaussianDiffusion) with DDIM replaces CuGRO's continuous VP-SDE score model with DPM-Solver; the MLP denoiser embeds the step with sinusoids instead of Gaussian Fourier features"
  - "the two generators train concurrently with the policy, one update each per policy update, instead of 600 epochs each in turn (behavior model, then state generator); the state generator skips the last task, as CuGRO"
  - "the generated pool is fixed per task (generated once at the task's start, as CuGRO) and mixed into every batch at exactly the replay share (CuGRO draws uniformly from the concatenation: the same share in expectation)"
  - "states are Gaussian-normalized per task (CuGRO: min-max to [-1, 1]); the DDIM steps of both generators clip x0 to the per-dimension range of everything they trained on, all tasks' rows together (CuGRO's DPM-Solver does not clip inside its steps; its action_sample and state_sample clip the final samples to [-1, 1], the range of that task's min-max normalizer; measured in state_generator.clip_denoised)"
  - "actions are not normalized: the behavior generator and the policy train on the raw actions, so the [-1, 1] clamp of the generated actions is the environment's bound; CuGRO min-max normalizes each task's actions to [-1, 1] for its behavior model (main-gene.py), so its clip is to the task's data range, and unnormalizes the samples afterwards (critic.py). corl-bench's alignments normalize only states and hand every learner the environment's actions, which are already in [-1, 1] on these sequences"
  - "the behavior generator models the padded action vector; padded dimensions are zeros in the data and are masked out of the policy's loss"
  - "smoke and quick presets: narrower MLPs, K = 20 / 100 with 2 / 10 DDIM steps, batch 32 / 256 and 256 / 5000 generated pairs per past task (samples_per_task: exactly that many, whatever the new task's size; CPU budget); at quick the behavior generator trains at lr 1e-3 (CuGRO 1e-4, for 600 epochs) and samples with stochastic DDIM (measured above)"
search_space:                   # Optuna ranges (fairness issue)
  strategy.replay_ratio: {type: float, low: 0.5, high: 0.9}        # CuGRO's k / (k + 1) spans 0.5 (task 2) to 0.9 (task 10)
  strategy.behavior_generator.lr: {type: float, low: 3.0e-5, high: 1.0e-3, log: true}   # CuGRO 1e-4 up to the quick preset's measured 1e-3
  learner.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}  # around CW's 1e-3
