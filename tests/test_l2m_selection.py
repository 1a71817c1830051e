"""``benchmarks/scripts/l2m_selection.py``: it reads a trained l2m job back and evaluates it as
the run did (the scores of the run's own last row), and refuses a folder it cannot read with
one line and exit code 2."""

from __future__ import annotations

import csv
import importlib.util

import pytest

from corl_bench.paths import PROJECT_ROOT

_spec = importlib.util.spec_from_file_location(
    "l2m_selection", PROJECT_ROOT / "benchmarks" / "scripts" / "l2m_selection.py"
)
selection = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(selection)


@pytest.fixture(scope="module")
def l2m_job(tmp_path_factory, cw3_smoke_data):
    from corl_bench.cli import main

    out = tmp_path_factory.mktemp("l2m") / "exp"
    args = "--methods l2m --seq cw3 --preset smoke --seeds 0 --no-progress --device cpu"
    extra = ["--set", "run.eval_episodes=1", "--set", "run.num_envs=1"]
    assert main(["run", *args.split(), "--out", str(out), *extra]) == 0
    return out / "cw3" / "l2m" / "seed0"


def _final_evaluation(job) -> tuple[list[float], list[float]]:
    """The scores and mean returns of the run's last evaluation of every task."""
    with open(job / "curves.csv") as handle:
        rows = list(csv.DictReader(handle))
    phase = max(int(row["phase"]) for row in rows)
    step = max(int(row["step_in_task"]) for row in rows if int(row["phase"]) == phase)
    final = [r for r in rows if int(r["phase"]) == phase and int(r["step_in_task"]) == step]
    final.sort(key=lambda row: int(row["eval_task"]))
    return [float(r["score"]) for r in final], [float(r["mean_return"]) for r in final]


def test_it_evaluates_a_job_as_the_run_did(l2m_job, capsys):
    assert selection.main([str(l2m_job), "--samples", "16", "--evaluate"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("3 of 3 tasks trained; 16 segments per task")
    evaluated = [line for line in lines if " return " in line]
    assert len(evaluated) == 3
    scores = [float(line.split(" score ")[1].split()[0]) for line in evaluated]
    returns = [float(line.split(" return ")[1].split()[0].rstrip(";")) for line in evaluated]
    run_scores, run_returns = _final_evaluation(l2m_job)
    assert scores == pytest.approx(run_scores, abs=5e-4)  # printed to 3 decimals
    assert returns == pytest.approx(run_returns, abs=5e-4)
    shares = [line.split()[3] for line in lines[2:5]]  # the "owned" column of the data's picks
    assert all(0.0 <= float(share) <= 1.0 for share in shares)
    # the picks at the episodes' first steps: one episode per task here (one env, one
    # episode), its length a MetaWorld episode's 200 steps
    starts = [line.split("at t=0 (")[1] for line in evaluated]
    assert all(s.startswith("1 episode starts, mean length 200)") for s in starts), starts


def test_a_folder_that_is_not_an_l2m_job_is_one_line_and_exit_2(tmp_path, l2m_job, capsys):
    assert selection.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    other = tmp_path / "other"
    other.mkdir()
    config = (
        (l2m_job / "config.yaml")
        .read_text()
        .replace("strategy: modulation_pool", "strategy: finetune")
    )
    (other / "config.yaml").write_text(config)
    assert selection.main([str(other)]) == 2
    assert "not a modulation-pool" in capsys.readouterr().err
