# ewc: Elastic weight consolidation: a quadratic penalty weighted by the Fisher information of past tasks.
# Continual World's formulation (awarelab/continual_world, methods/regularization.py, methods/ewc.py):
# penalty = coefficient * sum w (theta - theta_old)^2 over the shared (non-head) parameters,
# w the per-example Fisher of the learner's output distribution, label-free, summed over tasks.
name: ewc
description: "Elastic weight consolidation: a quadratic penalty weighted by the Fisher information of past tasks"
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP)
  strategy: regularization      # one mechanism, three importance estimators
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # as vqcd: a per-task GaussianNormalizer
strategy:
  estimator: ewc                # CW: methods/ewc.py
  coefficient: 1.0e+4           # CW paper runs: --cl_method=ewc --cl_reg_coef=10000.0 (examples/paper_cl_experiments.sh), for the per-example Fisher this card computes
  fisher: sampled               # corl-bench: one y ~ model draw per example (see deviations); the -bc variant takes CW's exact sum
  fisher_std: 1.0               # corl-bench: the diffuser's two MSE losses are unit-variance Gaussian log-likelihoods (epsilon, action)
  fisher_clip: 1.0e-5           # CW: tf.clip_by_value(fisher, 1e-5, inf) per example, after the sum over output dims
  mode: sum                     # CW: importances summed over tasks (corl-bench's option, not CW's: online, decayed by gamma)
  gamma: 1.0                    # online-EWC decay (mode: online)
  fisher_batches: 10            # CW: _update_reg_weights(batches_num=10, ...)
  fisher_batch_size: 256        # CW: _update_reg_weights(..., batch_size=256)
  per_example_chunk: 16         # corl-bench: examples per vectorized per-example gradient pass (memory, not a method value)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:                       # named variants: <name>-bc (MLP learner), <name>-vq (QSA alignment)
  bc:
    description: "Elastic weight consolidation: a quadratic penalty weighted by the Fisher information of past tasks (MLP behavior-cloning learner)"
    parts: [_bc_learner.yaml]
    set: {method.learner: bc, strategy.fisher: exact, strategy.fisher_std: 0.089}   # CW: the exact per-output sum; std = CW's target_output_std 0.089 (see deviations)
  vq:
    description: "Elastic weight consolidation: a quadratic penalty weighted by the Fisher information of past tasks (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:                   # Optuna ranges (fairness issue): two decades either side of CW's 1e4, in the units of this Fisher
  strategy.coefficient: {type: float, low: 100.0, high: 1.0e+6, log: true}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
# tuned: the study below ran with this Fisher; the values of 2026-12-13 (coefficient 19.2,
# lr 1.2e-4) weighted the old batch-mean squared loss gradient, roughly batch-size x 1 / 0.089^2
# smaller, and were dropped (the older studies: results/tuning/superseded/, see results/README.md)
deviations:
  - "the learner's output distribution: the BC learner (-bc) is deterministic (MSE), so its action is read as the mean of a Gaussian of fixed std 0.089 (CW's target_output_std, from which CW sets its entropy target; CW's Fisher reads each example's learned pre-squash std, plus 1e-6, so 0.089 stands in for a std CW learns): Fisher = sum over action dims of (d mu / d theta)^2 / 0.089^2 per example, CW's (grad mu^2 + 2 grad sigma^2) / sigma^2 without the std term (no learned std); with that std the coefficient is in CW's units"
  - "the diffuser learner's outputs are its U-Net's epsilon for the window noised at one random diffusion step (the inpainted first state left out) and its inverse dynamics' action, both unit-variance Gaussians (its losses); their Fisher is estimated from one sample y ~ model per example, (d log p(y | x) / d theta)^2, an unbiased estimate of the same sum CW computes exactly, because the exact per-output Jacobian of H x obs_dim + act_dim outputs is that many backward passes per example"
  - "no critic: the learners have no Q-function, so CW's regularize_critic (false in its paper runs) has nothing to act on"
  - "the diffuser learner's optimizer is rebuilt at each task (its optimizer_reset); CW zeroes Adam's moments and keeps its step count, as the -bc variant does"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  ewc-bc@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.2104607777058742
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/ewc-bc-d4rl-m-quick-s0.journal
    study: ewc-bc-d4rl-m-quick-s0
    trial: 1
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00023023220424638716
      strategy.coefficient: 781433.8178122926
    workers: 1
