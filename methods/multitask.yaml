# multitask: one BC policy trained on all tasks jointly; a non-continual reference.
name: multitask
description: One behavior-cloning policy trained on every task's data at once (non-continual reference, not ranked)
include: _bc_learner.yaml
method:
  alignment: pad                # corl-bench default: zero-pad to the widest space (identity on CW)
  learner: bc                   # corl-bench: the cheap MLP learner of the core harness
  strategy: multitask           # CW "Multi-task" reference: same total budget, all data jointly
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
strategy: {}                    # batches are task-balanced; the optimizer carries across phases
overrides: {}
variants:                       # -vq: QSA alignment (methods/_qsa_alignment.yaml), for comparisons with vqcd and the -vq baselines
  vq:
    description: "Multi-task reference (QSA alignment, as vqcd; every task's QSA fitted in the first phase)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space: {}                # a reference: run with the learner's defaults, never tuned
