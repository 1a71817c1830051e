# t-dgr: t-DGR (Yue et al., "t-DGR: A Trajectory-Based Deep Generative Replay Method for Continual
# Learning in Decision Making"; github WilliamYue37/t-DGR, methods/t-dgr/train_DGR.py): DGR whose
# generator is also conditioned on the trajectory time, so that the replay covers every part of
# past tasks' trajectories. Everything else, variants and deviations: dgr.yaml.
name: t-dgr
description: "t-DGR - DGR with a generator conditioned on task and trajectory time"
include: dgr.yaml
strategy:
  trajectory_time: true         # t-DGR: windows generated for each start step 0, 1, ... of past tasks' trajectories
  replay_ratio: 0.9             # t-DGR: --ratio 0.9 (0.9 of the learner's data generated)
variants:                       # dgr's -bc and -vq, with their own descriptions
  bc: {description: "t-DGR (MLP behavior-cloning learner, as in the t-DGR paper)"}
  vq: {description: "t-DGR (QSA alignment, as vqcd)"}
