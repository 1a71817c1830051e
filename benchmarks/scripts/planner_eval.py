"""Where does a trained diffusion planner lose its score: its acting settings, or its actions?

    python benchmarks/scripts/planner_eval.py --learner diffuser-pad --task hopper --seed 0 \\
        --updates 10000 [--variant learner.target_return=0.7 ...] [--episodes 10]

The learning-budget study (``learning_budget.py``) keeps each unfinished run's state in
``results/learning-budget/checkpoints/``. This loads one of them (the diffuser row ``--learner``
on ``--task`` at ``--seed``, saved after ``--updates`` updates), and without training further:

- evaluates it as the study does (same evaluator, seeds and episodes), once as trained and once
  per ``--variant``: comma-separated ``learner.KEY=VALUE`` assignments of acting-time settings
  (``target_return``, ``guidance_scale``, ``ddim_eta``, ``ddim_stride``, ``noise_scale``),
  applied to the loaded learner alone, so every score comes from the same weights;
- measures its actions offline on 1024 fixed windows of the task's data (the study's plan-error
  windows are 256): the mean absolute error against the data's action of (a) the inverse
  dynamics on the data's true next state and (b) the whole policy (plan, then inverse dynamics
  on the planned next state), each per variant; with ``--bc-updates N`` also (c) the BC
  learner's action error after N updates of training on the same data (trained here, seed
  ``--seed``); with ``--dynamics-updates N`` (d) a mean regression of s_t+1 on s_t (an MLP
  of two 256-wide Mish layers, batch 32, Adam 3e-4, N updates on the same data): its RMSE
  beside the planner's, per state dimension too, and the inverse dynamics' action error on
  its predicted next state. A planner whose next state is no worse than the mean regression's
  has learned what s_t says about s_t+1; the rest is the behaviour's own spread.

A low (b) with a low score says the rollout, not the fit, loses it; (b) far above (a) says the
planned next state is what misleads the inverse dynamics. Nothing is written; one line per
variant.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import action_fit  # noqa: E402
import learning_budget as study  # noqa: E402

from corl_bench.errors import UsageError  # noqa: E402
from corl_bench.protocol.evaluator import Evaluator  # noqa: E402
from corl_bench.sequences import get_sequence  # noqa: E402

SAMPLES = 1024
ACTING = {"target_return", "guidance_scale", "ddim_eta", "ddim_stride", "noise_scale"}


def episode_lengths(lengths) -> str:
    """'length median 309 (242-1000)': where a Hopper or Walker2d policy falls."""
    if not len(lengths):
        return "no episodes"
    values = np.asarray(lengths)
    return f"length median {np.median(values):.0f} ({values.min()}-{values.max()})"


def parse_variant(text: str) -> dict[str, float]:
    """``learner.target_return=0.7,learner.guidance_scale=1`` -> {"target_return": 0.7, ...}."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        name = key.removeprefix("learner.")
        if not sep or name not in ACTING:
            raise UsageError(
                f"--variant: {part!r} is not learner.KEY=VALUE with KEY one of "
                f"{', '.join(sorted(ACTING))}"
            )
        try:
            out[name] = float(value)
        except ValueError:
            raise UsageError(f"--variant: {part!r}: {value!r} is not a number") from None
    return out


def apply(learner, values: dict[str, float]) -> None:
    for name, value in values.items():
        if name == "noise_scale":
            learner.diffusion.noise_scale = value
        elif name == "ddim_stride":
            learner.config[name] = int(value)
        else:
            learner.config[name] = value


def action_errors(learner, batch: dict, task_index: int) -> tuple[float, float]:
    """(inverse dynamics on the true s_t+1, the policy) mean |a_hat - a| on real action dims."""
    states, following = batch["window"][:, 0], batch["window"][:, 1]
    actions, valid = batch["actions"], batch["action_mask"] > 0  # the window's first action
    task = torch.full((states.shape[0],), task_index, dtype=torch.long)
    learner.eval()
    with torch.no_grad():
        true_next = learner.label_actions(states, following, task=task)
        policy = learner.predict(states, task=task, generator=torch.Generator().manual_seed(0))
    return (
        float((true_next - actions).abs()[valid].mean()),
        float((policy - actions).abs()[valid].mean()),
    )


def dynamics_baseline(method, handle, learner, batch: dict, task_index: int, updates: int):
    """(d): a mean regression of s_t+1 on s_t against the planner's one-step plan."""
    states, following = batch["window"][:, 0], batch["window"][:, 1]
    dim = states.shape[1]
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(dim, 256),
        torch.nn.Mish(),
        torch.nn.Linear(256, 256),
        torch.nn.Mish(),
        torch.nn.Linear(256, dim),
    )
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-4)
    rng = np.random.default_rng(1)
    for _ in range(updates):
        window = method.aligned_batch(handle, rng, 32, 0)["window"]
        loss = (net(window[:, 0]) - window[:, 1]).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    task = torch.full((states.shape[0],), task_index, dtype=torch.long)
    learner.eval()
    with torch.no_grad():
        regressed = net(states)
        plan = learner.plan(states, generator=torch.Generator().manual_seed(0), task=task)[:, 1]
        actions = learner.label_actions(states, regressed, task=task)
    valid = batch["action_mask"] > 0
    error = float((actions - batch["actions"]).abs()[valid].mean())

    def rmse(x):
        return (x - following).square().mean(0).sqrt()

    real = following.abs().sum(0) > 0  # the task's own dims (padding is 0 in every row)
    print(
        f"  mean regression of s' after {updates} updates: RMSE "
        f"{float(rmse(regressed)[real].square().mean().sqrt()):.4f} (the planner's "
        f"{float(rmse(plan)[real].square().mean().sqrt()):.4f}, no change "
        f"{float(rmse(states)[real].square().mean().sqrt()):.4f}); inverse dynamics on it: "
        f"action error {error:.4f}",
        flush=True,
    )
    for name, values in (
        ("regression", rmse(regressed)),
        ("planner", rmse(plan)),
        ("no change", rmse(states)),
    ):
        print(f"    per dim, {name:>10}: " + " ".join(f"{float(v):.3f}" for v in values[real]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learner", default="diffuser-pad")
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="the study row's --set overrides (part of its identity)",
    )
    parser.add_argument("--task", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--updates", type=int, required=True)
    parser.add_argument("--variant", action="append", default=[])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--bc-updates", type=int, default=0)
    parser.add_argument("--dynamics-updates", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("CORL_BENCH_THREADS", "1")))
    try:
        variants = [{}] + [parse_variant(v) for v in args.variant]
        if args.learner not in study.LEARNERS or args.learner in ("bc", "dt"):
            raise UsageError(f"--learner: {args.learner!r} is not a diffuser row of the study")
        tasks = get_sequence(study.SEQUENCE).task_names
        if args.task not in tasks:
            raise UsageError(f"--task: {args.task} is not a task of d4rl-m ({', '.join(tasks)})")
        sets = tuple(sorted(args.sets))
        built = study.build_run(args.learner, sets, args.task, args.seed)
        method, handle, task, sequence, run, ckpt = built
        if not ckpt.exists():
            raise UsageError(f"no kept state for this run: {ckpt}")
        state = torch.load(ckpt, weights_only=False)
        if int(state["updates"]) != args.updates:
            raise UsageError(
                f"{ckpt.name} holds the state after {state['updates']} updates, not {args.updates}"
            )
        method.load_state_dict(state["method"])
    except UsageError as error:
        print(f"planner_eval: {error}", file=sys.stderr)
        return 2
    learner = method.strategy.learner_for(task.index)
    batch = method.aligned_batch(handle, np.random.default_rng(54321), SAMPLES, 0)
    base = {k: learner.config[k] for k in ACTING - {"noise_scale"}}
    base["noise_scale"] = learner.diffusion.noise_scale
    print(
        f"{args.learner} {args.task} seed {args.seed} after {args.updates} updates; as trained: "
        + ", ".join(f"{k} {v}" for k, v in sorted(base.items())),
        flush=True,
    )

    def evaluate(agent, agent_task):
        """The study's evaluation (its seeds, every episode in one batch of envs)."""
        evaluator = Evaluator(
            sequence,
            args.episodes,
            args.episodes,
            args.seed,
            reference_scores=run.get("reference_scores"),
        )
        try:
            return evaluator.evaluate_task(agent, agent_task)
        finally:
            evaluator.close()

    for values in variants:
        apply(learner, {**base, **values})
        id_error, policy_error = action_errors(learner, batch, task.index)
        started = time.perf_counter()
        score = evaluate(method, task)
        label = ", ".join(f"{k}={v}" for k, v in values.items()) or "as trained"
        print(
            f"  {label}: score {score.score:.3f} (return {score.mean_return:.0f}, "
            f"{episode_lengths(score.lengths)}), action error "
            f"ID on true s' {id_error:.4f}, policy {policy_error:.4f} "
            f"(eval {time.perf_counter() - started:.0f} s)",
            flush=True,
        )
    apply(learner, base)
    if args.dynamics_updates:
        dynamics_baseline(method, handle, learner, batch, task.index, args.dynamics_updates)
    if args.bc_updates:
        bc, bc_handle, bc_task, *_ = study.build_run("bc", (), args.task, args.seed)
        bc.train_steps(args.bc_updates)
        bc_learner = bc.strategy.learner_for(bc_task.index)
        fixed = bc.strategy.batch(bc_handle, np.random.default_rng(54321), SAMPLES)
        error = action_fit.action_error(bc_learner, fixed)
        score = evaluate(bc, bc_task)
        print(
            f"  bc after {args.bc_updates} updates: score {score.score:.3f} (return "
            f"{score.mean_return:.0f}, {episode_lengths(score.lengths)}), action error "
            f"{error:.4f}",
            flush=True,
        )
    data = handle.dataset()
    ends = data.episode_starts + data.episode_lengths - 1
    print(
        f"  the data's {len(ends)} episodes: {episode_lengths(data.episode_lengths)}, "
        f"{float(np.mean(data.terminals[ends])):.0%} end in a termination"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
