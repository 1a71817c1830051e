# packnet: PackNet (Mallya & Lazebnik 2018) on Continual World's schedule (awarelab/continual_world,
# methods/packnet.py): after each task but the last, prune left / (left + 1) of the free weights by
# magnitude (left = tasks still to come), retrain the kept ones, freeze them; act on task j with the
# weights of tasks <= j. Per-task heads are never pruned or frozen (CW: "do not touch them").
name: packnet
description: "PackNet: iterative magnitude pruning, retraining and freezing per task"
include: _diffuser_learner.yaml
method:
  alignment: pad
  learner: diffuser
  strategy: packnet
alignment:
  obs_width: null
  normalize: true
strategy:
  prune_fraction: null          # CW: null = left / (left + 1) of the free weights
  retrain_steps: null           # explicit retraining steps (overrides retrain_ratio)
  retrain_ratio: 0.1            # CW paper runs: --packnet_retrain_steps=100000 beside 1e6 steps per task (examples/paper_cl_experiments.sh)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True (and reset before and after each retraining)
overrides: {}
variants:
  bc:
    description: "PackNet (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc, learner.grad_clip: 2.0e-5}   # CW paper runs: --cl_method=packnet ... --clipnorm=2e-05
  vq:
    description: "PackNet (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:
  strategy.retrain_ratio: {type: float, low: 0.0, high: 0.3}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
deviations:
  - "gradient clipping at norm 2e-5 (CW's PackNet runs) only with the MLP learner (-bc), whose Adam has Keras' epsilon 1e-7 as CW's; the diffuser learner keeps CoD's none (the value was chosen for CW's SAC, not for a diffusion loss)"
  - "the diffuser learner: the EMA U-Net mirrors the online U-Net's ownership (restored after every update); its optimizer is rebuilt at each task (its optimizer_reset), where CW zeroes Adam's moments and keeps its step count, as the -bc variant does"
  - "no critic: the learners have no Q-function, so CW's regularize_critic (false in its PackNet runs) has nothing to act on"
  - "a task not yet trained is acted on with the positions of the tasks before it only (CW, packnet.py: every weight whose owner is at most j, which during task t's training includes t's free positions being trained); this changes only the evaluations of unseen tasks during training (run.eval_unseen), which no metric reads"
  - "a pruning step zeroes exactly int(fraction x free) of a tensor's free weights, the smallest by magnitude (CW keeps only |w| above the value at that rank, so it prunes one more weight, and every tie with it)"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  packnet-bc@d4rl-m:
    complete_trials: 9
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.5043259565519603
    param_budget: null
    preset: quick
    pruned_trials: 1
    storage: results/tuning/packnet-bc-d4rl-m-quick-s0.journal
    study: packnet-bc-d4rl-m-quick-s0
    trial: 1
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.0003506575410186655
      strategy.retrain_ratio: 0.18082901282149316
    workers: 1
