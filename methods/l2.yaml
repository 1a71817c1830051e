# l2: L2 regularization toward the previous task's parameters (uniform importance).
# Continual World's formulation (awarelab/continual_world, methods/regularization.py, methods/l2.py):
# penalty = coefficient * sum w (theta - theta_old)^2 over the shared (non-head) parameters, w = 1
# added per finished task.
name: l2
description: "L2 regularization toward the previous task's parameters (uniform importance)"
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP)
  strategy: regularization      # one mechanism, three importance estimators
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # as vqcd: a per-task GaussianNormalizer
strategy:
  estimator: l2                 # CW: methods/l2.py
  coefficient: 1.0e+5           # CW paper runs: --cl_method=l2 --cl_reg_coef=100000.0 (examples/paper_cl_experiments.sh)
  mode: sum                     # CW: importances summed over tasks (corl-bench's option, not CW's: online, decayed by gamma)
  gamma: 1.0                    # online-EWC decay (mode: online)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:                       # named variants: <name>-bc (MLP learner), <name>-vq (QSA alignment)
  bc:
    description: "L2 regularization toward the previous task's parameters (uniform importance) (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: "L2 regularization toward the previous task's parameters (uniform importance) (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:                   # Optuna ranges (fairness issue): around CW's coefficient
  strategy.coefficient: {type: float, low: 100.0, high: 1.0e+6, log: true}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
# tuned: the study below ran with CW's per-task heads (the penalty on the shared core only);
# the study of 2026-12-13 tuned the one-head learner with a task one-hot (its journal:
# results/tuning/superseded/l2-bc-d4rl-m-quick-s0.journal). Both draw the same seeded
# parameters from this space, so the same draw (coefficient 1.5e5, lr 3.4e-4) won both.
deviations:
  - "the diffuser learner's optimizer is rebuilt at each task (its optimizer_reset); CW zeroes Adam's moments and keeps its step count, as the -bc variant does"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  l2-bc@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.22400458582813496
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/l2-bc-d4rl-m-quick-s0.journal
    study: l2-bc-d4rl-m-quick-s0
    trial: 5
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00033798304921413416
      strategy.coefficient: 146858.8598920083
    workers: 1
