"""Executors and failure isolation: --jobs N equals a sequential run byte for byte; a job
that raises, diverges (non-finite loss) or whose worker is killed fails alone, with its
reason and step, and the others keep intact results."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from processes import alive as _alive

from corl_bench.cli import main
from corl_bench.errors import UsageError

# one evaluation episode on one env, of the tasks seen so far: byte equality and failure
# isolation do not depend on how much each job evaluates (evaluation is most of its time)
ARGS = [
    "--seq",
    "cw3",
    "--preset",
    "smoke",
    "--no-progress",
    "--device",
    "cpu",
    "--set",
    "run.eval_episodes=1",
    "--set",
    "run.num_envs=1",
    "--set",
    "run.eval_unseen=false",
]
FILES = ("matrix.csv", "curves.csv")


def _cli(*args: str, wait: bool = True) -> subprocess.Popen:
    command = [sys.executable, "-m", "corl_bench.cli", "run", *args, *ARGS]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    if wait:
        process.stdout_text, process.stderr_text = process.communicate(timeout=600)
    return process


def _run(out, method, seed):
    return out / "cw3" / method / f"seed{seed}"


@pytest.fixture(scope="module")
def sequential(tmp_path_factory, cw3_smoke_data):
    """finetune, seeds 0 and 1, one job after the other in this process."""
    out = tmp_path_factory.mktemp("sequential") / "exp"
    assert (
        main(
            [
                "run",
                "--methods",
                "finetune",
                "--seeds",
                "0,1",
                "--out",
                str(out),
                "--jobs",
                "1",
                *ARGS,
            ]
        )
        == 0
    )
    return out


@pytest.mark.subprocess
def test_two_worker_processes_give_the_same_files_as_one_after_the_other(tmp_path, sequential):
    out = tmp_path / "parallel"
    process = _cli("--methods", "finetune", "--seeds", "0,1", "--out", str(out), "--jobs", "2")
    assert process.returncode == 0, process.stderr_text
    for seed in (0, 1):
        for name in FILES:
            assert (_run(out, "finetune", seed) / name).read_bytes() == (
                _run(sequential, "finetune", seed) / name
            ).read_bytes(), (seed, name)
    assert json.loads((out / "experiment.json").read_text())["executor"] == "process"


@pytest.mark.subprocess
def test_a_killed_worker_fails_its_job_only_and_resume_reruns_it(tmp_path, sequential):
    out = tmp_path / "killed"
    process = _cli(
        "--methods", "finetune", "--seeds", "0,1", "--out", str(out), "--jobs", "2", wait=False
    )
    status = _run(out, "finetune", 1) / "status.json"
    deadline = time.time() + 300
    pid = None
    while pid is None and time.time() < deadline and process.poll() is None:
        if status.exists():
            pid = json.loads(status.read_text()).get("pid")
        time.sleep(0.01)
    assert pid, "the seed-1 job never started"
    os.kill(pid, signal.SIGKILL)  # the worker process, not the command
    stdout, stderr = process.communicate(timeout=600)
    assert process.returncode == 1, stderr
    assert "1 of 2 jobs failed" in stdout and "killed by SIGKILL" in stdout
    record = json.loads(status.read_text())
    assert (
        record["status"] == "failed"
        and record["kind"] == "killed"
        and "SIGKILL" in record["reason"]
    )
    for name in FILES:  # the other job's results are intact
        assert (_run(out, "finetune", 0) / name).read_bytes() == (
            _run(sequential, "finetune", 0) / name
        ).read_bytes()
    summary = json.loads((out / "experiment.json").read_text())
    assert summary["failed"] == 1 and [j["status"] for j in summary["jobs"]] == [
        "finished",
        "failed",
    ]
    # --resume keeps the finished job and reruns the killed one, to the same bytes
    again = _cli(
        "--methods", "finetune", "--seeds", "0,1", "--out", str(out), "--jobs", "2", "--resume"
    )
    assert again.returncode == 0, again.stderr_text
    assert "kept (already finished)" in again.stdout_text
    for name in FILES:
        assert (_run(out, "finetune", 1) / name).read_bytes() == (
            _run(sequential, "finetune", 1) / name
        ).read_bytes()
    # the grid's timing: the kept job's wall comes from its compute.json, and the jobs' sum
    # is the serial cost of the whole grid, this invocation's wall only its own share
    summary = json.loads((out / "experiment.json").read_text())
    walls = [
        json.loads((_run(out, "finetune", seed) / "compute.json").read_text())["wall_time_s"]
        for seed in (0, 1)
    ]
    assert [j["wall_time_s"] for j in summary["jobs"]] == walls
    assert summary["job_wall_time_s"] == round(sum(walls), 1)
    assert 0 < summary["setup_s"] < summary["wall_time_s"]


@pytest.mark.subprocess
def test_killing_the_command_stops_its_workers_and_resume_finishes_the_same(tmp_path, sequential):
    out = tmp_path / "orphans"
    process = _cli(
        "--methods", "finetune", "--seeds", "0,1", "--out", str(out), "--jobs", "2", wait=False
    )
    statuses = [_run(out, "finetune", seed) / "status.json" for seed in (0, 1)]
    deadline = time.time() + 300
    pids: list = []
    while len(pids) < 2 and time.time() < deadline and process.poll() is None:
        pids = [json.loads(p.read_text()).get("pid") for p in statuses if p.exists()]
        pids = [pid for pid in pids if pid]
        time.sleep(0.01)
    assert len(pids) == 2, "the two jobs never ran at once"
    process.send_signal(signal.SIGKILL)  # the command itself: its workers must not live on
    process.wait(timeout=30)
    deadline = time.time() + 30
    while any(_alive(pid) for pid in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in pids), "a worker outlived its command"
    again = _cli(
        "--methods", "finetune", "--seeds", "0,1", "--out", str(out), "--jobs", "2", "--resume"
    )
    assert again.returncode == 0, again.stderr_text
    for seed in (0, 1):
        for name in FILES:
            assert (_run(out, "finetune", seed) / name).read_bytes() == (
                _run(sequential, "finetune", seed) / name
            ).read_bytes()


def test_a_diverging_and_a_raising_job_fail_alone_with_their_reason_and_step(
    tmp_path, cw3_smoke_data, capsys
):
    from corl_bench.experiment import execute, plan_experiment

    out = tmp_path / "exp"
    plan = plan_experiment(
        ["finetune", "separate", "multitask"], "cw3", [0], "smoke", out=out, device="cpu"
    )
    plan.configs["finetune"]["learner"]["lr"] = 1e30  # diverges within a few updates
    plan.configs["separate"]["learner"]["activation"] = "nope"  # raises while the method is built
    outcomes = {o.method: o for o in execute(plan, progress=False)}
    assert [outcomes[m].status for m in ("finetune", "separate", "multitask")] == [
        "failed",
        "failed",
        "finished",
    ]

    diverged = json.loads((_run(out, "finetune", 0) / "status.json").read_text())
    assert diverged["kind"] == "non-finite loss" and "nan" in diverged["reason"]
    assert diverged["task_index"] == 0 and diverged["task"] == "hammer-v3"
    assert 1 <= diverged["step_in_task"] <= 20  # the update at which the loss was seen
    raised = json.loads((_run(out, "separate", 0) / "status.json").read_text())
    assert (
        raised["kind"] == "exception"
        and raised["reason"].startswith("ValueError: bc activation must be one of")
        and "traceback" in raised
    )
    finished = _run(out, "multitask", 0)
    assert json.loads((finished / "status.json").read_text())["status"] == "finished"
    lines = (finished / "matrix.csv").read_text().splitlines()
    assert len(lines) == 7 and "nan" not in "".join(lines[1:4])  # every last-score row filled

    summary = json.loads((out / "experiment.json").read_text())
    assert summary["failed"] == 2
    assert {j["method"]: j["status"] for j in summary["jobs"]} == {
        "finetune": "failed",
        "separate": "failed",
        "multitask": "finished",
    }
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert (
        "failed jobs (2)" in text and "cw3/finetune/seed0: NonFiniteLoss" in text and "step" in text
    )


def test_the_driver_fails_a_job_whose_reported_loss_is_not_finite(
    tmp_path, cw3_smoke_data, monkeypatch
):
    """A method that does not check its own loss: the driver does, and names the task and steps."""
    from corl_bench.experiment import execute, plan_experiment
    from corl_bench.protocol import driver

    real = driver.create_method

    def create(config, sequence, seed, device):
        method = real(config, sequence, seed, device)
        train_steps = method.train_steps

        def reporting_nan_on_task_1(steps):
            losses = train_steps(steps)
            return {"loss": float("inf")} if method._task.index == 1 else losses

        method.train_steps = reporting_nan_on_task_1
        return method

    monkeypatch.setattr(driver, "create_method", create)
    plan = plan_experiment(["finetune"], "cw3", [0], "smoke", out=tmp_path / "exp", device="cpu")
    [outcome] = execute(plan, progress=False)
    assert outcome.status == "failed"
    record = json.loads((outcome.path / "status.json").read_text())
    assert (
        record["kind"] == "non-finite loss"
        and "inf" in record["reason"]
        and "steps 1-20" in record["reason"]
    )
    assert (
        record["task_index"] == 1
        and record["task"] == "push-wall-v3"
        and record["step_in_task"] == 20
    )
    assert (
        outcome.path / "checkpoints" / "last.pt"
    ).exists()  # task 0's checkpoint is kept for a resume


def test_the_cli_exits_1_and_lists_failed_jobs(tmp_path, cw3_smoke_data, capsys):
    out = tmp_path / "exp"
    code = main(
        [
            "run",
            "--methods",
            "finetune",
            "--seeds",
            "0",
            "--out",
            str(out),
            "--set",
            "learner.lr=1e30",
            *ARGS,
        ]
    )
    assert code == 1
    text = capsys.readouterr().out
    assert "1 of 1 jobs failed:" in text
    assert (
        "finetune seed0: failed: NonFiniteLoss: loss became nan while training hammer-v3 at task 0"
        in text
    )


def test_ray_missing_is_a_usage_error(monkeypatch):
    from corl_bench.executors import make_executor

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(UsageError, match="pip install 'corl-bench\\[ray\\]'"):
        make_executor("ray")


@pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason="ray (optional extra) is not installed"
)
def test_ray_executor_matches_the_sequential_run(tmp_path, sequential):
    from corl_bench.executors import RayExecutor
    from corl_bench.experiment import execute, plan_experiment

    plan = plan_experiment(["finetune"], "cw3", [0, 1], "smoke", out=tmp_path / "ray", device="cpu")
    outcomes = execute(plan, progress=False, executor=RayExecutor())
    assert [o.status for o in outcomes] == ["finished", "finished"]
    for seed in (0, 1):
        for name in FILES:
            assert (_run(tmp_path / "ray", "finetune", seed) / name).read_bytes() == (
                _run(sequential, "finetune", seed) / name
            ).read_bytes()


def test_checkpoints_load_with_weights_only_and_round_trip_numpy_state(tmp_path):
    import io
    import random

    import torch

    from corl_bench import checkpoint

    rng = np.random.default_rng(3)
    state = {
        "np_rng": np.random.get_state(),
        "py_rng": random.getstate(),
        "gen": rng.bit_generator.state,
        "arrays": [
            np.arange(6, dtype=np.float32).reshape(2, 3),
            np.array([True, False]),
            np.zeros((0, 4)),
        ],
        "scalar": np.float64(0.1),
        "int": np.int64(7),
        "tensor": torch.arange(3),
        "tags": {1, 2},
        "nested": {"t": (np.uint32(5), None, "x")},
    }
    path = tmp_path / "c.pt"
    checkpoint.save(path, state)
    envelope = torch.load(
        path, weights_only=True
    )  # no numpy object inside: the safe loader takes it
    torch.load(io.BytesIO(envelope["payload"]), weights_only=True)
    back = checkpoint.load(path)
    assert back["np_rng"][0] == "MT19937" and np.array_equal(back["np_rng"][1], state["np_rng"][1])
    assert (
        back["py_rng"] == state["py_rng"] and back["gen"] == state["gen"] and back["tags"] == {1, 2}
    )
    for a, b in zip(back["arrays"], state["arrays"]):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    assert (
        type(back["scalar"]) is np.float64
        and back["scalar"] == 0.1
        and type(back["int"]) is np.int64
    )
    assert back["nested"]["t"] == (np.uint32(5), None, "x") and torch.equal(
        back["tensor"], state["tensor"]
    )
    with pytest.raises(TypeError, match="state\\['bad'\\]"):
        checkpoint.save(tmp_path / "d.pt", {"bad": object()})
    assert not (tmp_path / "d.pt").exists()
    raw = bytearray(path.read_bytes())  # one flipped byte anywhere is caught (torch alone loads it)
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(checkpoint.CorruptCheckpoint, match="cannot be read"):
        checkpoint.load(path)
