"""Which modulator does each task pick: does a trained l2m run tell its tasks apart?

    python benchmarks/scripts/l2m_selection.py RUN_DIR [--samples 1024] [--evaluate]

L2M picks one LoRA modulator per sample by matching the sample's query (the masked mean of
its state-token input embeddings) to learned keys, with no task id; the count penalty that
steers a new task away from the keys earlier tasks used acts only while training
(``corl_bench/methods/strategies/modulation_pool.py``). So a modulator trained on a later
task can win an earlier task's samples at evaluation, and that task is then acted on by
another task's adapter: forgetting with a frozen backbone and untouched modulators.

This loads a job's last checkpoint (``RUN_DIR``: a finished or interrupted
``<experiment>/<seq>/l2m*/seed<k>`` with its ``checkpoints/last.pt``), draws ``--samples``
training segments of every task it has trained (the strategy's own sampler, fixed seed) and
prints, per task: the modulator the task's training selected most (``selection_history``)
and the share of the task's segments that pick it (evaluation's matching: no penalty); the
"owned" share, of segments that pick any modulator the task's own training selected most
(``usage``); every modulator with at least 1% of the picks, with the task that trained it
("untrained": none did); and the cosine similarity of the task's mean query to each trained
task's key.

``--evaluate`` also evaluates each trained task as the run evaluates it (its
``run.eval_episodes`` and ``run.num_envs``, its seed's episode seeds, task-aware unless the
run was ``--task-agnostic``: the scores of the checkpoint's last matrix row, which each line
shows beside R[i, i]), counting the picks at every env step, on the states the policy
visits, and apart the picks at each episode's first step (``at t=0``, where the episode's
state is the environment's initial one; an env idling after its episode restarts too, and
those starts count), beside the episodes' mean length; then once more
with matching restricted to the modulators the task owns (an oracle that knows the task id,
which L2M's matching does not have), on the same weights and episode seeds. Where the
restricted score is the task's R[i, i] and the plain one is lower, the forgetting is all
matching. Nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import yaml

from corl_bench import checkpoint as checkpoints
from corl_bench.data import store
from corl_bench.errors import UsageError
from corl_bench.methods.catalog import create_method
from corl_bench.protocol.guard import TaskData
from corl_bench.sequences import get_sequence

RUN_KEYS = ("sequence", "seed", "task_agnostic", "datasets")  # what the driver adds


def _trained_by(usage: dict[int, list[float]]) -> dict[int, int]:
    """Modulator -> the task whose training selected it most (modulators no task selected
    are left out)."""
    owners: dict[int, int] = {}
    for adapter in range(max((len(counts) for counts in usage.values()), default=0)):
        counts = {task: counts[adapter] for task, counts in usage.items()}
        task = max(counts, key=counts.get)
        if counts[task] > 0:
            owners[adapter] = task
    return owners


def _shares_text(shares: torch.Tensor, owners: dict[int, int]) -> str:
    return ", ".join(
        f"{adapter} ({float(shares[adapter]):.2f}, "
        f"{'task ' + str(owners[adapter]) if adapter in owners else 'untrained'})"
        for adapter in torch.argsort(shares, descending=True).tolist()
        if float(shares[adapter]) >= 0.01
    )


def _owned_share(shares: torch.Tensor, owners: dict[int, int], task: int) -> float:
    """The share of picks that go to modulators the task itself trained most."""
    return float(sum(float(shares[a]) for a, owner in owners.items() if owner == task))


def selection_table(method, sequence, datasets: dict, trained: int, samples: int) -> list[str]:
    """The lines this script prints, for the first ``trained`` tasks."""
    strategy = method.strategy
    pool = strategy.pool
    history = {int(k): int(v) for k, v in strategy.selection_history.items()}
    owners = _trained_by({int(k): list(v) for k, v in strategy.usage.items()})
    learner = strategy.learner_for(0)
    learner.eval()
    keys = torch.nn.functional.normalize(pool.key_matrix().detach(), dim=-1)
    lines = [
        f"{'task':<14} {'own':>4} {'own share':>9} {'owned':>6}  picked (share, trained by)   "
        "cos(mean query, key of task 0..)"
    ]
    for index, task in enumerate(sequence.tasks[:trained]):
        handle = TaskData([task], [datasets[task.name]], phase=0)
        batch = strategy.batch(handle, np.random.default_rng(12345), samples)
        with torch.no_grad():
            query = learner.query_embedding(batch)
            picked = pool.similarity(query, penalize=False).argmax(dim=-1)
            mean_query = torch.nn.functional.normalize(query.mean(dim=0), dim=-1)
        shares = torch.bincount(picked, minlength=pool.pool_size).double() / len(picked)
        own = history.get(index)
        own_share = float(shares[own]) if own is not None else float("nan")
        picked_text = _shares_text(shares, owners)
        cosines = " ".join(
            f"{float(mean_query @ keys[history[t]]):+.3f}" for t in sorted(history) if t < trained
        )
        lines.append(
            f"{task.name:<14} {own if own is not None else '-':>4} {own_share:>9.3f} "
            f"{_owned_share(shares, owners, index):>6.3f}  "
            f"{picked_text}   {cosines}"
        )
    return lines


def evaluation_lines(method, sequence, config: dict, trained: int, matrix) -> list[str]:
    """Each trained task evaluated as the run evaluates it, with the pool's picks counted;
    ``matrix``: the run's performance matrix so far (the checkpoint's, NaN where not yet
    evaluated), whose R[i, i] and R[k, i] (k the last task trained) each line shows."""
    from corl_bench.protocol.evaluator import Evaluator

    strategy = method.strategy
    pool = strategy.pool
    owners = _trained_by({int(k): list(v) for k, v in strategy.usage.items()})
    picks: list[torch.Tensor] = []
    first_picks: list[torch.Tensor] = []  # at each episode's first step
    select = pool.select
    oracle: list[list[int] | None] = [None]  # the modulators an oracle step may match

    def counting(query, training=False, action_mask=None):
        if not training and oracle[0] is not None:
            with torch.no_grad():
                similarity = pool.similarity(query.detach())
                allowed = torch.full_like(similarity, float("-inf"))
                allowed[:, oracle[0]] = 0.0
                return (similarity + allowed).argmax(dim=-1)
        index = select(query, training=training, action_mask=action_mask)
        if not training:
            picks.append(index.detach().clone())
            if steps_now[0] is not None and len(steps_now[0]) == len(index):
                first_picks.append(index[steps_now[0] == 0].detach().clone())
        steps_now[0] = None
        return index

    # the timesteps of the segment whose query is matched next: picks at timestep 0 are at
    # an episode's first step
    learner = strategy.learner_for(0)
    query_embedding = learner.query_embedding
    steps_now: list[torch.Tensor | None] = [None]

    def recording_steps(segment):
        steps_now[0] = segment["timesteps"][:, -1].detach().clone()
        return query_embedding(segment)

    learner.query_embedding = recording_steps

    pool.select = counting
    run = config.get("run", {})
    episodes = int(run["eval_episodes"])
    lines = [
        f"evaluation, {episodes} episodes per task: score (matching only the task's own "
        "modulators), mean return, owned share, picked per env step"
    ]
    evaluator = Evaluator(
        sequence,
        episodes,
        int(run["num_envs"]),
        int(config["seed"]),
        task_agnostic=bool(config.get("task_agnostic", False)),
        asynchronous=bool(run.get("async_envs", False)),
        reference_scores=run.get("reference_scores"),
    )
    try:
        for index, task in enumerate(sequence.tasks[:trained]):
            picks.clear()
            first_picks.clear()
            score = evaluator.evaluate_task(method, task)
            chosen = torch.cat(picks) if picks else torch.zeros(0, dtype=torch.long)
            shares = torch.bincount(chosen, minlength=pool.pool_size).double() / max(1, len(chosen))
            owned = _owned_share(shares, owners, index)
            first = torch.cat(first_picks) if first_picks else torch.zeros(0, dtype=torch.long)
            first_shares = torch.bincount(first, minlength=pool.pool_size).double() / max(
                1, len(first)
            )
            length = float(np.mean(score.lengths)) if score.lengths else float("nan")
            oracle[0] = [a for a, owner in owners.items() if owner == index] or None
            forced = evaluator.evaluate_task(method, task).score if oracle[0] is not None else None
            oracle[0] = None
            forced_text = f"{forced:.3f}" if forced is not None else "-"
            lines.append(
                f"{task.name:<14} score {score.score:.3f} (own modulators {forced_text}), "
                f"return {score.mean_return:.3f}; run: R[{index},{index}] "
                f"{float(matrix[index][index]):.3f}, R[{trained - 1},{index}] "
                f"{float(matrix[trained - 1][index]):.3f}  owned {owned:.3f}  "
                f"{_shares_text(shares, owners)}; at t=0 ({len(first)} episode starts, mean length "
                f"{length:.0f}): owned {_owned_share(first_shares, owners, index):.3f}  "
                f"{_shares_text(first_shares, owners)}"
            )
    finally:
        evaluator.close()
        pool.select = select
        learner.query_embedding = query_embedding
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--samples", type=int, default=1024)
    parser.add_argument("--evaluate", action="store_true", help="also evaluate, as the run does")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        config_path = args.run_dir / "config.yaml"
        if not config_path.is_file():
            raise UsageError(f"{args.run_dir} has no config.yaml: give a job's folder")
        config = yaml.safe_load(config_path.read_text())
        if config.get("method", {}).get("strategy") != "modulation_pool":
            raise UsageError(f"{args.run_dir} is not a modulation-pool (l2m) job")
        path = checkpoints.checkpoint_path(args.run_dir)
        if not path.is_file():
            raise UsageError(f"{args.run_dir} has no checkpoint ({path})")
        state = checkpoints.load_run_checkpoint(path)
        sequence = get_sequence(config["sequence"])
        run_config = {key: value for key, value in config.items() if key not in RUN_KEYS}
        method = create_method(run_config, sequence, int(config["seed"]))
        method.load_state_dict(state["method"])
        trained = int(state["task_index"]) + 1
        datasets = {
            task.name: store.load(config["datasets"][task.name])
            for task in sequence.tasks[:trained]
        }
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(
        f"{args.run_dir}: {trained} of {len(sequence.tasks)} tasks trained; "
        f"{args.samples} segments per task"
    )
    for line in selection_table(method, sequence, datasets, trained, args.samples):
        print(line)
    if args.evaluate:
        for line in evaluation_lines(method, sequence, config, trained, state["progress"]["last"]):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
