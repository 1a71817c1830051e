# finetune: one BC policy trained on each task in turn; the lower bound of forgetting.
name: finetune
description: Sequential fine-tuning of one behavior-cloning policy (no protection against forgetting)
include: _bc_learner.yaml
method:
  alignment: pad                # corl-bench default: zero-pad to the widest space (identity on CW)
  learner: bc                   # corl-bench: the cheap MLP learner of the core harness
  strategy: finetune            # CW "Fine-tuning" baseline
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
strategy:
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}                   # per-sequence values, e.g. {cw10: {learner.lr: 3.0e-4}}
variants:                       # -vq: QSA alignment (methods/_qsa_alignment.yaml), for comparisons with vqcd and the -vq baselines
  vq:
    description: "Sequential fine-tuning (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:                   # Optuna ranges (fairness issue); literature-based
  learner.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}   # around CW's 1e-3
  learner.batch_size: {type: categorical, choices: [64, 128, 256]}  # CW 128, L2M 256
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  finetune@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.10430004112186443
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/finetune-d4rl-m-quick-s0.journal
    study: finetune-d4rl-m-quick-s0
    trial: 9
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.batch_size: 128
      learner.lr: 0.0008019358005221843
    workers: 1
