"""A run killed with SIGKILL mid-way and resumed equals an uninterrupted run, byte for byte."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

# one evaluation episode on one env, at each task's end only: the resume restores what was
# evaluated, whatever its size (the checkpoints are per task, so a mid-task point adds nothing
# the end-of-task one does not show; an evaluation is most of a smoke run's time)
ARGS = [
    "--seq",
    "cw3",
    "--preset",
    "smoke",
    "--seeds",
    "0",
    "--no-progress",
    "--device",
    "cpu",
    "--set",
    "run.steps_per_task=150",
    "--set",
    "run.eval_every=0",
    "--set",
    "run.eval_episodes=1",
    "--set",
    "run.num_envs=1",
]


def _run_here(out, methods, *extra):
    """The same command in this process (the kill needs a process of its own, the
    uninterrupted and the resumed run do not)."""
    from corl_bench.cli import main

    assert main(["run", "--methods", methods, "--out", str(out), *ARGS, *extra]) == 0


def _run(out, methods, *extra, wait=True):
    command = [
        sys.executable,
        "-m",
        "corl_bench.cli",
        "run",
        "--methods",
        methods,
        "--out",
        str(out),
        *ARGS,
        *extra,
    ]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=os.environ.copy()
    )
    if wait:
        _, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, stderr.decode()
    return process


@pytest.mark.parametrize("method", ["finetune", "replay-bc"])
def test_resume_after_sigkill_matches_an_uninterrupted_run(tmp_path, cw3_smoke_data, method):
    _run_here(tmp_path / "whole", method)
    killed = _run(tmp_path / "killed", method, wait=False)
    checkpoint = tmp_path / "killed" / "cw3" / method / "seed0" / "checkpoints" / "last.pt"
    deadline = time.time() + 240
    while not checkpoint.exists() and time.time() < deadline and killed.poll() is None:
        time.sleep(0.02)
    killed.send_signal(signal.SIGKILL)  # after the first task's checkpoint, before the end
    killed.wait(timeout=30)
    run = tmp_path / "killed" / "cw3" / method / "seed0"
    assert not (run / "matrix.csv").exists(), "the run finished before it could be killed"
    _run_here(tmp_path / "killed", method, "--resume")
    whole = tmp_path / "whole" / "cw3" / method / "seed0"
    assert (run / "matrix.csv").read_bytes() == (whole / "matrix.csv").read_bytes()
    assert (run / "curves.csv").read_bytes() == (whole / "curves.csv").read_bytes()
    assert "resumed after task" in (run / "log.txt").read_text()


def _smoke_finetune(out, *extra) -> int:
    """``corl-bench run`` of finetune on cw3 at smoke, seed 0, in this process: its exit code."""
    from corl_bench.cli import main

    args = "--methods finetune --seq cw3 --preset smoke --seeds 0 --no-progress --device cpu"
    return main(["run", *args.split(), "--out", str(out), *extra])


@pytest.fixture(scope="module")
def whole(tmp_path_factory, cw3_smoke_data):

    out = tmp_path_factory.mktemp("whole") / "exp"
    assert _smoke_finetune(out) == 0
    return out


@pytest.mark.parametrize("moment", ["before-the-first-checkpoint", "after-the-last-checkpoint"])
def test_resume_after_a_kill_at_either_end_matches(tmp_path, whole, moment):
    """The two moments a mid-run kill does not reach: nothing to continue (the job starts
    over), and every task done but the final files not written (they are written from the
    checkpoint)."""
    import json
    import shutil

    out = tmp_path / "exp"
    shutil.copytree(whole, out)
    run = out / "cw3" / "finetune" / "seed0"
    for name in ("matrix.csv", "curves.csv", "compute.json"):
        (run / name).unlink()
    (run / "status.json").write_text(json.dumps({"status": "running"}))
    if moment == "before-the-first-checkpoint":
        shutil.rmtree(run / "checkpoints")
        (run / "log.txt").write_text("task 0 hammer-v3: begin (800 transitions)\n")
    assert _smoke_finetune(out, "--resume") == 0
    for name in ("matrix.csv", "curves.csv"):
        assert (run / name).read_bytes() == (
            whole / "cw3" / "finetune" / "seed0" / name
        ).read_bytes()
    assert json.loads((run / "status.json").read_text())["status"] == "finished"


def test_result_neutral_keys_leave_the_checkpoint_digest_unchanged(cw3):
    """A resume may switch run.async_envs (tested byte-identical both ways), and a run
    checkpointed before that key existed still resumes; any key that changes results
    (here the learning rate) still refuses the checkpoint."""
    from corl_bench.checkpoint import config_digest
    from corl_bench.config import resolve_config

    def digest(*assignments):
        config = resolve_config("finetune", cw3, "smoke", list(assignments))
        return config_digest(config, "cw3", 0, {"t": "id"}, "cpu", False)

    before_the_key = resolve_config("finetune", cw3, "smoke")
    del before_the_key["run"]["async_envs"]
    assert (
        digest()
        == digest("run.async_envs=true")
        == config_digest(before_the_key, "cw3", 0, {"t": "id"}, "cpu", False)
    )
    assert digest("learner.lr=5e-4") != digest()
