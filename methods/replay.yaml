# replay: rehearsal of stored samples of past tasks from a memory of declared capacity, mixed
# into every batch at replay_ratio. It is not Continual World's "perfect memory" upper bound
# (CW: a reservoir of 2e7 transitions, as many as CW20's 20 x 1M steps, batches of 512
# drawn uniformly over all of them; examples/paper_cl_experiments.sh): see deviations.
name: replay
description: Experience replay of past tasks' samples from a memory of declared capacity
include: _diffuser_learner.yaml   # the shared diffuser learner: the strategy is the only difference
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: diffuser             # corl-bench: the same learner as vqcd (variant -bc: the MLP)
  strategy: replay
alignment:
  obs_width: null
  normalize: true
strategy:
  capacity: 10000               # corl-bench: rows kept over all tasks (reservoir); null = unbounded (still samples_per_task rows per task)
  samples_per_task: 2000        # corl-bench: rows offered to the memory at the end of each task
  replay_ratio: 0.5             # DGR: importance_of_new_task 0.5 (half of each batch is replayed)
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:
  bc:
    description: Experience replay (MLP behavior-cloning learner)
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: Experience replay (QSA alignment, as vqcd)
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:
  strategy.replay_ratio: {type: float, low: 0.1, high: 0.9}
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
deviations:
  - "a bounded rehearsal baseline, not CW's perfect memory: each finished task offers samples_per_task (2,000) of its rows to a 10,000-row reservoir and half of each batch is replayed (DGR's share), where CW's upper bound keeps every transition (reservoir of 2e7) and draws each batch of 512 uniformly from all tasks seen"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  replay-bc@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.38168304394303226
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/replay-bc-d4rl-m-quick-s0.journal
    study: replay-bc-d4rl-m-quick-s0
    trial: 9
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.00012941574319470713
      strategy.replay_ratio: 0.666458095425259
    workers: 1
