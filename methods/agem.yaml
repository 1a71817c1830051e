# agem: Averaged GEM (Chaudhry et al. 2019) as Continual World runs it: an episodic memory per
# task and gradient projection when g . g_ref < 0: g <- g - (g . g_ref / |g_ref|^2) g_ref.
name: agem
description: "A-GEM - gradient projection against an episodic memory of past tasks"
include: _diffuser_learner.yaml
method:
  alignment: pad
  learner: diffuser
  strategy: agem
alignment:
  obs_width: null
  normalize: true
strategy:
  capacity: null                # the per-task memories are all kept (their size is samples_per_task each)
  samples_per_task: 10000       # CW paper runs: --episodic_mem_per_task=10000 (examples/paper_cl_experiments.sh)
  reference_batch_size: null    # corl-bench: null = the rows behind one update's gradient (batch x gradient_accumulate_every), CW's 1:1 (episodic batch 128 beside SAC's 128); see deviations
  reset_optimizer: true         # CW: reset_optimizer_on_task_change=True
overrides: {}
variants:
  bc:
    description: A-GEM (MLP behavior-cloning learner)
    parts: [_bc_learner.yaml]
    set: {method.learner: bc}
  vq:
    description: A-GEM (QSA alignment, as vqcd)
    parts: [_qsa_alignment.yaml]
    set: {method.alignment: vq}
search_space:
  strategy.samples_per_task: {type: categorical, choices: [1000, 4000, 10000]}   # up to CW's 10000
  learner.lr: {type: float, low: 1.0e-4, high: 1.0e-3, log: true}
deviations:
  - "reference batch = the rows the update's own gradient averages (the learner's batch times gradient_accumulate_every: 32 at quick, 64 at the paper preset), Continual World's 1:1 ratio (episodic batch 128 beside SAC's 128); CW's absolute 128 beside the diffuser's 32 would be 4:1, and every update after task 0 computes its reference gradient on that batch (job wall of `corl-bench run --methods agem --seq d4rl-m --preset quick --seeds 0`, one core, compute.json: 1357 s with --set strategy.reference_batch_size=128 against 1019 s at 1:1). The A-GEM paper's code draws far more (facebookresearch/agem, replicate_results_iclr19.sh: batch 10, EPS_MEM_BATCH_SIZE 256 in its scripts); --set strategy.reference_batch_size=N restores any fixed size"
  - "no critic: CW's A-GEM always projects the critic's gradient together with the actor's (methods/agem.py; run_cl.py passes no regularize_critic to AGEM_SAC); the learners here have only the policy"
  - "the episodic batch is drawn with replacement from the memory (CW: without replacement, replay_buffers.py); at 10,000 rows per task and 32-128 drawn, a repeat is rare"
tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`
  agem-bc@d4rl-m:
    complete_trials: 10
    corl_bench: 0.1.0
    date: '2026-12-17'
    fixed: []
    forgetting_penalty: 0.0
    objective: 0.2163352938462292
    param_budget: null
    preset: quick
    pruned_trials: 0
    storage: results/tuning/agem-bc-d4rl-m-quick-s0.journal
    study: agem-bc-d4rl-m-quick-s0
    trial: 5
    trials: 10
    tuning_seeds:
    - 10000
    values:
      learner.lr: 0.0006032942364042932
      strategy.samples_per_task: 1000
    workers: 1
