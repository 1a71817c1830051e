# dgr: deep generative replay (Shin et al., "Continual Learning with Deep Generative Replay",
# NeurIPS 2017) with a diffusion generator, as the DGR baseline of t-DGR (Yue et al., "t-DGR: A
# Trajectory-Based Deep Generative Replay Method for Continual Learning in Decision Making";
# github WilliamYue37/t-DGR, methods/dgr/train_DGR.py): a temporal U-Net generates state windows
# of past tasks from their task one-hot; the learner as it ended the previous task labels the
# generated states with actions; generated samples make up `replay_ratio` of every batch.
# The generator reads data only through the current task's TaskData handle.
name: dgr
description: "DGR - a task-conditioned diffusion generator of state windows replays past tasks, labelled by the previous learner"
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP, as t-DGR)
  strategy: dgr
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # as vqcd: a per-task GaussianNormalizer (the generator models normalized states)
strategy:
  replay_ratio: 0.85            # t-DGR code, its DGR baseline: --ratio 0.85 generated share (t-DGR itself 0.9; Shin et al.: importance of the new task 0.5)
  generator_replay_ratio: null  # null = t-DGR's dataset: W generated windows beside ~N real ones (one per start), share W / (W + N)
  pool_windows: null            # null = corl-bench's approximation of DGR's and t-DGR's count: ceil(ratio / (1 - ratio) * N / H) generated windows at each task start (N = the task's transitions), at least one per past task (see deviations)
  horizon: 16                   # t-DGR: --horizon 16 for a state learner; a window learner (diffuser) generates its own horizon
  trajectory_time: false        # DGR: no; t-DGR (card t-dgr): the generator is conditioned on the window's start step
  generator_updates_per_step: 1 # corl-bench: one generator update per learner update (DGR's baseline: two unsynchronized threads, the generator's own --steps 10000; t-DGR: the learner, then the generator; see deviations)
  warmup_ratio: 5.0             # t-DGR: --warmup 50000 extra generator steps on the first task, next to --steps 10000 per task
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True, the learner's optimizer (t-DGR keeps its learner's Adam: see deviations); the generator's carries over, as t-DGR's trainer
  generator:
    dim: 128                    # t-DGR: --dim 128
    dim_mults: [1, 2, 4, 8]     # t-DGR: TemporalUnet dim_mults (1, 2, 4, 8)
    kernel_size: 5              # t-DGR: kernel 5
    n_diffusion_steps: 1000     # t-DGR: --timesteps 1000, cosine schedule
    loss: l1                    # t-DGR: loss_type 'l1' on the noise
    sampler: ancestral          # t-DGR: the full ancestral chain (p_sample_loop)
    ddim_stride: 20             # corl-bench: used with sampler ddim (presets smoke, quick)
    ddim_eta: 1.0               # corl-bench: with sampler ddim, stochastic DDIM (as the diffuser learner's; measured below)
    ema: true                   # t-DGR: samples come from the EMA generator ...
    ema_decay: 0.995            # ... decay 0.995 ...
    ema_every: 10               # ... every 10 steps ...
    ema_start: 2000             # ... from step 2000
    lr: 1.0e-4                  # t-DGR: --lr 1e-4 (Adam)
    batch_size: 32              # t-DGR: --batch_size 32
    grad_clip: null             # t-DGR: max_grad_norm None
    clip_denoised: data         # t-DGR clips x0 to [-1, 1], its data's range; corl-bench's normalized states have none: the per-dimension range of what the generator trained on
overrides: {}
presets:                        # the generator's CPU scaling (the learner's is in its part file)
  smoke: {strategy.generator.dim: 8, strategy.generator.dim_mults: [1, 2], strategy.generator.n_diffusion_steps: 20, strategy.generator.sampler: ddim,
          strategy.generator.ddim_stride: 10, strategy.generator.ema_start: 10, strategy.warmup_ratio: 1.0}
  quick: {strategy.generator.dim: 16, strategy.generator.n_diffusion_steps: 100, strategy.generator.sampler: ddim,
          strategy.generator.ddim_stride: 10, strategy.generator.ema_start: 500, strategy.generator.ema_every: 1,
          strategy.generator.ema_decay: 0.99, strategy.warmup_ratio: 1.0}   # EMA window ~100 updates (see _diffuser_learner.yaml)
variants:                       # named variants: <name>-bc (MLP learner, t-DGR's setting), <name>-vq (QSA alignment)
  bc:
    description: "DGR (MLP behavior-cloning learner, as in t-DGR's experiments)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: "DGR (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
# Generator fidelity at quick (`python benchmarks/scripts/generator_fidelity.py --method dgr --steps 0
# --end-task --set run.steps_per_task=4000`: the generator alone, 4000 updates on Hopper-v5 medium,
# 2000 generated against 2000 real windows; W1 = mean per-dimension Wasserstein distance in
# normalized units, std ratio = generated / real, geometric mean over dims; one seed; the eta 0
# rows with --set strategy.generator.ddim_eta=0):
#   x0 not clipped, eta 0:         W1 4.58, std ratio 7.30, 71% of values outside the real range, max |x| 31.8 (real 4.6)
#   clip_denoised data, eta 0:     W1 1.04, std ratio 1.91, 14% outside
#   clip data, eta 0, lr 3e-4 / 1e-3: W1 1.23 / 1.38 (a higher lr is worse)
#   clip data, eta 0, dim 32:      W1 0.89, std ratio 1.73 (1.7x the update time)
#   clip data, eta 1 (the card):   W1 0.82, std ratio 1.68, 9% outside
deviations:
  - "the generator's budget is tied to the learner's: generator_updates_per_step (1) update per learner update, so steps_per_task per task (plus warmup_ratio x steps_per_task on the first task); DGR's baseline (methods/dgr/train_DGR.py) runs the learner (--epochs 250 over the real plus generated data) and the generator (--steps 10000 updates of 2 accumulated batches, 50000 more on the first task) in two threads that are not in lock-step, and t-DGR (methods/t-dgr/train_DGR.py) runs the learner's 300 epochs and then the generator's steps, one after the other. Coupled so that the presets' steps_per_task scales both budgets together, in one process"
  - "the learner's optimizer is reset at every task (Continual World's reset_optimizer_on_task_change: a fresh Adam for the diffuser, Adam's moments zeroed for the -bc MLP); t-DGR's learner trainer (trainer.py) builds its Adam once and keeps it across tasks (load_new_dataset swaps only the data). Kept as the setting every corl-bench baseline shares, so that the strategy is the only difference"
  - "pool_windows null approximates the sources' count: ceil(ratio / (1 - ratio) * N / H) windows, at least one per past task, dealt to the past tasks one window at a time (with trajectory_time each task's windows cycle through its start steps), i.e. ratio / (1 - ratio) generated states per real one; DGR generates 32 x max(ceil(ratio / (1 - ratio) * N / (32 H)), past tasks) windows, one past task per batch of 32, and t-DGR whole sweeps of maxi - H + 2 windows (start steps 0, 1, ...), each counted as maxi + 1 against its budget, rounded up to full rounds over the past tasks. One rule for both cards, independent of the generator's batch size and the tasks' lengths"
  - "the generated replay is fixed per task: the pool is generated once at the task's start by the generator and learner as they ended the previous task (as t-DGR), then mixed into every batch at exactly replay_ratio (t-DGR draws uniformly from the concatenated dataset: the same share in expectation)"
  - "the task one-hot enters the U-Net through a condition MLP next to the diffusion-step embedding; t-DGR concatenates it to the window as extra channels"
  - "t-dgr: the trajectory time is embedded like the diffusion step and concatenated into every block's embedding; t-DGR adds its own embedding after each block's second convolution. Start steps come from the windows the generator saw (1 + the latest, t-DGR's maxi)"
  - "no linear attention in the U-Net (t-DGR's TemporalUnet has it; corl-bench reuses the diffuser learner's U-Net), no gradient accumulation (t-DGR: 2) and no mixed precision"
  - "with the diffuser learner the generator produces windows of the learner's horizon (8) plus one channel with the window's normalized return-to-go (the return-conditioned planner needs it), and the previous learner labels every consecutive pair of the window with its inverse dynamics (its inverse dynamics trains on all H - 1 pairs of the real windows); t-DGR's BC learner (variant -bc) needs neither"
  - "states are Gaussian-normalized per task and x0 is clipped to the per-dimension range of the windows the generator trained on (the union over tasks); t-DGR uses raw Meta-World states and clips x0 to [-1, 1]"
  - "under padding (D4RL's different state widths) the generator diffuses only each task's own state dims (not noised, not in the loss, 0 when sampled), as the shared learner does; t-DGR's Meta-World tasks share one space"
  - "the -bc variants (dgr-bc, t-dgr-bc) use the shared BC learner (CW's 256x4 with LayerNorm, one output head per task and no task id in the input, lr 1e-3, batch 128), not t-DGR's 512x4 ReLU MLP over the state and the task one-hot (input 49 = 39 state dims + 10, one 4-wide output; lr 1e-4, batch 32), so that the strategy is the only difference between baselines"
  - "smoke and quick presets: a narrow U-Net (two levels at smoke), K = 20 / 100 with stochastic DDIM (stride 10, eta 1) instead of 1000 ancestral steps, an EMA that starts earlier and, at quick, averages fewer updates (smoke: from update 10; quick: from update 500, every update, decay 0.99, a window of ~100 updates; t-DGR: 0.995 every 10 updates from update 2000) and warmup_ratio 1 (CPU budget)"
  - "cw20: the task one-hot has one entry per position (20 wide, sequences.py), so the second pass replays the previous positions with their own one-hots and the generator warms up only at position 0; t-DGR's one-hot is 10 wide, so the repeated tasks share it, its second pass replays all 10 tasks, and it warms the generator up again on hammer (train_DGR.py: num_of_env_so_far, warmup_steps). corl-bench's sequences identify a task by its position, which every method's task id and result matrix share"
search_space:                   # Optuna ranges (fairness issue): around the published ratios
  strategy.replay_ratio: {type: float, low: 0.5, high: 0.95}            # Shin et al. 0.5, DGR 0.85, t-DGR 0.9
  strategy.generator.lr: {type: float, low: 3.0e-5, high: 3.0e-4, log: true}   # around t-DGR's 1e-4
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
