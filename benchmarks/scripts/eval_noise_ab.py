"""A fixed noise draw at every env step against one noise stream per evaluation (a diagnostic).

Trains vqcd (or any diffusion-planner method) on one task, then evaluates the same model
twice: as the harness does (one generator per evaluation, seeded by seed and task, fresh
noise at every env step) and as it used to (the sampler reseeded at every env step, so every
plan starts from the same noise). Prints both scores.

    python benchmarks/scripts/eval_noise_ab.py --steps 2000 --set method.strategy=finetune
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from corl_bench.config import resolve_config
from corl_bench.data import store
from corl_bench.data.builders import default_quality, task_dataset_id
from corl_bench.methods.registry import create_method
from corl_bench.presets import get_preset
from corl_bench.protocol.evaluator import Evaluator
from corl_bench.protocol.guard import TaskData
from corl_bench.seeding import seed_everything
from corl_bench.sequences import get_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="vqcd")
    parser.add_argument("--seq", default="d4rl-m")
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("CORL_BENCH_THREADS", "1")))

    sequence = get_sequence(args.seq)
    task = sequence.tasks[args.task]
    config = resolve_config(args.method, sequence, args.preset, args.assignments)
    data = store.load(task_dataset_id(task, task.quality or default_quality(sequence), get_preset(args.preset)["run"]))
    seed_everything(args.seed)
    method = create_method(config, sequence, args.seed)
    method.begin_task(task, TaskData([task], [data], phase=0))
    started = time.perf_counter()
    loss = method.train_steps(args.steps)["loss"]
    print(f"{args.method} on {task.name}: {args.steps} updates, loss {loss:.4f}, {time.perf_counter() - started:.0f} s")
    evaluator = Evaluator(sequence, args.episodes, args.episodes, args.seed,
                          reference_scores=config["run"].get("reference_scores"))
    stream = evaluator.evaluate_task(method, task)
    begin = method.begin_episodes

    def fixed_draw(count, task_id):  # no stream: act reseeds a fresh generator at every call
        begin(count, task_id)
        method._generator = None

    method.begin_episodes = fixed_draw
    fixed = evaluator.evaluate_task(method, task)
    evaluator.close()
    print(f"one stream per evaluation: {stream.score:.3f} (return {stream.mean_return:.0f}); "
          f"the same draw at every step: {fixed.score:.3f} (return {fixed.mean_return:.0f})")


if __name__ == "__main__":
    main()
