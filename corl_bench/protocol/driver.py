"""The training driver: one (method, sequence, seed) run under the continual protocol.

For each task i: open a TaskData handle on task i's data only (all tasks' data for a
method that declares ``needs_all_data``), let the method learn in chunks of
``eval_every`` steps with an evaluation on every task after each chunk, revoke the
handle, evaluate on every task, checkpoint (with ``run.eval_unseen`` false, "every task"
is tasks 0..i and R's upper triangle stays nan). The performance matrix R[i, j] (score on
task j after task i) is kept as ``last`` (after the task) and ``best`` (best evaluation
point during the task's phase).
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from corl_bench import __version__
from corl_bench import checkpoint as checkpoints
from corl_bench.atomic import atomic_write_text
from corl_bench.data import store
from corl_bench.data.dataset import OfflineDataset
from corl_bench.data.sources import load_source
from corl_bench.errors import NonFiniteLoss, UsageError
from corl_bench.methods.base import Method
from corl_bench.methods.catalog import create_method
from corl_bench.paths import PROJECT_ROOT
from corl_bench.progress import JobMonitor, ProgressLog
from corl_bench.protocol.compute import peak_gpu_mb, peak_rss_mb, reset_peak_memory
from corl_bench.protocol.evaluator import Evaluator
from corl_bench.protocol.guard import TaskData, guarded
from corl_bench.results import (
    curves_to_csv,
    matrix_to_csv,
    write_json,
    write_yaml,
)
from corl_bench.seeding import global_rng_state, seed_everything, set_global_rng_state
from corl_bench.sequences import SequenceSpec
from corl_bench.threads import set_torch_threads


@dataclass
class RunOutcome:
    method: str
    seed: int
    path: Path
    status: str
    last: np.ndarray | None = None
    reason: str | None = None
    timings: dict = field(default_factory=dict)


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere), for the
    results pages' machine line: ``platform.processor()`` is only the architecture on Linux."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    return platform.processor() or None


@functools.cache
def process_commit() -> str | None:
    """The checkout's commit, read once per process: the code a process runs is the code it
    loaded when it started, so every job of one ``corl-bench run`` names the same commit,
    even when the checkout moves on while it runs."""
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                cwd=PROJECT_ROOT,
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        return None


def environment_record(device: str, dataset_ids: dict[str, str] | None = None) -> dict:
    """What ran this: package and library versions, git commit, hardware, when (UTC, to
    the second: the results pages stamp the runs' date from it, not the reader's clock),
    and which build of each task's data (``data_sha256``: task -> the SHA-256 of its
    ``main_data.hdf5``, None where the data has no build record)."""
    import gymnasium
    import mujoco

    record = {
        "corl_bench": __version__,
        "git_commit": process_commit(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "recorded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "device": device,
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        record["gpu"] = torch.cuda.get_device_name(0)
    if dataset_ids is not None:
        record["data_sha256"] = {task: store.digest(d) for task, d in sorted(dataset_ids.items())}
    return record


def configure_torch(device: str) -> None:
    """One intra-op thread on CPU by default: the harness's networks and batches are small,
    so threads beyond the free cores (several jobs, or other processes, on few cores) make
    every update much slower; parallelism comes from running jobs side by side (--jobs).
    CORL_BENCH_THREADS overrides it."""
    if device == "cpu":
        set_torch_threads()


class RunLog:
    def __init__(self, path: Path, append: bool = False):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        if not append:
            path.write_text("")

    def __call__(self, message: str) -> None:
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(f"{message}\n")


def run_method(
    method_name: str,
    sequence: SequenceSpec,
    seed: int,
    config: dict,
    datasets: dict[str, OfflineDataset],
    dataset_ids: dict[str, str],
    out_dir: Path,
    device: str = "cpu",
    task_agnostic: bool = False,
    progress: bool = True,
    resume: bool = False,
    on_task_end=None,
    log_lines: bool = False,
    tracker: str | None = None,
) -> RunOutcome:
    """Run one job; ``log_lines`` writes plain progress lines on stderr and ``tracker`` copies
    the curves to TensorBoard or MLflow (``corl_bench.progress``, ``corl_bench.tracking``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = checkpoints.config_digest(
        config, sequence.name, seed, dataset_ids, device, task_agnostic
    )
    checkpoint = _read_checkpoint(out_dir, digest) if resume else None
    if checkpoint is None and (out_dir / "log.txt").exists():
        (out_dir / "log.txt").unlink()
    log = RunLog(out_dir / "log.txt", append=checkpoint is not None)
    configure_torch(device)
    memory_scope = reset_peak_memory()  # this run's peak, not an earlier job's in the same process
    seed_everything(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    write_yaml(
        out_dir / "config.yaml",
        {
            **config,
            "sequence": sequence.name,
            "seed": seed,
            "task_agnostic": task_agnostic,
            "datasets": dataset_ids,
        },
    )
    write_json(out_dir / "env.json", environment_record(device, dataset_ids))
    write_json(
        out_dir / "status.json", {"status": "running", "pid": os.getpid(), "host": platform.node()}
    )

    method = create_method(config, sequence, seed, device)
    if task_agnostic and method.needs_task_id:
        raise UsageError(
            f"method '{method_name}' needs the task id at evaluation; it cannot run --task-agnostic"
        )
    config["method"]["reference"] = method.reference
    write_yaml(
        out_dir / "config.yaml",
        {
            **config,
            "sequence": sequence.name,
            "seed": seed,
            "task_agnostic": task_agnostic,
            "datasets": dataset_ids,
        },
    )
    run = config["run"]
    evaluator = Evaluator(
        sequence,
        run["eval_episodes"],
        run["num_envs"],
        seed,
        task_agnostic,
        asynchronous=bool(run.get("async_envs", False)),
        progress=progress,
        reference_scores=run.get("reference_scores"),
    )
    count = len(sequence.tasks)
    last = np.full((count, count), np.nan)
    best = np.full((count, count), np.nan)
    curves: list[dict] = []
    wall_per_task: list[float] = []
    train_seconds = 0.0
    global_step = 0

    # run.eval_unseen false: tasks after the current one are not evaluated (R's upper triangle
    # stays nan); no metric reads it (AP, forgetting, BWT: R[k, i] for k >= i; FWT: task i's
    # curve in its own phase), and it is most of the evaluation time at the quick preset
    eval_unseen = bool(run.get("eval_unseen", True))
    monitor = _monitor(method_name, sequence, seed, out_dir, run, log, log_lines, tracker)

    def evaluate(phase: int, step_in_task: int) -> np.ndarray:
        with guarded(set()):  # evaluation reads no dataset
            scores = evaluator.evaluate(method, None if eval_unseen else phase + 1)
        for j, result in enumerate(scores):
            curves.append(
                {
                    "phase": phase,
                    "step_in_task": step_in_task,
                    "global_step": global_step,
                    "eval_task": j,
                    "score": result.score,
                    "mean_return": result.mean_return,
                    "episodes": result.episodes,
                    "normalized": result.normalized,
                }
            )
        log(
            f"eval phase={phase} step={step_in_task} scores="
            + " ".join(f"{r.score:.3f}" for r in scores)
        )
        monitor.evaluated(
            phase,
            sequence.tasks[phase].name,
            step_in_task,
            global_step,
            {sequence.tasks[j].name: r.score for j, r in enumerate(scores)},
        )
        row = np.full(count, np.nan)
        row[: len(scores)] = [r.score for r in scores]
        return row

    first = 0
    if checkpoint is not None:  # continue after the last finished task, as if never stopped
        method.load_state_dict(checkpoint["method"])
        progress_state = checkpoint["progress"]
        last, best = progress_state["last"], progress_state["best"]
        curves, wall_per_task = progress_state["curves"], progress_state["wall_per_task"]
        train_seconds, global_step = progress_state["train_seconds"], progress_state["global_step"]
        set_global_rng_state(checkpoint["rng"])
        first = checkpoint["task_index"] + 1
        log(f"resumed after task {checkpoint['task_index']}")
    bar = tqdm(
        total=count * int(run["steps_per_task"]),
        initial=first * int(run["steps_per_task"]),
        desc=f"{method_name} seed{seed}",
        unit="step",
        disable=not progress,
        leave=False,
    )
    where = {"task_index": first, "step_in_task": 0}  # where a failure happened, for its status
    monitor.job_started(first, config)
    try:
        for i, task in enumerate(sequence.tasks):
            if i < first:
                continue
            where.update(task_index=i, task=task.name, step_in_task=0)
            started = time.perf_counter()
            handle = open_handle(method, sequence, i, datasets)
            allowed = (
                set(dataset_ids.values()) if method.needs_all_data else {dataset_ids[task.name]}
            )
            log(f"task {i} {task.name}: begin ({sum(handle.sizes())} transitions)")
            best_row = np.full(
                count, np.nan
            )  # fmax keeps a score over nan, nan where nothing was evaluated
            with guarded(allowed):
                steps = method.begin_task(task, handle)
                chunk = int(run["eval_every"]) or steps
                done = 0
                while done < steps:
                    todo = min(chunk, steps - done)
                    tick = time.perf_counter()
                    where["step_in_task"] = done
                    losses = method.train_steps(todo)
                    diverged = {k: v for k, v in losses.items() if not np.isfinite(v)}
                    if diverged:
                        raise NonFiniteLoss(
                            f"non-finite training loss {diverged} on task {i} ({task.name}) "
                            f"in steps {done + 1}-{done + todo}",
                            step=todo,
                        )
                    train_seconds += time.perf_counter() - tick
                    done += todo
                    global_step += todo
                    bar.update(todo)
                    monitor.trained(global_step, losses)
                    log(
                        f"task {i} step {done}/{steps} "
                        + " ".join(f"{k}={v:.5f}" for k, v in losses.items())
                    )
                    if done < steps:
                        best_row = np.fmax(best_row, evaluate(i, done))
                method.end_task()
            handle.revoke()
            scores = evaluate(i, steps)
            last[i] = scores
            best[i] = np.fmax(best_row, scores)
            wall_per_task.append(round(time.perf_counter() - started, 3))
            _checkpoint(
                out_dir,
                method,
                i,
                {
                    "last": last,
                    "best": best,
                    "curves": curves,
                    "wall_per_task": wall_per_task,
                    "train_seconds": train_seconds,
                    "global_step": global_step,
                },
                digest,
            )
            if on_task_end is not None:  # e.g. a tuning trial's pruner
                on_task_end(i, last)
            log(f"task {i} {task.name}: done in {wall_per_task[-1]:.1f}s")
            monitor.task_done(
                i,
                task.name,
                wall_per_task[-1],
                global_step,
                {sequence.tasks[j].name: float(s) for j, s in enumerate(scores) if np.isfinite(s)},
            )
    except BaseException as err:
        if isinstance(err, NonFiniteLoss) and err.step is not None:  # the update that diverged
            where["step_in_task"] += err.step
        if isinstance(err, Exception):
            err.corl_where = dict(where)  # read by the experiment's failure record
        monitor.job_ended(f"failed ({type(err).__name__}) at task {where['task_index'] + 1}")
        raise
    finally:
        bar.close()
        evaluator.close()

    names = sequence.task_names
    atomic_write_text(out_dir / "matrix.csv", matrix_to_csv(last, best, names))
    atomic_write_text(out_dir / "curves.csv", curves_to_csv(curves))
    timings = {
        "wall_time_per_task_s": wall_per_task,
        "wall_time_s": round(sum(wall_per_task), 3),
        "train_seconds": round(train_seconds, 3),
        "eval_seconds": round(evaluator.seconds, 3),
        "eval_env_steps": evaluator.env_steps,
        "eval_env_steps_per_second": round(evaluator.steps_per_second, 1),
        "peak_rss_mb": round(peak_rss_mb(memory_scope), 1),
        "peak_rss_scope": memory_scope,
        "peak_gpu_mb": None if peak_gpu_mb() is None else round(peak_gpu_mb(), 1),
        "footprint": method.footprint().to_dict(),
    }
    write_json(out_dir / "compute.json", timings)
    write_json(out_dir / "status.json", {"status": "finished"})
    monitor.job_ended("finished")
    return RunOutcome(method_name, seed, out_dir, "finished", last=last, timings=timings)


def _monitor(
    method_name: str,
    sequence: SequenceSpec,
    seed: int,
    out_dir: Path,
    run: dict,
    log: RunLog,
    log_lines: bool,
    tracker: str | None,
) -> JobMonitor:
    """The job's observer: plain stderr lines and/or a tracker (``out_dir`` is
    ``<experiment>/<sequence>/<method>/seed<k>``, the tracker writes under ``<experiment>``)."""
    from corl_bench.tracking import Tracker

    label = out_dir.parent.name
    backend = None
    if tracker is not None:
        backend = Tracker(tracker, out_dir.parent.parent.parent, sequence.name, label, seed, log)
    return JobMonitor(
        f"{label} seed{seed}",
        len(sequence.tasks),
        int(run["steps_per_task"]),
        ProgressLog() if log_lines else None,
        backend,
    )


def open_handle(method: Method, sequence: SequenceSpec, phase: int, datasets) -> TaskData:
    """The data handle of phase ``phase``: its task's dataset, or every task's for a method
    that needs all data."""
    if method.needs_all_data:
        return TaskData(list(sequence.tasks), [datasets[t.name] for t in sequence.tasks], phase)
    task = sequence.tasks[phase]
    return TaskData([task], [datasets[task.name]], phase)


def _checkpoint(
    out_dir: Path, method: Method, task_index: int, progress_state: dict, digest: str
) -> None:
    """Everything a resume needs after the last finished task: the method, the results so
    far and every random generator, written atomically (a kill leaves the previous one)."""
    checkpoints.save(
        checkpoints.checkpoint_path(out_dir),
        {
            "task_index": task_index,
            "method": method.state_dict(),
            "progress": progress_state,
            "rng": global_rng_state(),
            "config_digest": digest,
        },
    )


def _read_checkpoint(out_dir: Path, digest: str) -> dict | None:
    path = checkpoints.checkpoint_path(out_dir)
    if not path.exists():
        return None
    return checkpoints.load_run_checkpoint(path, digest)


def load_datasets(
    sequence: SequenceSpec, dataset_ids: dict[str, str], drop_nonfinite: bool = False
) -> dict[str, OfflineDataset]:
    """Each distinct task's data, validated and checked against the task's spaces."""
    tasks = {task.name: task for task in sequence.tasks}
    return {
        name: load_source(source, tasks[name], drop_nonfinite)
        for name, source in dataset_ids.items()
    }
