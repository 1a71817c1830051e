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
