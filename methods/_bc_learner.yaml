# Shared BC learner defaults, included by the cards that use the MLP learner (`include:`).
# Source for every value: Continual World's actor and training defaults
# (awarelab/continual_world, continualworld/sac/models.py and the run script's AlgoConfig).
learner:
  hidden: [256, 256, 256, 256]  # CW: hidden_sizes (256, 256, 256, 256)
  activation: leaky_relu        # CW: activation "lrelu"
  layer_norm: true              # CW: use_layer_norm=True (Dense -> LayerNorm -> tanh first layer)
  conditioning: onehot          # CW: one-hot task id appended to the observation
  lr: 1.0e-3                    # CW: lr 1e-3 (Adam)
  batch_size: 128               # CW: batch_size 128
  grad_clip: null               # CW: clipnorm None
