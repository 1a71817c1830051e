"""Evaluation asked for every env slot against the running episodes' slots only, on a
trained job's checkpoint, interleaved in one run.

    python benchmarks/scripts/skip_idle_ab.py JOB_DIR [--tasks 0,1] [--rounds 2]

Once an evaluation's episode seeds run out, an env whose episode ended idles while the
others run; the evaluator asks a method without a per-episode history for the running
slots' actions only (``Evaluator.skip_idle``, ``Method.acts_per_row``). What that saves
depends on how unequal the episodes' lengths are, so it is measured on a trained policy
(``JOB_DIR``: ``<experiment>/<seq>/<method>/seed<k>`` with its ``checkpoints/last.pt``),
evaluated on ``--tasks`` (indices) as its run evaluates them. Prints, per variant and round:
env steps, seconds, ms per env step, scores and each episode's length. The two variants
draw the diffusion noise for different row counts, so their episodes differ a little.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
import yaml

from corl_bench import checkpoint as checkpoints
from corl_bench.methods.catalog import create_method
from corl_bench.protocol.evaluator import Evaluator
from corl_bench.sequences import get_sequence

RUN_KEYS = ("sequence", "seed", "task_agnostic", "datasets")  # what the driver adds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("job", type=Path)
    parser.add_argument("--tasks", default="0,1")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = yaml.safe_load((args.job / "config.yaml").read_text())
    sequence = get_sequence(config["sequence"])
    state = checkpoints.load_run_checkpoint(checkpoints.checkpoint_path(args.job))
    method = create_method(
        {k: v for k, v in config.items() if k not in RUN_KEYS}, sequence, int(config["seed"])
    )
    method.load_state_dict(state["method"])
    run = config["run"]
    tasks = [sequence.tasks[int(i)] for i in args.tasks.split(",")]
    for round_ in range(args.rounds):
        for skip in (False, True):
            evaluator = Evaluator(
                sequence, int(run["eval_episodes"]), int(run["num_envs"]), int(config["seed"])
            )
            evaluator.skip_idle = skip
            started = time.perf_counter()
            scores = [evaluator.evaluate_task(method, task) for task in tasks]
            seconds = time.perf_counter() - started
            print(
                f"round {round_} {'running only' if skip else 'every slot  '}: "
                f"{evaluator.env_steps} env steps, {seconds:.1f} s, "
                f"{1000 * seconds / evaluator.env_steps:.2f} ms per env step, scores "
                f"{[round(s.score, 3) for s in scores]}, lengths {[s.lengths for s in scores]}",
                flush=True,
            )
            evaluator.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
