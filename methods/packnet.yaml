# packnet: PackNet (Mallya & Lazebnik 2018) on Continual World's schedule: after each task,
# prune left / (left + 1) of the free weights by magnitude (left = tasks still to come),
# retrain the kept ones, freeze them; act on task j with the weights of tasks <= j.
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
  retrain_ratio: 0.1            # corl-bench: retrain for 10% of the task's steps (CW's packnet_retrain_steps is a run argument)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:
  bc:
    description: "PackNet (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: "PackNet (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:
  strategy.retrain_ratio: {type: float, low: 0.0, high: 0.3}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
