"""An experiment: methods x seeds on one sequence, each (method, seed) one job.

Everything a user can get wrong (method, sequence, preset, --set key, task-agnostic
capability) is checked before the first job starts. A job that fails is recorded as
failed with its reason; the other jobs go on and keep their results.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from corl_bench.config import resolve_config
from corl_bench.data.builders import ensure_sequence_data, missing_inputs
from corl_bench.errors import UsageError
from corl_bench.executors import Executor, InProcessExecutor, Job, JobContext
from corl_bench.flags import parse_list
from corl_bench.methods.catalog import create_method, method_names
from corl_bench.progress import ProgressLog
from corl_bench.protocol.driver import RunOutcome, load_datasets, process_commit
from corl_bench.results import run_dir, write_json
from corl_bench.sequences import get_sequence


@dataclass
class ExperimentPlan:
    sequence: object
    methods: list[str]
    seeds: list[int]
    configs: dict[str, dict]
    out: Path
    device: str
    task_agnostic: bool


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda asked for, but torch sees no CUDA device")
    if device not in ("cpu", "cuda"):
        raise UsageError(f"unknown device '{device}'; valid: auto, cpu, cuda")
    return device


def parse_seeds(text: str) -> list[int]:
    """``--seeds``: non-negative decimal integers (ASCII digits only: ``1_0`` or ``1e3`` is
    not a seed), each once (``0,00`` names seed 0 twice)."""
    items = parse_list(text, "seeds")
    if any(item.startswith("-") and item[1:].isascii() and item[1:].isdigit() for item in items):
        raise UsageError(f"--seeds expects non-negative integers, got '{text}'")
    if not all(item.isascii() and item.isdigit() for item in items):
        raise UsageError(f"--seeds expects integers like 0,1,2, got '{text}'")
    seeds = [int(item) for item in items]
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds names a seed twice: '{text}'")
    return seeds


def plan_experiment(
    methods: list[str],
    sequence_name: str,
    seeds: list[int],
    preset: str,
    assignments: list[str] | None = None,
    out: Path | None = None,
    device: str = "cpu",
    task_agnostic: bool = False,
    tuned: bool = False,
    param_budget: int | None = None,
) -> ExperimentPlan:
    process_commit()  # the commit of the code this process loaded, before any data build
    sequence = get_sequence(sequence_name)
    sequence.require_available()
    if methods == ["all"]:
        methods = method_names()
    configs = {name: resolve_config(name, sequence, preset, assignments, tuned) for name in methods}
    if param_budget is not None:  # matched capacity: each learner's width fitted to the budget
        from corl_bench.capacity import fit_param_budget

        configs = {
            name: fit_param_budget(config, sequence, param_budget)
            for name, config in configs.items()
        }
    lacking = missing_inputs(sequence, next(iter(configs.values()))["data"]["sources"])
    if lacking:
        raise UsageError(f"sequence '{sequence.name}' cannot run here yet: {lacking}")
    device = resolve_device(device)
    if task_agnostic:
        for name, config in configs.items():
            if create_method(config, sequence, 0, "cpu").needs_task_id:
                raise UsageError(
                    f"method '{name}' needs the task id at evaluation; drop it or --task-agnostic"
                )
    out = (
        Path(out)
        if out
        else Path("results") / f"{sequence.name}-{preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    return ExperimentPlan(sequence, methods, seeds, configs, out, device, task_agnostic)


def check_output(out: Path, resume: bool = False, force: bool = False) -> None:
    """Before anything is written: ``--out`` must be a writable directory, and one that
    already holds results needs ``--resume`` (continue them) or ``--force`` (replace them)."""
    out = Path(out)
    if resume and force:
        raise UsageError(
            "--resume and --force exclude each other: continue the results, or replace them"
        )
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a directory")
    if out.is_dir() and not resume and not force and has_results(out):
        raise UsageError(
            f"--out {out} already holds results; add --resume to continue them or --force to "
            "replace them"
        )
    existing = out
    while not existing.exists():  # the nearest existing parent must let us create the rest
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"--out {out} is not writable: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out} is not writable: no write permission on {existing}")


def has_results(out: Path) -> bool:
    return (Path(out) / "experiment.json").exists() or any(Path(out).glob("*/*/seed*"))


def plan_jobs(plan: ExperimentPlan) -> list[Job]:
    """One job per (seed, method), in that order; task-agnostic runs sit beside the
    task-aware ones (``<method>-task-agnostic``), so a report shows both."""
    jobs = []
    for seed in plan.seeds:
        for name in plan.methods:
            label = f"{name}-task-agnostic" if plan.task_agnostic else name
            jobs.append(
                Job(
                    name,
                    seed,
                    run_dir(plan.out, plan.sequence.name, label, seed),
                    _copy(plan.configs[name]),
                )
            )
    return jobs


def check_checkpoints(plan: ExperimentPlan, jobs: list[Job], dataset_ids: dict[str, str]) -> None:
    """On --resume, every checkpoint that a job would continue from must load and belong to
    this job's config (a corrupted or foreign one is a usage error, before any job starts)."""
    from corl_bench import checkpoint as checkpoints

    for job in jobs:
        path = checkpoints.checkpoint_path(job.path)
        if path.exists():
            digest = checkpoints.config_digest(
                job.config,
                plan.sequence.name,
                job.seed,
                dataset_ids,
                plan.device,
                plan.task_agnostic,
            )
            checkpoints.load_run_checkpoint(path, digest)


def execute(
    plan: ExperimentPlan,
    progress: bool = True,
    resume: bool = False,
    on_task_end=None,
    executor: Executor | None = None,
    force: bool = False,
    log_lines: bool = False,
    tracker: str | None = None,
) -> list[RunOutcome]:
    """Run every job; with ``resume``, finished jobs are kept and interrupted ones continue
    from their last finished task; with ``force``, the jobs' earlier results are replaced.
    A failed job is recorded (its ``status.json``, and ``experiment.json``'s ``jobs``) and the
    others go on. Every input is checked before the first file is written. ``log_lines`` and
    ``tracker``: each job's plain stderr lines and experiment tracker (``JobContext``)."""
    from corl_bench.tracking import check_tracker

    check_tracker(tracker)
    executor = executor or InProcessExecutor()
    check_output(plan.out, resume, force)
    from corl_bench.pretraining import check_backbone_path, resolve_backbone

    for config in plan.configs.values():  # a backbone file the user names: before the data
        if config.get("strategy", {}).get("backbone") == "pretrained":
            if config["strategy"].get("backbone_path"):
                check_backbone_path(config, plan.sequence)
    started = time.perf_counter()
    first = next(iter(plan.configs.values()))["run"]
    sources = next(iter(plan.configs.values()))["data"]["sources"]
    # the set-up (data build, backbone pre-training) is long work too: its own plain lines
    setup_log = ProgressLog() if log_lines else None
    dataset_ids = ensure_sequence_data(
        plan.sequence,
        first["quality"],
        first,
        progress,
        sources=sources,
        log=setup_log,
        workers=executor.workers,
    )
    datasets = load_datasets(
        plan.sequence,
        dataset_ids,  # a corrupted or mismatched dataset stops here
        bool(next(iter(plan.configs.values()))["data"].get("drop_nonfinite")),
    )
    if not isinstance(executor, InProcessExecutor):
        datasets = None  # each worker loads its own
    for (
        name,
        config,
    ) in plan.configs.items():  # run pre-trains what it lacks, before the jobs copy the configs
        resolve_backbone(
            name,
            config,
            plan.sequence,
            config["provenance"]["preset"],
            progress,
            setup_log,
            executor.workers,
        )
    jobs = plan_jobs(plan)
    if resume:
        check_checkpoints(plan, jobs, dataset_ids)
    summary = {
        "sequence": plan.sequence.name,
        "methods": plan.methods,
        "seeds": plan.seeds,
        "device": plan.device,
        "task_agnostic": plan.task_agnostic,
        "datasets": dataset_ids,
        "executor": executor.name,
    }
    from corl_bench.lock import OutLock

    lock = OutLock(
        plan.out
    ).acquire()  # one live process per --out: a second one is refused (corl_bench/lock.py)
    write_json(plan.out / "experiment.json", summary)
    kept, todo = {}, []
    for index, job in enumerate(jobs):
        if resume and _finished(job.path):
            kept[index] = RunOutcome(
                job.method, job.seed, job.path, "finished", reason="kept (already finished)"
            )
        else:
            if not resume and job.path.exists():  # --force: no stale checkpoint may survive
                shutil.rmtree(job.path)
            todo.append(index)
    context = JobContext(
        plan.sequence.name,
        dataset_ids,
        plan.device,
        plan.task_agnostic,
        resume,
        progress and isinstance(executor, InProcessExecutor),
        log_lines,
        tracker,
    )
    setup = time.perf_counter() - started  # data build / load and backbone pre-training
    ran = executor.run([jobs[i] for i in todo], context, datasets, on_task_end)
    outcomes = [kept[i] if i in kept else ran[todo.index(i)] for i in range(len(jobs))]
    summary["jobs"] = [_job_summary(o) for o in outcomes]
    summary["failed"] = sum(o.status != "finished" for o in outcomes)
    # this invocation's wall time (a --resume counts only its own), and the jobs' own walls
    # summed over every finished job, kept ones included: the serial cost of the grid
    summary["wall_time_s"] = round(time.perf_counter() - started, 1)
    summary["setup_s"] = round(setup, 1)
    summary["job_wall_time_s"] = round(sum(j.get("wall_time_s") or 0.0 for j in summary["jobs"]), 1)
    write_json(plan.out / "experiment.json", summary)
    lock.release()  # (an exception releases it when the lock is dropped)
    return outcomes


def _job_summary(outcome: RunOutcome) -> dict:
    entry = {
        "method": outcome.path.parent.name,
        "seed": outcome.seed,
        "status": outcome.status,
        "path": str(outcome.path),
    }
    if outcome.status == "finished":
        wall = outcome.timings.get("wall_time_s")
        if (
            wall is None and (outcome.path / "compute.json").exists()
        ):  # kept from an earlier invocation
            wall = json.loads((outcome.path / "compute.json").read_text()).get("wall_time_s")
        entry["wall_time_s"] = wall
    else:
        entry.update(outcome.timings.get("failure", {"reason": outcome.reason}))
    return entry


def failed_jobs(experiment: Path) -> list[dict]:
    """Every job under an experiment whose ``status.json`` says failed (for reports)."""
    failed = []
    for status in sorted(Path(experiment).glob("*/*/seed*/status.json")):
        record = _read_status(status.parent)
        if record.get("status") == "failed":
            run = status.parent
            failed.append(
                {
                    "sequence": run.parent.parent.name,
                    "method": run.parent.name,
                    "seed": int(run.name.removeprefix("seed")),
                    **{k: v for k, v in record.items() if k != "traceback"},
                }
            )
    return failed


def describe_failure(entry: dict) -> str:
    where = ""
    if "task_index" in entry:
        where = f" at task {entry['task_index']}"
        if entry.get("task"):
            where += f" ({entry['task']})"
        if entry.get("step_in_task") is not None:
            where += f" step {entry['step_in_task']}"
    return f"{entry.get('reason', 'unknown reason')}{where}"


def _read_status(path: Path) -> dict:
    try:
        return json.loads((path / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def _finished(path: Path) -> bool:
    return _read_status(path).get("status") == "finished"


def _copy(config: dict) -> dict:
    import copy

    return copy.deepcopy(config)
