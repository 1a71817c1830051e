# Shared BC learner defaults, included by the cards that use the MLP learner (`include:`).
# Source for every value: Continual World's actor and training defaults
# (awarelab/continual_world, continualworld/sac/models.py, input_args.py cl_parse_args and
# continualworld/utils/utils.py).
learner:
  hidden: [256, 256, 256, 256]  # CW: hidden_sizes (256, 256, 256, 256)
  activation: leaky_relu        # CW: activation "lrelu" (tf.nn.leaky_relu) ...
  negative_slope: 0.01          # ... whose slope is 0.2; corl-bench: torch's default 0.01 (see docs/methods/variants.md#where-the-mlp-learner-departs-from-cws-actor)
  layer_norm: true              # CW: use_layer_norm=True (Dense -> LayerNorm -> tanh first layer)
  conditioning: heads           # CW: multihead_archs=True, hide_task_id=True: one output head per task, no task id in the input
  lr: 1.0e-3                    # CW: lr 1e-3 (Adam)
  adam_eps: 1.0e-7              # CW: tf.keras.optimizers.Adam's default epsilon (torch's is 1e-8)
  optimizer_reset: moments      # CW: utils.reset_optimizer zeroes every Adam variable but the step count
  batch_size: 128               # CW: batch_size 128
  grad_clip: null               # CW: clipnorm None (its PackNet runs: 2e-5, set in packnet.yaml)
