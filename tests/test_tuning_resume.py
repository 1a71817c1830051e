"""A tuning study whose process is killed mid-trial resumes: the killed trial is marked
failed (and left out of the budget) and the study completes the trials it was asked for."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

TUNE = [
    "tune",
    "--method",
    "finetune",
    "--seq",
    "cw3",
    "--trials",
    "2",
    "--preset",
    "smoke",
    "--seed",
    "3",
    "--study",
    "s",
    "--no-progress",
]


@pytest.mark.subprocess
def test_an_interrupted_study_resumes_and_completes_its_budget(tmp_path, cw3_smoke_data):
    import optuna
    from optuna.storages.journal import JournalFileBackend

    command = [sys.executable, "-m", "corl_bench.cli", *TUNE]
    killed = subprocess.Popen(
        command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=os.environ.copy()
    )
    root = tmp_path / "results" / "tuning"  # trials: the study's own directory beside its journal
    deadline = time.time() + 300
    while (
        not list(root.glob("s-*/trial0/cw3/finetune/seed*/status.json"))
        and time.time() < deadline
        and killed.poll() is None
    ):
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)  # inside trial 0
    killed.wait(timeout=30)
    run = next(root.glob("s-*/trial0/cw3/finetune/seed*"))
    assert json.loads((run / "status.json").read_text())["status"] == "running", (
        "trial 0 ended before the kill"
    )

    resumed = subprocess.run(
        command, cwd=tmp_path, capture_output=True, text=True, timeout=600, env=os.environ.copy()
    )
    assert resumed.returncode == 0, resumed.stderr
    storage = optuna.storages.JournalStorage(
        JournalFileBackend(str(tmp_path / "results" / "tuning" / "s.journal"))
    )
    trials = optuna.load_study(study_name="s", storage=storage).trials
    states = [t.state.name for t in trials]
    assert states == ["FAIL", "COMPLETE", "COMPLETE"], states
    assert trials[0].user_attrs["interrupted"] is True
    assert trials[1].params == trials[0].params  # the killed trial retried with its own draw
    assert trials[2].params != trials[0].params  # and the study goes on, drawing anew
