# separate: a fresh BC policy per task; the forward-transfer reference ("why not one model per task?").
name: separate
description: One independent behavior-cloning policy per task (non-continual reference, not ranked)
include: _bc_learner.yaml
method:
  alignment: pad                # corl-bench default: zero-pad to the widest space (identity on CW)
  learner: bc                   # corl-bench: the cheap MLP learner of the core harness
  strategy: separate            # CW: single-task reference used for forward transfer
learner:
  conditioning: none            # corl-bench: each model serves one task, so no task input is needed
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
strategy: {}
overrides: {}
search_space: {}                # a reference: run with the learner's defaults, never tuned
