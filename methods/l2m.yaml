# l2m: L2M (Schmied et al., "Learning to Modulate pre-trained Models in RL", NeurIPS 2023;
# github ml-jku/L2M): a Decision Transformer backbone, frozen during the continual phase,
# modulated by a pool of LoRA adapters picked per sample by key matching (task-agnostic).
name: l2m
description: L2M - frozen Decision Transformer + a pool of LoRA modulators chosen by key matching
method:
  alignment: pad                # L2M: states zero-padded to a fixed width, actions padded + masked
  learner: dt                   # L2M: multi-domain Decision Transformer (GPT-2 style)
  strategy: modulation_pool     # L2M: modulation pool (LoRA + learned keys)
alignment:
  obs_width: null               # L2M pads to 204 (DMControl + Meta-World keys); null = the sequence's widest observation
  normalize: false              # L2M: raw states
learner:
  layers: 6                     # L2M: 6 layers ...
  heads: 12                     # ... 12 heads ...
  hidden: 768                   # ... hidden 768 ("40M" backbone)
  context: 5                    # L2M: context of 5 timesteps
  max_episode_length: 1000      # L2M: timestep embedding up to 1000
  dropout: 0.1                  # L2M / GPT-2 default
  activation: gelu              # L2M: cdt_pretrain_disc.yaml / cdt_mpdt_disc.yaml set huggingface.activation_function gelu (exact GELU; GPT-2's default gelu_new, the tanh form, is "gelu_new")
  bins: 64                      # L2M: 64 action bins over [-1, 1]
  decode: lower                 # L2M: a token decodes to its bin's lower edge ("center" available)
  action_selection: argmax      # L2M: argmax per token (get_action_from_logits); "sample" = its stochastic_policy; "mean" = corl-bench, the expected bin centre (docs/methods/l2m.md, "Choosing the action token")
  return_scale: 1000.0          # corl-bench: returns-to-go divided by this (L2M scales per domain)
  target_return: 2000.0         # corl-bench: Meta-World 200-step returns stay below ~1600 in our expert data
  discount: 1.0                 # Decision Transformer: undiscounted returns-to-go
  lr: 1.0e-4                    # L2M: AdamW lr 1e-4, constant in the continual phase (cdt_mpdt_disc.yaml: warmup_steps 0, no lr_sched_kwargs) ...
  weight_decay: 1.0e-2          # ... weight decay 1e-2
  grad_clip: 0.25               # L2M: grad-norm clip 0.25
  batch_size: 256               # L2M: batch 256
strategy:
  pool_size: 30                 # L2M: pool of 30 modulators
  rank: 8                       # L2M: LoRA rank 8 on Q, V and the MLP up-projection
  alpha: null                   # L2M: alpha = 2 * rank
  pull_coefficient: 0.5         # L2M: key pull loss coefficient 0.5
  count_penalty: true           # L2M: inverse-usage penalty on matching for tasks after the first
  backbone: first-task          # corl-bench deviation: train the backbone on task 1, then freeze (L2M pre-trains on MT40/DMC)
  backbone_path: null           # a pre-trained backbone file; null = the cached one of `corl-bench pretrain`
  pretrain_source: null         # for backbone: pretrained; null = mt40 on CW (MT50 minus CW10, as L2M), d4rl-disjoint-levels on D4RL-style MuJoCo (d4rl-m: random + expert; see below)
  pretrain_lr: 1.0e-4           # L2M: DecisionTransformerSb3 learning_rate 1e-4 (cdt_pretrain_disc.yaml sets none)
  pretrain_weight_decay: 1.0e-2 # L2M: AdamW (optimizer_kind adamw), weight_decay 1e-2 on the minGPT decay groups
  pretrain_warmup_steps: 4000   # L2M: cdt_pretrain_disc.yaml warmup_steps 4000 (linear, LambdaLR)
  pretrain_lr_min: 1.0e-6       # L2M: lr_sched_kwargs/cosine.yaml, CosineAnnealingLR(T_max = total steps, eta_min 1e-6)
  key_init: uniform             # L2M: keys U(-1, 1)
  ff_source: output             # L2M's code: the MLP modulation reads the up-projection's output
overrides:
  # L2M conditions each environment on a predefined target near its data's maximum
  # (src/envs/target_returns.py: "max return in respective dataset"; target_return_type:
  # predefined). Here: the highest episode return of the quick medium data of each env
  # (200k transitions; `corl-bench data build --seq d4rl-m --preset quick`, then
  # OfflineDataset.episode_returns().max()), not D4RL's expert references (3234 / 4592 / 12135:
  # HalfCheetah's is 3.4x and Walker2d's 1.6x the best medium episode). Without a task id each
  # modulator brings its own.
  d4rl-m: {learner.target_return: {hopper: 3455.5, walker2d: 2801.0, halfcheetah: 3552.6}}
  d4rl-mr: {learner.target_return: {hopper: 3455.5, walker2d: 2801.0, halfcheetah: 3552.6}}  # rolled out by the snapshots up to the medium one: approximated by the medium data's maximum (not built here)
  # medium-expert holds the medium and expert data: the larger maximum, from the quick expert
  # data built for pre-training (hopper 3559.0, walker2d 3327.4, halfcheetah 6262.2; the same
  # OfflineDataset.episode_returns().max()); full-replay's best policies are the last
  # snapshots, the expert's neighbours: the same values (an approximation; neither is built here)
  d4rl-me: &expert_max {learner.target_return: {hopper: 3559.0, walker2d: 3327.4, halfcheetah: 6262.2}}
  d4rl-fr: *expert_max
presets:
  smoke: {learner.layers: 1, learner.heads: 2, learner.hidden: 32, strategy.pool_size: 4, strategy.rank: 2,
          strategy.pretrain_warmup_steps: 0}
  quick: {learner.layers: 2, learner.heads: 4, learner.hidden: 128, strategy.pool_size: 10,
          learner.batch_size: 64,   # CPU budget: on d4rl-m a step is 9 tokens, 5 steps of context
          learner.lr: 6.0e-4,       # 2000 updates per task: L2M's 1e-4 assumes 1M pre-training steps (see deviations)
          strategy.pretrain_lr: 6.0e-4,         # run.pretrain_steps is 5000 at quick: the rate at which a from-scratch DT learns in 2000 (see deviations)
          strategy.pretrain_warmup_steps: 20}   # L2M's warm-up is 0.4% of its 1M steps (4000); the same share of quick's 5000
# Why the DT scores low at quick from scratch: it has not fitted its task's actions yet. On
# HalfCheetah, seed 0 (`python benchmarks/scripts/action_fit.py --task halfcheetah`: mean absolute
# action error on 1024 fixed samples, teacher-forced), the quick DT is at 0.517 / 0.443 / 0.365
# after 500 / 1000 / 2000 updates, the BC learner at 0.200 / 0.173 / 0.156 (0.285 after 100).
# Neither a higher rate nor no dropout closes that (`--learners dt --points 250,500 --set
# learner.lr=1.5e-3`: 0.475 at 500; `--set learner.dropout=0.0`: 0.479), nor L2M's grad-norm
# clip at 0.25, which clips nearly every update here (pre-clip norms 0.3-0.6 over the first 300,
# read by a throwaway hook before the strategy's clip)
# but barely matters under Adam: `--points 500,1000,2000 --set alignment.normalize=first_task
# --set learner.grad_clip=0` gives 0.529 / 0.433 / 0.352 against the card's 0.526 / 0.445 /
# 0.340 (2026-12-18, the tanh GELU the DT had then). So quick keeps L2M's dropout, clip and this
# rate, and the DT's route to its tasks is the pre-trained backbone L2M assumes.
# Alone, acting with the expected bin centre (learner.action_selection: mean), it learns
# HalfCheetah between 5,000 and 10,000 updates (0.243 at 10,000, 1.04x BC; seed 0, the exact
# GELU), and argmax costs it all of that: the same weights score 0.009 (with the tanh GELU
# of revision 1: 0.196 and 0.251); docs/methods/l2m.md, "Choosing the action token".
deviations:
  - "backbone first-task: without pre-training data the backbone is trained on the first task and then frozen; L2M pre-trains it for 1M steps on tasks outside the sequence"
  - "--task-agnostic with per-task target returns (d4rl-*): the method gets no task id, so each sample is conditioned on the target of its matched modulator (the target of the task that selected that modulator most; a modulator no task trained falls back to the highest target); L2M's evaluation knows the environment and sets its target from it even when it picks modulators by key matching"
  - "D4RL-style targets: L2M has no predefined targets for these datasets; the card applies its rule for the datasets it has (the maximum return in each environment's data) to the data built here"
  - "D4RL-style pre-training (d4rl-disjoint-levels): the sequence's own environments at quality levels whose behaviour policies the sequence's data does not use (for d4rl-m: random and expert), because no other MuJoCo environment with the same action width has shipped behaviour policies; L2M pre-trains on other tasks altogether (MT40, DMC). Such a backbone has seen expert behaviour of the very environments it is evaluated on, which no other method of a d4rl-m run sees: compare a pretrained l2m with the others with that in mind"
  - "quick preset: pre-training peak rate 6e-4 and 20 warm-up steps over run.pretrain_steps 5000 (L2M: 1e-4, 4000 warm-up steps over 1M); the warm-up keeps L2M's share of the run (0.4%), the rate is quick's continual-phase rate"
  - "quick preset: 2 layers x 128, pool 10, batch 64 (L2M: 6 x 768, pool 30, batch 256) to fit the CPU budget"
  - "quick preset: lr 6e-4 (L2M: 1e-4, a rate for a backbone pre-trained for 1M steps and modulators trained for 100k updates per task): quick gives the first-task backbone 2000 updates, in which it must learn from scratch; `python benchmarks/scripts/method_single_task.py --method l2m --seq d4rl-m --steps 3000 --every 1000 --set learner.lr=6e-4` (and `--set learner.lr=1e-4`) measures the two rates on Hopper-v5 medium"
  - "the feed-forward modulation follows L2M's code (from the up-projection's output), not textbook LoRA"
search_space:
  learner.lr: {type: float, low: 3.0e-5, high: 3.0e-4, log: true}      # around L2M's 1e-4
  strategy.rank: {type: categorical, choices: [4, 8, 16]}              # L2M: 8
