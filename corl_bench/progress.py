"""Long work made visible where no progress bar shows: plain log lines, and the job monitor.

A run whose stderr is not a terminal (``corl-bench run ... > run.log 2>&1``, a batch job, a
CI log) gets no tqdm bars; instead every job reports, on stderr, one plain line when it
starts and ends, and one per finished task and per evaluation: the job, the task, the step,
the score, the time elapsed and an estimate of the time left::

    [corl-bench 22:14:05] vqcd seed0 eval task 2/3 hopper-medium step 500/1000 mean=0.412 \
elapsed 3m12s eta 6m40s

The set-up before the jobs is logged too, through the same ``ProgressLog``: each dataset
built (``corl_bench.data.builders.ensure_sequence_data``) and a backbone's pre-training
(``corl_bench.pretraining.pretrain``: start, every 500 steps, end).

The per-task and per-evaluation lines are rate-limited to one every ``interval`` seconds (a
smoke run evaluates many times a second; a line that comes too soon is dropped, the next
one carries the newer numbers); job start and end lines are always written, since they
are few and say what finished. ``--quiet`` silences all of it.

``JobMonitor`` is the driver's one observer of a job: it feeds these lines and, with
``--tracker``, the experiment tracker (``corl_bench.tracking``). Neither can change a result.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

DEFAULT_INTERVAL_S = 5.0


def format_duration(seconds: float) -> str:
    """3725 -> '1h02m', 192 -> '3m12s', 7.4 -> '7s'."""
    seconds = max(0, int(round(seconds)))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


class ProgressLog:
    """Plain lines on ``stream``, at most one rate-limited line every ``interval`` seconds
    (``clock`` is injectable for tests). ``always=True`` lines bypass the limit."""

    def __init__(
        self,
        stream: TextIO | None = None,
        interval: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ):
        self.stream = stream
        self.interval = DEFAULT_INTERVAL_S if interval is None else float(interval)
        self.clock = clock
        self.wall = wall
        self._last: float | None = None
        self.dropped = 0

    def line(self, text: str, always: bool = False) -> bool:
        """Write ``text`` (a time stamp before it) unless the limit drops it; True if written."""
        now = self.clock()
        if not always and self._last is not None and now - self._last < self.interval:
            self.dropped += 1
            return False
        self._last = now
        stream = self.stream if self.stream is not None else sys.stderr
        stamp = time.strftime("%H:%M:%S", time.localtime(self.wall()))
        try:
            stream.write(f"[corl-bench {stamp}] {text}\n")
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stderr never stops a run
            return False
        return True


class JobMonitor:
    """What the driver tells about one job: start, losses, evaluations, finished tasks, end.

    ``log`` (a ``ProgressLog``) gets the plain lines, ``tracker`` (``corl_bench.tracking``)
    the curves; either may be None. The ETA is the elapsed time scaled by the steps left
    over the steps done in this invocation (a resumed job counts from where it resumed).
    """

    def __init__(
        self,
        job: str,
        total_tasks: int,
        steps_per_task: int,
        log: ProgressLog | None = None,
        tracker=None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.job = job
        self.total_tasks = int(total_tasks)
        self.steps_per_task = int(steps_per_task)
        self.log = log
        self.tracker = tracker
        self.clock = clock
        self._started = clock()
        self._first_step = 0

    # timing -----------------------------------------------------------------------------
    def _elapsed(self) -> float:
        return self.clock() - self._started

    def _eta(self, global_step: int) -> str:
        total = self.total_tasks * self.steps_per_task
        done = global_step - self._first_step
        if done <= 0 or total <= 0:
            return "?"
        left = max(0, total - global_step)
        return format_duration(self._elapsed() * left / done)

    def _where(self, task_index: int, task: str, step: int) -> str:
        return f"task {task_index + 1}/{self.total_tasks} {task} step {step}/{self.steps_per_task}"

    def _say(self, text: str, always: bool = False) -> None:
        if self.log is not None:
            self.log.line(f"{self.job} {text}", always=always)

    def _say_scores(self, head: str, global_step: int, scores: dict[str, float]) -> float:
        """One rate-limited line: ``head``, the mean of ``scores``, the time elapsed and the
        ETA. Returns the mean (nan for no scores)."""
        values = list(scores.values())
        mean = sum(values) / len(values) if values else float("nan")
        self._say(
            f"{head} mean={mean:.3f} elapsed {format_duration(self._elapsed())} "
            f"eta {self._eta(global_step)}"
        )
        return mean

    # events -----------------------------------------------------------------------------
    def job_started(self, first_task: int, config: dict) -> None:
        self._started = self.clock()
        self._first_step = first_task * self.steps_per_task
        resumed = f" (resumed at task {first_task + 1})" if first_task else ""
        self._say(
            f"start: {self.total_tasks} tasks x {self.steps_per_task} steps{resumed}", always=True
        )
        if self.tracker is not None:
            self.tracker.start(config)

    def trained(self, global_step: int, losses: dict[str, float]) -> None:
        if self.tracker is not None:
            self.tracker.scalars("train", losses, global_step)

    def evaluated(
        self,
        task_index: int,
        task: str,
        step_in_task: int,
        global_step: int,
        scores: dict[str, float],
    ) -> None:
        where = self._where(task_index, task, step_in_task)
        mean = self._say_scores(f"eval {where}", global_step, scores)
        if self.tracker is not None:
            self.tracker.scalars("eval", {**scores, "mean": mean}, global_step)

    def task_done(
        self, task_index: int, task: str, seconds: float, global_step: int, scores: dict[str, float]
    ) -> None:
        where = self._where(task_index, task, self.steps_per_task)
        self._say_scores(f"done {where} in {format_duration(seconds)}", global_step, scores)

    def job_ended(self, status: str) -> None:
        self._say(f"end: {status} after {format_duration(self._elapsed())}", always=True)
        if self.tracker is not None:
            self.tracker.close()
