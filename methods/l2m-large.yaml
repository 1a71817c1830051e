# l2m-large: L2M with its width scaled so its parameter count matches vqcd's at each preset
# (VQ-CD's paper compares L2M 7.8M and L2M-large 195.9M against its own 89.1M).
# Counts on cw10 before training (vqcd adds per-task copies and, where used, QSA as tasks
# are learned): smoke vqcd 242,283 / l2m-large 241,830; quick 3,838,251 / 3,840,024;
# paper 59,844,651 / 59,867,344 (l2m at its defaults: 53,664 / 794,432 / 56,726,080).
name: l2m-large
description: L2M with its width matched to vqcd's parameter count at the same preset
include: l2m.yaml
learner:
  hidden: 792                   # corl-bench: matches vqcd's 59.8M at the paper preset (L2M: 768)
presets:
  smoke: {learner.layers: 1, learner.heads: 2, learner.hidden: 98, strategy.pool_size: 4, strategy.rank: 2}
  quick: {learner.layers: 2, learner.heads: 4, learner.hidden: 340, strategy.pool_size: 10, learner.batch_size: 64}
