"""Executors: where the (method, sequence, seed) jobs of an experiment run.

One interface, ``Executor.run(jobs, context) -> [RunOutcome]`` (in the jobs' order):

- ``InProcessExecutor`` (default): one job after the other in this process.
- ``ProcessExecutor(n)`` (``--jobs N``): up to N jobs at once, each in its own fresh
  ``spawn`` process (no state shared with the parent or with other jobs, and a per-job peak
  memory that means something), each with ``CORL_BENCH_THREADS`` torch threads (default 1).
- ``RayExecutor(address)`` (``--executor ray``): one Ray task per job (1 CPU each) on a
  local Ray instance or an existing cluster (``--address``); the results directory must be
  on a filesystem every node writes to. Ray is an optional extra, imported only here.

Each job's result depends only on its (config, seed, datasets), so every executor gives
the same files byte for byte. A job that raises, whose training loss is not finite, or
whose process dies is recorded as failed in its ``status.json`` (reason, task, step); the
other jobs go on.
"""

from __future__ import annotations

import os
import re
import signal
import traceback
from dataclasses import dataclass
from pathlib import Path

from corl_bench.errors import NonFiniteLoss, UsageError
from corl_bench.protocol.driver import RunOutcome
from corl_bench.results import write_json
from corl_bench.threads import THREADS_ENV, set_torch_threads, torch_threads


@dataclass
class Job:
    """One (method, seed) run of an experiment; picklable, so it can go to a worker."""

    method: str
    seed: int
    path: Path
    config: dict


@dataclass
class JobContext:
    """What every job of an experiment shares."""

    sequence: str
    dataset_ids: dict[str, str]
    device: str = "cpu"
    task_agnostic: bool = False
    resume: bool = False
    progress: bool = False
    log_lines: bool = False  # plain progress lines on stderr (corl_bench.progress)
    tracker: str | None = None  # tensorboard | mlflow (corl_bench.tracking)


def run_job(job: Job, context: JobContext, datasets=None, on_task_end=None) -> RunOutcome:
    """Run one job; any failure becomes a ``failed`` outcome and status file, never an
    exception (a ``KeyboardInterrupt`` still stops everything)."""
    from corl_bench.protocol.driver import run_method
    from corl_bench.sequences import get_sequence

    sequence = get_sequence(context.sequence)
    try:
        if datasets is None:
            datasets = _worker_datasets(
                sequence,
                context.dataset_ids,
                bool(job.config.get("data", {}).get("drop_nonfinite")),
            )
        return run_method(
            job.method,
            sequence,
            job.seed,
            job.config,
            datasets,
            context.dataset_ids,
            job.path,
            context.device,
            context.task_agnostic,
            context.progress,
            resume=context.resume,
            on_task_end=on_task_end,
            log_lines=context.log_lines,
            tracker=context.tracker,
        )
    except Exception as err:  # one failing job never loses another job's results
        kind = "non-finite loss" if isinstance(err, NonFiniteLoss) else "exception"
        if isinstance(err, UsageError):
            kind = "usage error"
        return record_failure(
            job,
            f"{type(err).__name__}: {err}",
            kind,
            getattr(err, "corl_where", None),
            traceback.format_exc(),
        )


_DATASETS: dict = {}


def _worker_datasets(sequence, dataset_ids: dict[str, str], drop_nonfinite: bool = False):
    """A worker process loads each distinct dataset once, however many jobs it runs."""
    from corl_bench.protocol.driver import load_datasets

    key = (sequence.name, tuple(sorted(dataset_ids.items())), drop_nonfinite)
    if key not in _DATASETS:
        _DATASETS.clear()
        _DATASETS[key] = load_datasets(sequence, dataset_ids, drop_nonfinite)
    return _DATASETS[key]


def record_failure(
    job: Job, reason: str, kind: str, where: dict | None = None, trace: str | None = None
) -> RunOutcome:
    """Write the job's ``status.json`` as failed, with where it was (task, step)."""
    where = dict(where) if where else last_position(job.path)
    status = {"status": "failed", "kind": kind, "reason": reason, **where}
    if trace:
        status["traceback"] = trace
    write_json(Path(job.path) / "status.json", status)
    return RunOutcome(
        job.method,
        job.seed,
        Path(job.path),
        "failed",
        reason=reason,
        timings={"failure": {k: v for k, v in status.items() if k != "traceback"}},
    )


_STEP_LINE = re.compile(r"^task (\d+) step (\d+)/\d+")
_BEGIN_LINE = re.compile(r"^task (\d+) (\S+): begin")
_DONE_LINE = re.compile(r"^task (\d+) (\S+): done")


def last_position(path: Path) -> dict:
    """Where a job that died without a word was, from its log: the task it was in and the
    last step it logged (the log has a line per chunk)."""
    log = Path(path) / "log.txt"
    where: dict = {}
    if not log.exists():
        return where
    for line in log.read_text(errors="replace").splitlines():
        if match := _BEGIN_LINE.match(line):
            where = {"task_index": int(match[1]), "task": match[2], "step_in_task": 0}
        elif (match := _STEP_LINE.match(line)) and where:
            where["step_in_task"] = int(match[2])
        elif (match := _DONE_LINE.match(line)) and where:
            where = {"task_index": int(match[1]) + 1, "step_in_task": 0, "after_task": match[2]}
    return where


class Executor:
    name = "executor"
    workers = 1  # local processes at once; the run's set-up builds its datasets as many at once

    def run(
        self, jobs: list[Job], context: JobContext, datasets=None, on_task_end=None
    ) -> list[RunOutcome]:
        raise NotImplementedError


class InProcessExecutor(Executor):
    name = "in-process"

    def run(self, jobs, context, datasets=None, on_task_end=None):
        return [run_job(job, context, datasets, on_task_end) for job in jobs]


def worker_threads() -> int:
    """Torch threads per worker (``corl_bench.threads``: ``CORL_BENCH_THREADS``, else 1)."""
    return torch_threads()


def exit_with_parent(parent: int) -> None:
    """A worker whose command was killed (``kill -9`` leaves its children running) stops
    too, so that a ``--resume`` never races an orphan writing the same files (a job's, or a
    dataset being built: ``corl_bench.data.builders.build_missing``)."""
    import threading
    import time

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(70)

    threading.Thread(target=watch, name="corl-bench-parent-watch", daemon=True).start()


def _worker_main(job: Job, context: JobContext, threads: int, connection, parent: int) -> None:
    """Entry point of a spawned job process: run the job, send its outcome back."""
    exit_with_parent(parent)
    os.environ[THREADS_ENV] = str(threads)
    set_torch_threads(threads, interop=True)
    outcome = run_job(job, context)
    connection.send(outcome)
    connection.close()


def _exit_reason(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"worker process killed by {name} (exit code {exitcode})"
    return f"worker process exited with code {exitcode} without a result"


class ProcessExecutor(Executor):
    """Up to ``workers`` jobs at once, one fresh spawn process per job. A process that dies
    (killed, out of memory, a crash in native code) fails its own job only."""

    name = "process"

    def __init__(self, workers: int):
        if workers < 1:
            raise UsageError(f"--jobs must be at least 1, got {workers}")
        self.workers = workers

    def run(self, jobs, context, datasets=None, on_task_end=None):
        import multiprocessing
        from multiprocessing.connection import wait

        if on_task_end is not None:
            raise ValueError("a per-task callback needs the in-process executor")
        spawn = multiprocessing.get_context("spawn")
        threads = worker_threads()
        outcomes: list[RunOutcome | None] = [None] * len(jobs)
        pending = list(range(len(jobs)))
        running: dict[int, tuple] = {}  # job index -> (process, connection)
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    index = pending.pop(0)
                    receiver, sender = spawn.Pipe(duplex=False)
                    process = spawn.Process(
                        target=_worker_main,
                        args=(jobs[index], context, threads, sender, os.getpid()),
                        name=f"corl-bench-{jobs[index].method}-seed{jobs[index].seed}",
                    )
                    process.start()
                    sender.close()  # the child holds the only writing end: EOF when it dies
                    running[index] = (process, receiver)
                ready = wait(
                    [c for _, c in running.values()] + [p.sentinel for p, _ in running.values()]
                )
                for index, (process, receiver) in list(running.items()):
                    if receiver in ready and outcomes[index] is None:
                        try:
                            outcomes[index] = receiver.recv()
                        except (EOFError, OSError):
                            pass  # died before sending: handled once the process is reaped
                    if process.sentinel in ready or (
                        outcomes[index] is not None and not process.is_alive()
                    ):
                        process.join()
                        receiver.close()
                        if outcomes[index] is None:
                            outcomes[index] = record_failure(
                                jobs[index], _exit_reason(process.exitcode), "killed"
                            )
                        del running[index]
        finally:
            for process, receiver in running.values():  # interrupted: leave no orphan behind
                process.terminate()
                process.join(timeout=10)
                receiver.close()
        return outcomes


def _ray_job(job: Job, context: JobContext) -> RunOutcome:
    os.environ.setdefault(THREADS_ENV, "1")
    return run_job(job, context)


class RayExecutor(Executor):
    """One Ray task per job (1 CPU each, no retries: a retry would hide the failure).
    ``address``: None starts a local Ray instance for this command; ``auto`` or
    ``ray://HOST:10001`` / ``HOST:6379`` joins an existing cluster."""

    name = "ray"

    def __init__(self, address: str | None = None):
        try:
            import ray  # noqa: F401 - the optional extra
        except ImportError as err:
            raise UsageError(
                "--executor ray needs Ray, an optional extra: pip install 'corl-bench[ray]'"
            ) from err
        self.address = address

    def run(self, jobs, context, datasets=None, on_task_end=None):
        import ray

        if on_task_end is not None:
            raise ValueError("a per-task callback needs the in-process executor")
        started = not ray.is_initialized()
        if started:
            try:
                ray.init(
                    address=self.address,
                    include_dashboard=False,
                    log_to_driver=False,
                    runtime_env={"env_vars": _forwarded_env()},
                )
            except (ConnectionError, ValueError, RuntimeError) as err:
                raise UsageError(
                    f"cannot reach the Ray cluster at {self.address or 'a new local instance'}: "
                    f"{str(err).splitlines()[0] if str(err) else type(err).__name__}"
                ) from err
        try:
            remote = ray.remote(num_cpus=1, max_retries=0)(_ray_job)
            refs = [remote.remote(job, context) for job in jobs]
            outcomes = []
            for job, ref in zip(jobs, refs):
                try:
                    outcomes.append(ray.get(ref))
                except ray.exceptions.RayError as err:  # the worker died, or the node
                    first = str(err).splitlines()[0] if str(err) else ""
                    reason = f"ray worker failed: {type(err).__name__}: {first}"
                    outcomes.append(record_failure(job, reason.rstrip(": "), "killed"))
            return outcomes
        finally:
            if started:
                ray.shutdown()


def _forwarded_env() -> dict[str, str]:
    """The variables that decide where data and code are found, for Ray's workers."""
    names = (
        THREADS_ENV,
        "CORL_BENCH_DATA",
        "CORL_BENCH_HOME",
        "MINARI_DATASETS_PATH",
        "PYTHONPATH",
        "OMP_NUM_THREADS",
    )
    return {name: os.environ[name] for name in names if name in os.environ}


def make_executor(kind: str = "in-process", jobs: int = 1, address: str | None = None) -> Executor:
    """``--executor`` / ``--jobs`` / ``--address`` -> an executor (usage errors up front)."""
    if jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    if address is not None and kind != "ray":
        raise UsageError("--address is for --executor ray")
    if kind == "ray":
        if jobs != 1:
            raise UsageError(
                "--jobs is for the local executor; Ray schedules one task per job on its CPUs"
            )
        return RayExecutor(address)
    if kind in ("local", "in-process", "process"):
        return ProcessExecutor(jobs) if jobs > 1 else InProcessExecutor()
    from corl_bench.errors import unknown_choice

    raise unknown_choice("executor", kind, ["local", "ray"])
