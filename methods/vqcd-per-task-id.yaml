# vqcd-per-task-id: VQ-CD with one inverse dynamics model per task instead of the paper's
# shared one, to measure how much forgetting the shared model causes (the paper never does).
name: vqcd-per-task-id
description: VQ-CD with a per-task inverse dynamics model (ablation of the paper's shared one)
include: vqcd.yaml
strategy:
  inverse_dynamics: per_task    # corl-bench ablation: each task keeps its own inverse dynamics copy
