# replay: rehearsal of stored samples of past tasks (Continual World's "perfect memory"
# reference when the capacity is unbounded, capacity: null).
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
  capacity: 10000               # corl-bench: rows kept over all tasks (reservoir); null = perfect memory (unbounded)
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
