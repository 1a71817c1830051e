# mas: Memory aware synapses: importance from the gradient of the output's squared norm.
# Continual World's formulation (awarelab/continual_world, methods/regularization.py, methods/mas.py):
# penalty = coefficient * sum w (theta - theta_old)^2 over the shared (non-head) parameters,
# w = mean over examples of |d ||f(x)||^2 / d theta| (label-free), summed over tasks.
name: mas
description: "Memory aware synapses: importance from the gradient of the output's squared norm"
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP)
  strategy: regularization      # one mechanism, three importance estimators
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # as vqcd: a per-task GaussianNormalizer
strategy:
  estimator: mas                # CW: methods/mas.py
  coefficient: 1.0e+4           # CW paper runs: --cl_method=mas --cl_reg_coef=10000.0 (examples/paper_cl_experiments.sh), for this per-example importance
  mode: sum                     # CW: importances summed over tasks (corl-bench's option, not CW's: online, decayed by gamma)
  gamma: 1.0                    # online decay (mode: online)
  fisher_batches: 10            # CW: _update_reg_weights(batches_num=10, ...)
  fisher_batch_size: 256        # CW: _update_reg_weights(..., batch_size=256)
  per_example_chunk: 16         # corl-bench: examples per vectorized per-example gradient pass (memory, not a method value)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:                       # named variants: <name>-bc (MLP learner), <name>-vq (QSA alignment)
  bc:
    description: "Memory aware synapses: importance from the gradient of the output's squared norm (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: "Memory aware synapses: importance from the gradient of the output's squared norm (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:                   # Optuna ranges (fairness issue): two decades either side of CW's 1e4, in the units of this importance
  strategy.coefficient: {type: float, low: 100.0, high: 1.0e+6, log: true}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
deviations:
  - "the network's output f(x): the BC learner's squashed action (CW: ||mu||^2 + ||log_std||^2 of its Gaussian policy; the BC learner has no std); the diffuser learner's U-Net epsilon for the window noised at one random diffusion step (the inpainted first state left out) and its inverse dynamics' action, concatenated"
  - "no critic: the learners have no Q-function, so CW's regularize_critic (false in its paper runs) has nothing to act on"
  - "the diffuser learner's optimizer is rebuilt at each task (its optimizer_reset); CW zeroes Adam's moments and keeps its step count, as the -bc variant does"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  mas-bc@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.24778511472873932
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/mas-bc-d4rl-m-quick-s0.journal
    study: mas-bc-d4rl-m-quick-s0
    trial: 7
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00012221634728708963
      strategy.coefficient: 192.373050965465
    workers: 1
