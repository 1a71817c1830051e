"""The command line end to end on cw3 (smoke preset), and its error behaviour."""

from __future__ import annotations

import subprocess
import sys

import pytest

from corl_bench.cli import main


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "corl_bench.cli", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["run", "--methods", "finetun", "--seq", "cw3"],
            "unknown method 'finetun'; valid: finetune",
        ),
        (["run", "--methods", "finetune", "--seq", "cw4"], "unknown sequence 'cw4'; valid: cw3"),
        (
            ["run", "--methods", "finetune", "--seq", "cw3", "--preset", "quik"],
            "unknown preset 'quik'; valid: quick",
        ),
        (
            ["run", "--methods", "finetune", "--seq", "cw3", "--set", "learner.lrr=1"],
            "unknown key (in --set) 'learner.lrr'; valid: learner.lr",
        ),
        (
            ["run", "--methods", "finetune", "--seq", "cw3", "--set", "novalue"],
            "--set expects key=value",
        ),
        (
            ["run", "--methods", "finetune", "--seq", "cw3", "--seeds", "a,b"],
            "--seeds expects integers",
        ),
        (["run", "--methods", "separate", "--seq", "cw3", "--task-agnostic"], "needs the task id"),
        (
            ["run", "--methods", "l2m", "--seq", "cw3", "--set", "alignment.normalize=first"],
            "alignment.normalize must be one of false, true, per_task, first_task, got 'first'",
        ),
        (
            [
                "run",
                "--methods",
                "l2m",
                "--seq",
                "cw3",
                "--task-agnostic",
                "--set",
                "alignment.normalize=true",
            ],
            "needs the task id",
        ),
        (["show", "method", "ewcc"], "unknown method 'ewcc'"),
        (["list", "things"], "unknown list target 'things'"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_gets_one_line_and_exit_code_2(args, expected):
    result = _cli(*args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert expected in lines[0]
    assert "Traceback" not in result.stderr


def test_a_sequence_without_its_behavior_policy_is_pending(tmp_path):
    """Without datasets/behavior/AntDirGoalConditioned-v0 (a project home that lacks it), the
    Ant-dir sequences are listed as pending and refuse to run with one line."""
    import os

    from corl_bench.paths import CARDS_DIR, DATASETS_SPEC_DIR

    home = tmp_path / "home"
    (home / "datasets" / "behavior").mkdir(parents=True)
    (home / "methods").symlink_to(CARDS_DIR)
    for entry in DATASETS_SPEC_DIR.iterdir():
        if entry.name != "behavior":
            (home / "datasets" / entry.name).symlink_to(entry)
    for entry in (DATASETS_SPEC_DIR / "behavior").iterdir():
        if entry.name != "AntDirGoalConditioned-v0":
            (home / "datasets" / "behavior" / entry.name).symlink_to(entry)
    env = {**os.environ, "CORL_BENCH_HOME": str(home)}

    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "corl_bench.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )

    listing = cli("list", "seqs")
    assert listing.returncode == 0, listing.stderr
    assert "pending: no shipped behavior policy for AntDirGoalConditioned-v0" in listing.stdout
    result = cli("run", "--methods", "finetune", "--seq", "antdir-10-15-19-25")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "no shipped behavior policy for AntDirGoalConditioned-v0" in lines[0]


def test_list_and_show(capsys):
    assert main(["list", "methods"]) == 0
    listing = capsys.readouterr().out
    for name in ("finetune", "multitask", "separate"):
        assert name in listing
    assert "reference" in listing and "continual" in listing
    assert main(["list", "seqs"]) == 0
    seqs = capsys.readouterr().out
    assert "cw10" in seqs and "cw20" in seqs and "antdir-10-15-19-25" in seqs
    assert main(["show", "method", "finetune"]) == 0
    card = capsys.readouterr().out
    assert "reset_optimizer" in card and "# CW" in card  # values carry their source comments


def test_end_to_end_smoke_run_and_report(tmp_path, capsys):
    out = tmp_path / "exp"
    code = main(
        [
            "run",
            "--methods",
            "finetune,multitask,separate",
            "--seq",
            "cw3",
            "--preset",
            "smoke",
            "--seeds",
            "0",
            "--out",
            str(out),
            "--no-progress",
            "--device",
            "cpu",
            "--set",  # one evaluation episode on one env: the files are what is checked
            "run.eval_episodes=1",
            "--set",
            "run.num_envs=1",
        ]
    )
    assert code == 0
    for method in ("finetune", "multitask", "separate"):
        run = out / "cw3" / method / "seed0"
        for name in (
            "config.yaml",
            "env.json",
            "matrix.csv",
            "curves.csv",
            "compute.json",
            "log.txt",
            "status.json",
            "checkpoints/last.pt",
        ):
            assert (run / name).exists(), f"{method}: {name} missing"
        lines = (run / "matrix.csv").read_text().splitlines()
        assert lines[0] == "kind,after_task,0:hammer-v3,1:push-wall-v3,2:faucet-close-v3"
        assert len(lines) == 1 + 2 * 3
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "finetune" in text and "non-continual references" in text
    report = out / "report"
    assert (report / "summary.csv").exists() and (report / "summary.md").exists()
    assert (report / "cw3__finetune__heatmap.png").stat().st_size > 0
    assert (report / "cw3__finetune__curves.png").stat().st_size > 0


def test_report_on_an_empty_directory_is_a_usage_error(tmp_path):
    assert main(["report", str(tmp_path)]) == 2
