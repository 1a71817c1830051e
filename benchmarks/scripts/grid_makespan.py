"""How long a grid takes: every job's measured wall time, summed and scheduled.

    python benchmarks/scripts/grid_makespan.py results/DIR [--jobs 2]

Reads ``experiment.json`` (the plan's job order) and each job's ``compute.json``
(``wall_time_s``: its tasks' walls, a resumed job's earlier tasks included). Prints the
walls grouped by learner, their sum (the grid's serial cost) and the makespan of
``--jobs N`` workers, computed by replaying ``ProcessExecutor``'s schedule (each job goes,
in plan order, to the first worker that frees up) on the measured walls, and what a
longest-first order would give. A grid run across
several invocations (``--resume``) has no single stopwatch reading; this is its wall as one
uninterrupted ``--jobs N`` command would have taken with the same per-job walls. It leaves
out the setup (data build, backbone pre-training: ``setup_s`` in ``experiment.json``) and
the work that interrupted invocations lost.
"""

from __future__ import annotations

import argparse
import heapq
import json
from collections import defaultdict
from pathlib import Path

import yaml


def schedule(walls: list[float], workers: int) -> float:
    """Makespan of jobs handed out in order to the first free of ``workers``."""
    free = [0.0] * workers
    for wall in walls:
        heapq.heappush(free, heapq.heappop(free) + wall)
    return max(free)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", type=Path)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--minus", action="append", default=[], metavar="METHOD=SECONDS",
                        help="take SECONDS off METHOD's wall (time it spent stopped, e.g. by SIGSTOP)")
    args = parser.parse_args()
    minus = {name: float(seconds) for name, seconds in (item.split("=") for item in args.minus)}
    summary = json.loads((args.experiment / "experiment.json").read_text())
    rows, missing = [], []
    for seed in summary["seeds"]:
        for method in summary["methods"]:
            run = args.experiment / summary["sequence"] / method / f"seed{seed}"
            compute = run / "compute.json"
            if not compute.exists():
                missing.append(f"{method} seed{seed}")
                continue
            config = yaml.safe_load((run / "config.yaml").read_text())
            wall = json.loads(compute.read_text())["wall_time_s"] - minus.get(method, 0.0)
            rows.append((method, seed, config["method"]["learner"], wall))
    by_learner = defaultdict(list)
    for method, seed, learner, wall in rows:
        by_learner[learner].append(wall)
        print(f"{method:>18} seed{seed}  {learner:>8}  {wall:8.1f} s")
    print()
    for learner, walls in sorted(by_learner.items(), key=lambda item: -sum(item[1])):
        print(f"{learner:>8}: {len(walls):2d} jobs, {sum(walls) / 3600:6.2f} job-hours "
              f"(median {sorted(walls)[len(walls) // 2]:.0f} s)")
    walls = [wall for *_, wall in rows]
    print(f"\n{len(rows)} jobs measured: {sum(walls) / 3600:.2f} job-hours serial; "
          f"--jobs {args.jobs} makespan {schedule(walls, args.jobs) / 3600:.2f} h in plan order, "
          f"{schedule(sorted(walls, reverse=True), args.jobs) / 3600:.2f} h longest first "
          f"(perfect balance {sum(walls) / args.jobs / 3600:.2f} h)")
    if missing:
        print(f"not finished ({len(missing)}): {', '.join(missing)}")


if __name__ == "__main__":
    main()
