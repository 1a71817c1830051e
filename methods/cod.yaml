# cod: Continual Diffuser (Hu et al., "Continual Diffuser (CoD): Mastering Continual Offline
# Reinforcement Learning with Experience Rehearsal", arXiv 2409.02512; github
# JF-Hu/Continual_Diffuser): a diffuser trained on each task in turn with experience rehearsal
# (trainer/task_cond_diffuser_trainer.py get_batch_data, FullFineTune branch;
# datasets/sequence_dataset.py get_rehearsal_buffer_from_specific_task; settings from
# config/hyperparameter.py continual_diffuser). VQ-CD (arXiv 2410.15698) is built from this code
# and reports CoD on Ant-dir. The rehearsal is CoD's FullFineTune mode (the only branch of
# get_batch_data that rehearses; the config's default finetune_para_type, InMidOutConv1d, is the
# CoD-LoRA variant). It adds no regularizer: regular_loss (regularization_coef 0.01) serves the
# LoRA modes and train() never calls it. The learner is the diffuser all diffuser-based methods
# share, so the rehearsal is the only difference from vqcd's learner; its departures from CoD's
# own network and settings are under `deviations`.
name: cod
description: "CoD - Continual Diffuser: the diffuser trained task by task, every 14th batch rehearsed from a 1% share of a past task's data"
include: _diffuser_learner.yaml
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # the shared diffuser learner (methods/_diffuser_learner.yaml)
  strategy: rehearsal
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # CoD: normalizer='GaussianNormalizer', per task (here the states only: CoD also normalizes its actions, see deviations)
strategy:
  keep_share: 0.01              # CoD: rehearsal_sample_bound = 0.01 (the share of each task's windows kept) ...
  min_batches: 2                # ... and at least 2 * dm_batch_size windows (max(int(len * 0.01), batch_size * 2))
  every: 14                     # CoD: rehearsal_frequency = 14 (every 14th batch, counted over the run as CoD's self.step, is a rehearsal batch from the second task on)
  partial: true                 # CoD: partial_rehearsal = True (the batch is one past task's, drawn uniformly); false: a full batch from each past task
  reset_optimizer: false        # CoD FullFineTune: one Adam (base_model_optimizer) for the whole run
overrides: {}
search_space:
  strategy.every: {type: int, low: 2, high: 28}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
deviations:
  - "the shared diffuser learner (VQ-CD's: return-conditioned diffusion over state windows with an inverse-dynamics head, horizon 8) instead of CoD's code default for FullFineTune (TaskBasedTemporalUnet: a diffusion over state-action windows of 48 steps conditioned on the task identity with classifier-free guidance, acting with the first action): the strategy is then the only difference between cod, vqcd and the other diffuser-based methods, which is what the comparison is for"
  - "the preset's update budget (CoD: n_epochs 50 x steps_per_epoch 10,000 = 500k batches per task, two per optimizer step); at quick and smoke one batch per optimizer step instead of CoD's 2 (the shared learner's presets; the paper preset accumulates 2 as CoD)"
  - "the return condition is the return-to-go discounted at 0.99 (VQ-CD), min-max normalized per task; CoD's buffer sums the rewards undiscounted (datasets/buffer.py: rewards.sum(); returns_scale 400 is unused) before the same per-task min-max"
  - "at quick and smoke the shared learner predicts x0 (Diffuser's locomotion config; CoD predicts epsilon, kept at the paper preset): epsilon prediction does not learn at quick budgets (results/learning-budget-d4rl-m.md)"
  - "padded state dims (D4RL's different widths) are not diffused: not noised, not in the loss, 0 when sampled (CoD's own benchmarks share one state space)"
  - "termination penalty -100 on the D4RL sequences (the shared learner's, Decision Diffuser's locomotion value; 0 on Ant-dir); CoD's continual_diffuser config sets 0 for every dataset it trains"
  - "x0 is clipped to the per-dimension range of each task's windows (the shared learner's clip_denoised auto); CoD's DDIM loop clamps every intermediate sample (its ancestral loop clamps x0) to one range per task, the min and max of the task's normalized actions over all action dims (x_clip_opt with action_ranges)"
  - "the kept windows are a uniform draw, with replacement, of the task's windows through the task handle (CoD takes the last distinct entries of its window index, i.e. the windows of the dataset's last episodes): a few duplicates (n^2 / 2N expected: 10 for 2000 kept of 200k), and no bias toward late episodes; the share counts windows of the learner's horizon, one per transition (CoD: the L - 48 + 1 windows of each episode of length L)"
  - "the EMA (0.995 every 10 optimizer updates from update 2000 at the paper preset) counts optimizer updates, as Decision Diffuser's trainer does; CoD's counts batches (self.step goes up once per batch, trainer/task_cond_diffuser_trainer.py train, with an optimizer step every 2), so CoD's EMA moves every 5 updates from update 1000 and averages over ~1000 updates rather than ~2000. The shared learner counts its schedules in optimizer updates, the harness's steps (run.steps_per_task)"
  - "only the U-Net has an EMA copy: actions come from the online inverse dynamics applied to the EMA U-Net's plan, where CoD evaluates its EMA model (multi_task_eval: model=self.ema_model), which holds its inverse dynamics. The continual strategies the shared learner serves (masks, PackNet, the regularizers) freeze or protect a task's weights on the online network, and an EMA copy of a finished task's inverse dynamics would keep moving unless every strategy froze it too; the committed results were made this way. `learner.ema_inverse_dynamics: true` acts with an EMA copy on the U-Net's schedule, as DD and CoD do: it stays still while the online copy is frozen (SWA's frozen_after_first), follows SWA's shared or per-task split, and is refused under PackNet, whose pruning it would not follow; not measured yet, so the card keeps the online one"
  - "actions are not normalized: the inverse dynamics regresses the raw actions, which every benchmark here bounds to [-1, 1], and its output is clamped to [-1, 1]; CoD normalizes the actions with the task's GaussianNormalizer and unnormalizes the output when acting (evaluation/parallel_evaluation.py). Raw actions are already a bounded target of a normalizer's scale, and the clamp to the action space needs no inverse map"
  - "windows start at every transition and, past an episode's end, repeat its final next-state, which the U-Net diffuses like a real step (protocol/guard.py sample_windows; the inverse dynamics sees only the pairs inside the episode); CoD makes only windows that lie inside an episode (datasets/sequence_dataset.py make_indices). The shared learner keeps a window for every transition (at horizon 8 an episode's last 7 steps would otherwise start none) and pads with an absorbing final state, one the episode can be in"
