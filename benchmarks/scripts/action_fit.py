"""How fast does a learner fit its task's actions: action error per update count, BC against DT.

    corl-bench data build --seq d4rl-m --preset quick
    python benchmarks/scripts/action_fit.py --task halfcheetah [--learners bc,dt] \\
        [--points 100,250,500,1000,2000] [--seed 0] [--set KEY=VALUE]

A low score in the learning-budget study (``learning_budget.py``) is either a learner that
has not fitted the data yet or one whose fitted policy fails in the rollout. This separates
the two for the learners that output an action directly: ``bc`` (the MLP of ``separate``) and
``dt`` (l2m's Decision Transformer, on its first-task backbone). Each is built as the study
builds it (the d4rl-m task given alone, as the first task, at the quick preset with ``--set``
on top), trained through ``train_steps``, and after each point its mean absolute action error
is taken on 1024 fixed samples of the task's data (drawn once, by the learner's own batch
sampler, from a fixed seed), on the action dimensions the task has:

- ``bc``: the network's action for the sample's state;
- ``dt``: each action token's argmax under teacher forcing (the earlier tokens are the data's,
  as in training; at evaluation the DT decodes its own), decoded to its bin's value, on every
  real step of each 5-step segment.

For ``dt`` it also prints the error of the expected bin centre (``action_selection:
mean``) and the share of argmax tokens that are one of the two end bins, beside the data's
own share: uniform bins put every saturated action into those two, so a DT whose
distributions are still broad has its mode there far more often than the data.

The error is in the data's action units ([-1, 1]); a 64-bin token's quantization alone is at
most 1/32. It is an in-sample fit error, not a held-out one. Nothing is written: it prints one
line per point. Hours of one core are not needed: 2000 DT updates take minutes.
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
import learning_budget as study  # noqa: E402

from corl_bench.config import resolve_config  # noqa: E402
from corl_bench.data import store  # noqa: E402
from corl_bench.data.builders import default_quality, task_dataset_id  # noqa: E402
from corl_bench.errors import UsageError  # noqa: E402
from corl_bench.methods.catalog import create_method  # noqa: E402
from corl_bench.presets import get_preset  # noqa: E402
from corl_bench.protocol.guard import TaskData  # noqa: E402
from corl_bench.seeding import seed_everything  # noqa: E402
from corl_bench.sequences import get_sequence  # noqa: E402

SAMPLES = 1024
LEARNERS = ("bc", "dt")


def action_error(learner, batch: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean |a_hat - a| over the real action dimensions (and real steps of a segment); for
    the DT also with the expected bin centre as the action (``action_selection: mean``),
    and how often the argmax token and the data's token are one of the two end bins."""
    learner.eval()
    with torch.no_grad():
        if "mask" in batch:  # a DT segment batch
            valid = (batch["action_mask"] > 0) & batch["mask"].bool().unsqueeze(-1)
            tokens = learner.action_tokens(
                batch["actions"], batch["action_mask"] > 0, batch["mask"]
            )
            logits = learner.action_logits(batch, tokens, training=False)
            argmax = logits.argmax(dim=-1)
            predicted = learner.tokenizer.decode(argmax).to(batch["actions"].dtype)
            centres = learner.tokenizer.centres()
            expected = (logits.float().softmax(dim=-1) * centres).sum(dim=-1)
            ends = (0, learner.tokenizer.bins - 1)
            out = {
                "mean_error": float((expected - batch["actions"]).abs()[valid].mean()),
                "end_bins_argmax": float(
                    torch.isin(argmax[valid], torch.tensor(ends)).float().mean()
                ),
                "end_bins_data": float(
                    torch.isin(tokens[valid], torch.tensor(ends)).float().mean()
                ),
            }
        else:
            valid = batch["action_mask"] > 0
            predicted = learner(batch["observations"], batch["task"])
            out = {}
    learner.train()
    return {"error": float((predicted - batch["actions"]).abs()[valid].mean()), **out}


def fit_curve(name: str, task_name: str, seed: int, points: list[int], sets: list[str]):
    card, base_sets = study.LEARNERS[name]
    sequence = study.first_task_sequence(get_sequence(study.SEQUENCE), task_name)
    task = sequence.tasks[0]
    config = resolve_config(
        card, sequence, study.PRESET, [*base_sets, *sets, f"run.steps_per_task={max(points)}"]
    )
    dataset = task_dataset_id(
        task, task.quality or default_quality(sequence), get_preset(study.PRESET)["run"]
    )
    handle = TaskData([task], [store.load(dataset)], phase=0)
    seed_everything(seed)
    method = create_method(config, sequence, seed)
    method.begin_task(task, handle)
    learner = method.strategy.learner_for(0)
    fixed = method.strategy.batch(handle, np.random.default_rng(12345), SAMPLES)
    updates, started = 0, time.perf_counter()
    for point in points:
        loss = method.train_steps(point - updates)["loss"]
        updates = point
        fit = action_error(learner, fixed)
        extra = (
            f", mean-decoded {fit['mean_error']:.4f}; end bins: argmax "
            f"{fit['end_bins_argmax']:.3f}, data {fit['end_bins_data']:.3f}"
            if "mean_error" in fit
            else ""
        )
        print(
            f"{name:>3} {task_name} seed {seed} {point:>6} updates: loss {loss:.4f}, "
            f"action error {fit['error']:.4f}{extra} "
            f"({time.perf_counter() - started:.0f} s)",
            flush=True,
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task", required=True, help="a d4rl-m task: hopper, walker2d, halfcheetah"
    )
    parser.add_argument("--learners", default=",".join(LEARNERS))
    parser.add_argument("--points", default="100,250,500,1000,2000")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("CORL_BENCH_THREADS", "1")))
    learners = [n.strip() for n in args.learners.split(",") if n.strip()]
    unknown = [n for n in learners if n not in LEARNERS]
    if unknown:
        print(
            f"action_fit: unknown learner {unknown[0]!r}; valid: {', '.join(LEARNERS)}",
            file=sys.stderr,
        )
        return 2
    points = sorted({int(p) for p in args.points.split(",")})
    try:
        for name in learners:
            fit_curve(name, args.task, args.seed, points, args.assignments)
    except UsageError as error:  # an unknown task or --set key, a dataset not built yet
        print(f"action_fit: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
