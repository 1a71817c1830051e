"""Long work visible without a terminal, and the experiment trackers.

- On a stderr that is not a TTY a run writes one plain line per job start and end, per
  finished task and per evaluation; ``--quiet`` silences them; the rate limit drops lines
  that come too soon (checked with an injected clock).
- ``--tracker``: what a backend records (the config, the losses, every evaluation's
  scores, at the job's global step) matches the harness's own files; a backend that fails
  leaves the results byte for byte as a run without tracker; the real TensorBoard backend
  runs where its package is installed.
"""

from __future__ import annotations

import csv
import io
import re

import pytest
import yaml

from corl_bench import progress, tracking
from corl_bench.cli import main

ARGS = [
    "--seq",
    "cw3",
    "--preset",
    "smoke",
    "--no-progress",
    "--device",
    "cpu",
    "--methods",
    "finetune",
]
RESULT_FILES = ("matrix.csv", "curves.csv")


def _curves(out):
    with open(out / "cw3" / "finetune" / "seed0" / "curves.csv") as handle:
        return list(csv.DictReader(handle))


class _Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_the_rate_limit_drops_lines_that_come_too_soon_but_never_start_and_end_lines():
    clock, stream = _Clock(), io.StringIO()
    log = progress.ProgressLog(stream, interval=5.0, clock=clock)
    written = []
    for now, always in [
        (0.0, False),
        (1.0, False),
        (4.9, False),
        (5.0, False),
        (6.0, True),
        (7.0, False),
        (10.9, False),
        (11.0, False),
    ]:
        clock.now = now
        written.append(log.line(f"at {now}", always=always))
    assert written == [True, False, False, True, True, False, False, True]
    assert log.dropped == 4
    lines = stream.getvalue().splitlines()
    assert [line.split("] ", 1)[1] for line in lines] == ["at 0.0", "at 5.0", "at 6.0", "at 11.0"]
    assert all(re.match(r"^\[corl-bench \d\d:\d\d:\d\d\] ", line) for line in lines)


def test_the_eta_scales_the_elapsed_time_by_the_steps_left():
    clock, stream = _Clock(), io.StringIO()
    monitor = progress.JobMonitor(
        "bc seed0",
        total_tasks=3,
        steps_per_task=100,
        log=progress.ProgressLog(stream, interval=0.0, clock=clock),
        clock=clock,
    )
    monitor.job_started(0, {})
    clock.now = 60.0  # 100 of 300 steps in a minute: two minutes left
    monitor.evaluated(0, "hammer", 100, 100, {"hammer": 0.5, "push": 0.25})
    line = stream.getvalue().splitlines()[-1]
    assert "bc seed0 eval task 1/3 hammer step 100/100 mean=0.375 elapsed 1m00s eta 2m00s" in line
    assert progress.format_duration(3725) == "1h02m" and progress.format_duration(7.4) == "7s"
    clock.now = 120.0  # the task's end line carries the same tail, and the task's own time
    monitor.task_done(1, "push", 60.0, 200, {"hammer": 0.5, "push": 0.75})
    line = stream.getvalue().splitlines()[-1]
    assert line.endswith(
        "bc seed0 done task 2/3 push step 100/100 in 1m00s mean=0.625 elapsed 2m00s eta 1m00s"
    )


def test_a_run_whose_stderr_is_no_terminal_logs_each_job_task_and_evaluation(
    tmp_path, capsys, monkeypatch, cw3_smoke_data
):
    monkeypatch.setattr(progress, "DEFAULT_INTERVAL_S", 0.0)  # every line, to count them
    out = tmp_path / "exp"
    assert main(["run", *ARGS, "--out", str(out)]) == 0
    lines = [
        line for line in capsys.readouterr().err.splitlines() if line.startswith("[corl-bench ")
    ]
    assert len([line for line in lines if "finetune seed0 start:" in line]) == 1
    assert len([line for line in lines if "finetune seed0 end: finished" in line]) == 1
    evaluations = {(row["phase"], row["step_in_task"]) for row in _curves(out)}
    assert len([line for line in lines if " eval task " in line]) == len(evaluations)
    done = [line for line in lines if " done task " in line]
    assert [re.search(r"task (\d)/3", line)[1] for line in done] == ["1", "2", "3"]
    assert all(" elapsed " in line and " eta " in line for line in done)


def test_the_set_up_logs_each_dataset_it_builds(tmp_path, capsys, cw3_smoke_data):
    """The data build before the first job is long work too (minutes on d4rl-m): each dataset
    built gets a line before and after, and they come before the first job's start line."""
    out = tmp_path / "exp"
    # one episode per task: datasets no other test built, so this run builds all three
    assert main(["run", *ARGS, "--out", str(out), "--set", "run.dataset_episodes=1"]) == 0
    lines = [
        line for line in capsys.readouterr().err.splitlines() if line.startswith("[corl-bench ")
    ]
    builds = [line for line in lines if "] data build " in line]
    built = [line for line in lines if "] data built " in line]
    assert [re.search(r"\((\d)/3\)", line)[1] for line in builds] == ["1", "2", "3"], lines
    assert all("-1ep-" in line for line in builds) and len(built) == 3
    assert max(map(lines.index, built)) < lines.index(
        next(line for line in lines if "finetune seed0 start:" in line)
    )


def test_data_build_logs_each_dataset_it_builds_and_quiet_silences_it(capsys, cw3_smoke_data):
    """``corl-bench data build`` in a batch job is minutes of work too: a line before and
    after each build, as run's set-up writes them; ``--quiet`` silences them."""
    build = ["data", "build", "--seq", "cw3", "--episodes", "1", "--force"]
    assert main(build) == 0
    lines = [
        line for line in capsys.readouterr().err.splitlines() if line.startswith("[corl-bench ")
    ]
    starts = [line for line in lines if "] data build " in line]
    assert [re.search(r"\((\d)/3\)", line)[1] for line in starts] == ["1", "2", "3"], lines
    assert len([line for line in lines if "] data built " in line]) == 3, lines
    assert main([*build, "--quiet"]) == 0
    assert "[corl-bench " not in capsys.readouterr().err


def test_quiet_silences_the_log_lines(tmp_path, capsys, monkeypatch, cw3_smoke_data):
    monkeypatch.setattr(progress, "DEFAULT_INTERVAL_S", 0.0)
    assert main(["run", *ARGS, "--out", str(tmp_path / "exp"), "--quiet"]) == 0
    assert "[corl-bench " not in capsys.readouterr().err


class _Recorder:
    """A tracker backend that keeps what it is given."""

    requires = None
    runs: list = []

    def __init__(self, root, sequence, method, seed):
        self.record = {
            "root": root,
            "sequence": sequence,
            "method": method,
            "seed": seed,
            "config": None,
            "scalars": [],
            "closed": False,
        }
        _Recorder.runs.append(self.record)

    def config(self, config):
        self.record["config"] = config

    def scalar(self, tag, value, step):
        self.record["scalars"].append((tag, value, step))

    def close(self):
        self.record["closed"] = True


class _Broken(_Recorder):
    def scalar(self, tag, value, step):
        raise OSError("No space left on device")


@pytest.fixture(scope="module")
def untracked(tmp_path_factory, cw3_smoke_data):
    out = tmp_path_factory.mktemp("untracked") / "exp"
    assert main(["run", *ARGS, "--out", str(out), "--quiet"]) == 0
    return out


def test_the_tracker_records_the_config_losses_and_every_evaluation(
    tmp_path, monkeypatch, untracked
):
    monkeypatch.setitem(tracking.BACKENDS, "tensorboard", _Recorder)
    _Recorder.runs = []
    out = tmp_path / "exp"
    assert main(["run", *ARGS, "--out", str(out), "--quiet", "--tracker", "tensorboard"]) == 0
    (record,) = _Recorder.runs
    assert (record["root"], record["sequence"], record["method"], record["seed"]) == (
        out,
        "cw3",
        "finetune",
        0,
    )
    assert record["closed"]
    saved = yaml.safe_load((out / "cw3" / "finetune" / "seed0" / "config.yaml").read_text())
    assert {k: v for k, v in saved.items() if k in record["config"]} == record["config"]
    evals = {
        (tag.removeprefix("eval/"), step): value
        for tag, value, step in record["scalars"]
        if tag.startswith("eval/") and tag != "eval/mean"
    }
    rows = _curves(out)
    names = ["hammer-v3", "push-wall-v3", "faucet-close-v3"]
    assert evals == {
        (names[int(r["eval_task"])], int(r["global_step"])): pytest.approx(float(r["score"]))
        for r in rows
    }
    losses = [step for tag, _, step in record["scalars"] if tag == "train/loss"]
    assert losses == sorted(losses) and losses[-1] == max(int(r["global_step"]) for r in rows)
    for name in RESULT_FILES:  # the harness's own record is the same as without a tracker
        assert (out / "cw3" / "finetune" / "seed0" / name).read_bytes() == (
            untracked / "cw3" / "finetune" / "seed0" / name
        ).read_bytes()


def test_a_failing_tracker_is_reported_once_and_leaves_the_results_as_without_it(
    tmp_path, monkeypatch, capsys, untracked
):
    monkeypatch.setitem(tracking.BACKENDS, "mlflow", _Broken)
    out = tmp_path / "exp"
    assert main(["run", *ARGS, "--out", str(out), "--quiet", "--tracker", "mlflow"]) == 0
    warnings = [
        line for line in capsys.readouterr().err.splitlines() if "tracker mlflow failed" in line
    ]
    assert len(warnings) == 1 and "No space left on device" in warnings[0]
    assert "tracker mlflow failed" in (out / "cw3" / "finetune" / "seed0" / "log.txt").read_text()
    for name in RESULT_FILES:
        assert (out / "cw3" / "finetune" / "seed0" / name).read_bytes() == (
            untracked / "cw3" / "finetune" / "seed0" / name
        ).read_bytes()


def test_a_tracker_whose_package_is_missing_is_a_usage_error(tmp_path, monkeypatch, capsys):
    class _Needs(_Recorder):
        requires = "corl_bench_no_such_package"

    monkeypatch.setitem(tracking.BACKENDS, "mlflow", _Needs)
    assert main(["run", *ARGS, "--out", str(tmp_path / "exp"), "--tracker", "mlflow"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "corl-bench: error: --tracker mlflow needs the 'corl_bench_no_such_package' package, an "
        "optional extra: pip install 'corl-bench[mlflow]'"
    ]
    assert not (tmp_path / "exp").exists()


def test_the_tensorboard_backend_writes_event_files_tensorboard_reads(tmp_path, cw3_smoke_data):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "exp"
    assert main(["run", *ARGS, "--out", str(out), "--quiet", "--tracker", "tensorboard"]) == 0
    events = EventAccumulator(str(out / "tensorboard" / "cw3" / "finetune" / "seed0"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/loss", "eval/mean", "eval/hammer-v3"} <= tags
    rows = [r for r in _curves(out) if r["eval_task"] == "0"]
    recorded = {e.step: e.value for e in events.Scalars("eval/hammer-v3")}
    assert recorded == {
        int(r["global_step"]): pytest.approx(float(r["score"]), abs=1e-6) for r in rows
    }
