# cugro: CuGRO (Liu et al., "Continual Offline Reinforcement Learning via Diffusion-based Dual
# Generative Replay", ICML 2024; github NJU-RL/CuGRO: main-gene.py trains the behavior model
# and the state generator, critic.py the critic, diffusion_SDE/model.py holds ScoreNet /
# GenerateNet / MultiHeadCritic / ScoreBase.select_actions). The agent (learner `cugro`,
# corl_bench/methods/learners/cugro.py): a state-conditioned diffusion behavior model and a
# multi-head critic that picks among 32 sampled actions by softmax(100 Q). The strategy: a
# task-conditioned diffusion state generator; generated states of past tasks, labelled by the
# behavior model, are replayed to the behavior model and the state generator, and the critic's
# old heads are distilled on them. Every simplification is under `deviations`.
name: cugro
description: "CuGRO - dual diffusion replay: a state generator and a behavior model replay past tasks; a multi-head critic picks among sampled actions"
method:
  alignment: pad                # corl-bench baseline default: padding alignment
  learner: cugro                # CuGRO's agent: behavior model + multi-head critic
  strategy: cugro
alignment:
  obs_width: null               # pad: null = the sequence's widest observation
  normalize: true               # CuGRO normalizes per task (LimitsNormalizer); corl-bench's per-task GaussianNormalizer
# lr and batch: run.sh trains the behavior model and the state generator with 8 DDP processes
# of --batch_size 4096 each, and main-gene.py multiplies --lr 1e-4 by the world size. Each Adam
# step therefore applies lr 8e-4 to the gradient averaged over 8 x 4096 = 32768 distinct rows
# (clipped after the average). One process reproduces that step exactly with lr 8e-4 and batch
# 32768, which the card follows; (1e-4, 4096) is only its equivalent under the linear-scaling
# rule CuGRO applies, and 8e-4 at 4096 would be neither. The critic (critic.py) runs in one
# process: lr 1e-3 on batches of 4096 (critic_batch_size).
learner:
  horizon: 1                    # corl-bench: one-step windows, which carry each pair's return-to-go (the critic's target)
  discount: 0.99                # CuGRO dataset.py: returns with gamma 0.99, standardized per task (std >= 0.1)
  lr: 8.0e-4                    # CuGRO main-gene.py: lr = --lr 1e-4 x world_size (run.sh: 8 DDP processes), the lr of its one Adam step ...
  batch_size: 32768             # ... on 8 x --batch_size 4096 distinct rows (DistributedSampler shards; DDP averages the gradients before the clip)
  grad_clip: null               # the behavior model's clip is learner.behavior.grad_clip (CuGRO does not clip the critic)
  critic_hidden: 512            # CuGRO MultiHeadCritic: hdim 512 (critic_type None), ...
  critic_layers: 3              # ... three Linear + SiLU layers, one linear head per task
  critic_lr: 1.0e-3             # CuGRO critic.py: Adam lr 1e-3 (one process: not scaled)
  critic_batch_size: 4096       # CuGRO critic.py: DataLoader batch_size 4096 of real rows, and 4096 generated pairs per past task for its replay
  candidates: 32                # CuGRO pallaral_eval_policy: sample_per_state=32
  select: 4                     # CuGRO utils.get_args: select_per_state 4 on cheetah / walker / swimmer (1 on Meta-World)
  alpha: 100.0                  # CuGRO pallaral_eval_policy: env.alpha = 100
  logit_cap: 40.0               # CuGRO _select: logits capped at the select-th largest + 40
  behavior:
    hidden: [512, 256, 128]     # CuGRO ScoreNet: residual blocks 512, 256, 128 (down), 128 (middle), 256, 512 (up)
    embed_dim: 128              # CuGRO: the width the blocks read; its step and condition embeddings are 64 wide (embed_dim 64) and reach 128 through the shared sort_t MLP (64 -> 128 -> 128)
    n_diffusion_steps: 1000     # corl-bench: discrete cosine schedule, K = 1000 (CuGRO: continuous VP-SDE, linear schedule)
    loss: l2                    # CuGRO loss.py: denoising score matching, ||score * std + z||^2 = the epsilon network's squared error ...
    loss_reduction: sum         # ... summed over the action dims, averaged over rows (torch.sum(..., dim=(1,)) then mean)
    sampler: ddim               # corl-bench: DDIM ...
    ddim_stride: 10             # ... 100 steps (CuGRO: DPM-Solver-3, singlestep, --diffusion_steps 100)
    ddim_eta: 0.0               # corl-bench: deterministic DDIM given the initial noise (DPM-Solver is deterministic too)
    ema: false                  # CuGRO: no EMA (cifar_conditional.yaml's ema 0.9999 is never read)
    grad_clip: 1.0              # CuGRO: clip_grad_norm_ 1.0
    clip_denoised: data         # corl-bench: x0 clipped at every DDIM step to the per-dimension range of the actions trained on; CuGRO clips only its final samples, to [-1, 1] of its min-max normalizer, i.e. to the task's action range
strategy:
  replay_ratio: null            # null = CuGRO: batches uniform over the new data and k generated sets of its size, k / (k + 1) generated at task k
  samples_per_task: null        # null = CuGRO: as many generated pairs per past task as the new task has transitions (data_len)
  critic_distill: 1.0           # CuGRO critic.py: --l 1, the weight of each old head's MSE to its old values
  generator_updates_per_step: 1 # corl-bench: the state generator takes one step per learner update (CuGRO: 600 epochs)
  reset_optimizer: true         # CuGRO: every model's Adam is built anew for each task (the generator's too)
  state_generator:
    hidden: [512, 256, 128]     # CuGRO GenerateNet: residual blocks 512, 256, 128 (down), 128 (middle), 256, 512 (up)
    embed_dim: 128              # CuGRO: the width the blocks read (64-wide step and condition embeddings, raised to 128 by the shared sort_t MLP)
    n_diffusion_steps: 1000     # corl-bench: discrete cosine schedule, K = 1000 (CuGRO: continuous VP-SDE, linear schedule)
    loss: l2                    # CuGRO loss.py: denoising score matching, the epsilon network's squared error ...
    loss_reduction: sum         # ... summed over the state dims, averaged over rows
    sampler: ddim               # corl-bench: DDIM ...
    ddim_stride: 10             # ... 100 steps (CuGRO: DPM-Solver-3, singlestep, --diffusion_steps 100)
    ddim_eta: 0.0               # corl-bench: deterministic DDIM given the initial noise (DPM-Solver is deterministic too)
    ema: false                  # CuGRO: no EMA
    lr: 8.0e-4                  # CuGRO main-gene.py: the same DDP step as the behavior model: lr 1e-4 x 8 ...
    batch_size: 32768           # ... on 8 x 4096 rows
    grad_clip: 1.0              # CuGRO: clip_grad_norm_ 1.0
    clip_denoised: data         # corl-bench: x0 clipped at every DDIM step to the per-dimension range of the states trained on; CuGRO's state_sample clips only its final samples, to [-1, 1] of the task's min-max normalizer (the clip is measured in cugro-bc-distill.yaml)
overrides:                      # CuGRO utils.get_args: select_per_state 1 on Meta-World
  cw3: {learner.select: 1}
  cw10: {learner.select: 1}
  cw20: {learner.select: 1}
presets:                        # CPU scaling
  smoke: {learner.behavior.hidden: [32, 16], learner.behavior.embed_dim: 16, learner.behavior.n_diffusion_steps: 20,
          learner.batch_size: 32, learner.critic_batch_size: 32, learner.candidates: 8,
          strategy.state_generator.hidden: [32, 16], strategy.state_generator.embed_dim: 16,
          strategy.state_generator.n_diffusion_steps: 20, strategy.state_generator.batch_size: 32,
          strategy.samples_per_task: 256}
  quick: {learner.behavior.hidden: [256, 128, 64], learner.behavior.n_diffusion_steps: 100,
          learner.behavior.ddim_eta: 1.0, learner.batch_size: 256, learner.critic_batch_size: 256,
          strategy.state_generator.hidden: [256, 128, 64], strategy.state_generator.n_diffusion_steps: 100,
          strategy.state_generator.batch_size: 256, strategy.samples_per_task: 5000}
# Why the quick behavior model samples with stochastic DDIM: its replayed labels were the weak
# link. `python benchmarks/scripts/generator_fidelity.py --method cugro-bc-distill --steps 2000`
# (Hopper-v5 medium, 2000 updates, 2000 real states; one seed): the behavior generator's
# actions for real states had an MSE to the data's actions of 0.234 at lr 1e-4 with
# deterministic DDIM, 0.199 with eta 1, 0.144 with lr 1e-3, 0.119 with both (8e-4, the card's
# lr, was not measured).
variants:                       # -vq: QSA alignment
  vq:
    description: "CuGRO (QSA alignment, as vqcd)"
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
deviations:
  - "the behavior model, the critic and the state generator train together, one update each per learner step, for the preset's steps, instead of in turn for 600 / 600 / 100 epochs (main-gene.py's behavior model, then its state generator, then critic.py's critic); the critic regresses the first critic_batch_size (4096) real rows of the learner's batch, of which there are 32768 / (k + 1) at task k, so from the ninth task on fewer than CuGRO's 4096 (3641 at the ninth, 3277 at the tenth)"
  - "the critic is distilled on the replay pool generated at the task's start (states of the previous state generator labelled by the previous behavior model); CuGRO's critic.py generates its own pairs after the task's behavior model has trained, labelling them with the new behavior model"
  - "a discrete cosine-schedule epsilon diffusion (GaussianDiffusion, K = 1000, t uniform over the steps) with DDIM replaces CuGRO's continuous VP-SDE score model (linear beta 0.1 to 20, t ~ U(1e-5, 1)) with DPM-Solver-3; the MLP denoiser embeds the step with sinusoids instead of Gaussian Fourier features (scale 30) and the condition with its own two-layer MLP, where CuGRO passes the step's and the condition's first embeddings through one shared MLP (sort_t)"
  - "states are Gaussian-normalized per task for both generators and the critic (CuGRO: min-max to [-1, 1] for the generators, raw states and actions for the critic); the DDIM steps clip x0 to the per-dimension range of everything the model trained on, all tasks' rows together (CuGRO's DPM-Solver does not clip inside its steps; its action_sample and state_sample clip the final samples to [-1, 1], the range of that task's min-max normalizer; the clip is measured in cugro-bc-distill's state_generator.clip_denoised)"
  - "actions are not normalized: the behavior model and the critic train on the raw actions, so the [-1, 1] clamp of the sampled actions (the candidates and the replay labels) is the environment's bound; CuGRO min-max normalizes each task's actions to [-1, 1] for the behavior model (main-gene.py), so its clip of the samples is to the task's data range, and unnormalizes them before the critic (critic.py, ScoreBase.sample). corl-bench's alignments normalize only states and hand every learner the environment's actions, which are already in [-1, 1] on these sequences"
  - "the behavior model and the critic see the padded action vector; padded dimensions are zeros in the data and in the replayed labels"
  - "select 4 on every MuJoCo sequence (Hopper, Walker2d, HalfCheetah, Ant-dir) and 1 on Continual World: CuGRO sets it by environment name, 4 for its cheetah / walker / swimmer benchmarks and 1 otherwise (Meta-World), and runs neither Hopper nor Ant; one value per sequence keeps d4rl-m's three tasks alike"
  - "the generated pool is fixed per task (generated once at the task's start, as CuGRO) and mixed into every batch at exactly the replay share (CuGRO draws uniformly from the concatenation: the same share in expectation)"
  - "smoke and quick presets: narrower MLPs, K = 20 / 100 with 2 / 10 DDIM steps, batch 32 / 256 for the learner, the critic and the state generator at the card's lr 8e-4 (CuGRO's lr for its batch of 32768), 256 / 5000 generated pairs per past task (samples_per_task: exactly that many, whatever the new task's size), and at smoke a critic of width 32 (the smoke preset's width, through the learner's scale_width) and 8 candidates (CPU budget); at quick the behavior model samples with stochastic DDIM (measured above)"
search_space:                   # Optuna ranges (fairness issue)
  strategy.replay_ratio: {type: float, low: 0.5, high: 0.9}        # CuGRO's k / (k + 1) spans 0.5 (task 2) to 0.9 (task 10)
  learner.alpha: {type: float, low: 10.0, high: 200.0, log: true}  # CuGRO: 100 at evaluation (its --alpha default 20)
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}  # CuGRO's per-process 1e-4 up to about its DDP step's 8e-4
