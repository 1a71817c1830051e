# ewc: Elastic weight consolidation: a quadratic penalty weighted by the empirical Fisher of past tasks.
# Continual World's formulation (awarelab/continual_world, methods/regularization.py):
# penalty = coefficient * sum w (theta - theta_old)^2, importances accumulated across tasks.
name: ewc
description: "Elastic weight consolidation: a quadratic penalty weighted by the empirical Fisher of past tasks"
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP)
  strategy: regularization      # one mechanism, three importance estimators
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # as vqcd: a per-task GaussianNormalizer
strategy:
  estimator: ewc               # CW: ewc importances
  coefficient: 1.0e+4            # CW paper: EWC coefficient 1e4
  mode: sum                     # CW: importances summed over tasks (online: decayed by gamma)
  gamma: 1.0                    # online-EWC decay (mode: online)
  fisher_batches: 10            # L2M's EWC baseline: Fisher from 10 batches
  fisher_batch_size: 32         # corl-bench: the diffuser's batch size
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:                       # named variants: <name>-bc (MLP learner), <name>-vq (QSA alignment)
  bc:
    description: "Elastic weight consolidation: a quadratic penalty weighted by the empirical Fisher of past tasks (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc, strategy.fisher_batch_size: 128}
  vq:
    description: "Elastic weight consolidation: a quadratic penalty weighted by the empirical Fisher of past tasks (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:                   # Optuna ranges (fairness issue): around CW's coefficient
  strategy.coefficient: {type: float, low: 10.0, high: 1.0e+5, log: true}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  ewc-bc@d4rl-m:
    corl_bench: 0.1.0
    date: '2026-12-13'
    objective: 0.10066146475059312
    param_budget: null
    preset: quick
    storage: results/tuning/ewc-bc-d4rl-m-quick-s0.journal
    study: ewc-bc-d4rl-m-quick-s0
    trial: 7
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00012221634728708963
      strategy.coefficient: 19.237305096546496
    workers: 1
