"""Tuning: reproducible best parameters, pruning, export with provenance, --tuned."""

from __future__ import annotations

import shutil

import pytest
import yaml

from corl_bench.config import resolve_config
from corl_bench.errors import UsageError
from corl_bench.paths import CARDS_DIR
from corl_bench.tuning import export_tuned, tunable_methods, tune

FAST = 3
# the objective and its pruning read R's lower triangle only: no evaluation of unseen tasks
CHEAP = [
    "run.eval_episodes=1",
    "run.num_envs=1",
    "run.steps_per_task=10",
    "run.eval_unseen=false",
]


def _study(tmp_path, name):
    return tune(
        "finetune",
        "cw3",
        FAST,
        preset="smoke",
        seed=7,
        study_name=name,
        out=tmp_path / name,
        fixed=CHEAP,
    )


def test_same_seed_sequentially_gives_the_same_best_parameters(
    tmp_path, monkeypatch, capsys, cw3_smoke_data
):
    monkeypatch.chdir(tmp_path)
    first, where = _study(tmp_path, "a")
    second, _ = _study(tmp_path, "b")
    assert len(first.trials) == FAST
    assert first.best_params == second.best_params and first.best_value == second.best_value
    assert (tmp_path / "results" / "tuning" / "a.journal").exists()
    # resumable: asking again for the same number of trials runs none, and writes nothing
    journal = (tmp_path / "results" / "tuning" / "a.journal").read_bytes()
    again, _ = _study(tmp_path, "a")
    assert len(again.trials) == FAST
    assert (tmp_path / "results" / "tuning" / "a.journal").read_bytes() == journal

    cards = tmp_path / "cards"
    shutil.copytree(CARDS_DIR, cards)
    path = export_tuned(first, where, "finetune", "cw3", cards_dir=cards)
    text = path.read_text()
    assert "# CW: reset_optimizer_on_task_change=True" in text  # the card's comments survive
    entry = yaml.safe_load(text)["tuned"]["finetune@cw3"]
    assert entry["values"] == first.best_params and entry["trial"] == first.best_trial.number
    assert entry["trials"] == FAST and entry["preset"] == "smoke" and entry["tuning_seeds"]
    states = [t.state.name for t in first.trials]
    assert entry["complete_trials"] == states.count("COMPLETE") and entry["pruned_trials"] == (
        states.count("PRUNED")
    )
    from corl_bench.sequences import get_sequence

    tuned = resolve_config("finetune", get_sequence("cw3"), "smoke", tuned=True, cards_dir=cards)
    for key, value in first.best_params.items():
        section, field = key.split(".")
        assert tuned[section][field] == value
    assert tuned["provenance"]["tuned"]["study"] == "a"

    # run --tuned picks the exported values up, the results say so, and the report shows the study
    import functools

    import corl_bench.experiment
    from corl_bench.cli import main

    monkeypatch.setattr(
        corl_bench.experiment, "resolve_config", functools.partial(resolve_config, cards_dir=cards)
    )
    out = tmp_path / "exp"
    assert (
        main(
            [
                "run",
                "--methods",
                "finetune",
                "--seq",
                "cw3",
                "--preset",
                "smoke",
                "--tuned",
                "--out",
                str(out),
                "--no-progress",
                "--set",
                "run.eval_episodes=1",
                "--set",
                "run.num_envs=1",
            ]
        )
        == 0
    )
    recorded = yaml.safe_load((out / "cw3" / "finetune" / "seed0" / "config.yaml").read_text())
    assert recorded["provenance"]["tuned"]["values"] == first.best_params
    assert recorded["learner"]["lr"] == first.best_params["learner.lr"]
    capsys.readouterr()
    assert main(["report", str(out), "--format", "md", "--reps", "100"]) == 0
    markdown = (out / "report" / "summary.md").read_text()
    assert f"tuned (study a, {FAST} trials at smoke)" in markdown
    for kind in ("optuna_history", "optuna_importances"):
        assert (out / "report" / f"cw3__finetune__{kind}.png").stat().st_size > 1000


def test_tuned_without_a_study_is_a_usage_error(cw3):
    with pytest.raises(UsageError, match="no tuned values"):
        resolve_config("finetune", cw3, "smoke", tuned=True)


def test_references_are_not_tuned():
    names = tunable_methods()
    assert "finetune" in names and "ewc" in names
    assert "multitask" not in names and "separate" not in names


def test_two_workers_share_one_study(tmp_path, monkeypatch, cw3_smoke_data):
    monkeypatch.chdir(tmp_path)
    study, where = tune(
        "finetune",
        "cw3",
        3,
        preset="smoke",
        seed=1,
        study_name="w",
        out=tmp_path / "w",
        fixed=CHEAP,
        workers=2,
    )
    assert where.endswith("w.journal")
    counted = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(study.trials) == len(counted) == 3
    assert len({t.user_attrs["worker"]["pid"] for t in study.trials}) == 2  # two processes ran them
    assert study.user_attrs["budget"]["workers"] == 2


def test_a_killed_trial_is_marked_failed(tmp_path, monkeypatch):
    import subprocess
    import sys

    from corl_bench.tuning import fail_stale_trials, mark_worker, open_study

    monkeypatch.chdir(tmp_path)
    # a worker that starts a trial and is killed (SIGKILL) in the middle of it
    killed = subprocess.run(
        [
            sys.executable,
            "-c",
            (
                "import os, signal\n"
                "from corl_bench.tuning import open_study, mark_worker\n"
                "study, _ = open_study('k', None, 0)\n"
                "trial = study.ask()\n"
                "mark_worker(trial)\n"
                "os.kill(os.getpid(), signal.SIGKILL)\n"
            ),
        ],
        cwd=tmp_path,
        timeout=120,
    )
    assert killed.returncode == -9
    study, _ = open_study("k", None, 0)
    alive = study.ask()  # this process's trial: still running
    mark_worker(alive)
    assert [t.state.name for t in study.trials] == ["RUNNING", "RUNNING"]
    assert fail_stale_trials(study) == [0]
    assert [t.state.name for t in study.trials] == ["FAIL", "RUNNING"]


def test_all_baselines_records_one_budget(tmp_path, monkeypatch, cw3_smoke_data):
    import json

    from corl_bench.tuning import tune_all

    monkeypatch.chdir(tmp_path)
    results, path = tune_all(
        "cw3",
        1,
        preset="smoke",
        seed=0,
        methods=["finetune", "l2-bc"],
        record_dir=tmp_path / "record",
        param_budget=20_000,
        fixed=["run.eval_episodes=1"],  # the per-trial budget, the same for every method
    )
    record = json.loads(path.read_text())
    assert record["param_budget"] == 20_000 and record["fixed"] == ["run.eval_episodes=1"]
    trial_config = next(
        (tmp_path / "results" / "tuning").glob("finetune-*/trial0/cw3/finetune/seed*/config.yaml")
    )
    trial = yaml.safe_load(trial_config.read_text())
    assert trial["provenance"]["param_budget"]["target"] == 20_000
    assert trial["run"]["eval_episodes"] == 1
    assert path.name == "all-baselines-cw3-smoke-s0.json"
    assert record["trials"] == 1 and record["preset"] == "smoke" and record["tuning_seeds"]
    assert set(record["studies"]) == {"finetune", "l2-bc"}
    for method, study, _ in results:
        assert record["studies"][method]["study"] == study.study_name
        assert (
            study.user_attrs["budget"]["trials"] == 1
            and study.user_attrs["budget"]["preset"] == "smoke"
            and study.user_attrs["budget"]["fixed"] == ["run.eval_episodes=1"]
        )


def test_tune_input_errors():
    with pytest.raises(UsageError, match="sqlite is for one process"):
        tune("finetune", "cw3", 2, storage="sqlite:///x.db", workers=2)
    with pytest.raises(UsageError, match="--workers must be at least 1"):
        tune("finetune", "cw3", 2, workers=0)
    with pytest.raises(UsageError, match="learner.lr: is a key of finetune's search space"):
        tune("finetune", "cw3", 2, fixed=["learner.lr=1e-3"])
    with pytest.raises(UsageError, match="learner.nosuchkey"):
        tune("finetune", "cw3", 2, fixed=["learner.nosuchkey=1"])


def test_trial_directories_belong_to_the_study_on_its_storage(
    tmp_path, monkeypatch, cw3_smoke_data
):
    """The same --study name on two fresh storages: two clean studies, each with its trials
    beside its own storage, nothing under the current directory; a resumed study finds its
    own trial directory again."""
    from corl_bench.tuning import trial_root

    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    roots = []
    for name in ("one", "two"):
        (tmp_path / name).mkdir()
        storage = f"sqlite:///{tmp_path / name / 'study.db'}"
        study, _ = tune(
            "finetune",
            "cw3",
            1,
            preset="smoke",
            seed=7,
            storage=storage,
            study_name="s",
            fixed=CHEAP,
        )
        assert [t.state.name for t in study.trials] == ["COMPLETE"]
        root = trial_root(study, storage)
        assert root.parent == tmp_path / name and (root / "trial0" / "cw3" / "finetune").is_dir()
        roots.append(root)
        if (
            name == "one"
        ):  # resumed on its storage: the same directory, the next trial beside the first
            resumed, _ = tune(
                "finetune",
                "cw3",
                2,
                preset="smoke",
                seed=7,
                storage=storage,
                study_name="s",
                fixed=CHEAP,
            )
            assert trial_root(resumed, storage) == root and (root / "trial1").is_dir()
    assert roots[0].name != roots[1].name
    assert not list(work.iterdir())  # nothing landed in the directory the command ran from
    # a fresh storage at the path of a deleted one starts clean, not on the old trial directories
    (tmp_path / "one" / "study.db").unlink()
    fresh, _ = tune(
        "finetune",
        "cw3",
        1,
        preset="smoke",
        seed=7,
        storage=f"sqlite:///{tmp_path / 'one' / 'study.db'}",
        study_name="s",
        fixed=CHEAP,
    )
    assert [t.state.name for t in fresh.trials] == ["COMPLETE"]
    assert trial_root(fresh, f"sqlite:///{tmp_path / 'one' / 'study.db'}") != roots[0]


def test_tuning_record_holds_one_budget(tmp_path, monkeypatch):
    """Subsets tuned one after another on one budget share one record, which says what is
    left untuned; a call with another budget cannot write into it."""
    import json

    import optuna

    from corl_bench import tuning

    tuned = []

    def fake_tune(method, *args, **kwargs):  # the record, not the trials, is under test
        tuned.append(method)
        return optuna.create_study(study_name=f"{method}-study"), "memory"

    monkeypatch.setattr(tuning, "tune", fake_tune)
    monkeypatch.setattr(tuning, "tunable_methods", lambda: ["a", "b", "c"])
    _, path = tuning.tune_all("cw3", 4, methods=["a"], record_dir=tmp_path, fixed=["x=1"])
    record = json.loads(path.read_text())
    assert set(record["studies"]) == {"a"} and record["left_out"] == ["b", "c"]

    _, again = tuning.tune_all("cw3", 4, methods=["c"], record_dir=tmp_path, fixed=["x=1"])
    record = json.loads(again.read_text())
    assert again == path and set(record["studies"]) == {"a", "c"}
    assert record["studies"]["a"]["study"] == "a-study" and record["left_out"] == ["b"]

    with pytest.raises(UsageError, match=r"records another budget: trials 4 \(now 5\)"):
        tuning.tune_all("cw3", 5, methods=["b"], record_dir=tmp_path, fixed=["x=1"])
    with pytest.raises(UsageError, match=r"fixed \['x=1'\] \(now \['x=2'\]\)"):
        tuning.tune_all("cw3", 4, methods=["b"], record_dir=tmp_path, fixed=["x=2"])
    with pytest.raises(UsageError, match="not a continual method with a search space: d"):
        tuning.tune_all("cw3", 4, methods=["d"], record_dir=tmp_path, fixed=["x=1"])
    assert tuned == ["a", "c"]  # nothing ran on a refused budget
    assert set(json.loads(path.read_text())["studies"]) == {"a", "c"}


def test_tune_cli_takes_one_way_to_name_methods(capsys):
    from corl_bench.cli import main

    for argv in (
        ["tune", "--seq", "cw3", "--trials", "1"],
        ["tune", "--seq", "cw3", "--trials", "1", "--method", "l2-bc", "--methods", "l2-bc"],
        ["tune", "--seq", "cw3", "--trials", "1", "--all-baselines", "--methods", "l2-bc"],
    ):
        assert main(argv) == 2
        assert "exactly one of --method NAME, --methods A,B or --all-baselines" in (
            capsys.readouterr().err
        )


def test_no_trial_is_pruned_before_five_have_completed_nor_on_its_first_task(tmp_path, monkeypatch):
    from corl_bench.tuning import open_study

    monkeypatch.chdir(tmp_path)
    study, _ = open_study("p", None, 0)

    def complete(score):
        trial = study.ask()
        trial.report(score, step=0)
        trial.report(score, step=1)
        study.tell(trial, score)

    def prunes_a_bad_second_task():
        trial = study.ask()
        trial.report(0.0, step=0)
        first = trial.should_prune()  # the first task's score never prunes
        trial.report(0.0, step=1)
        verdict = trial.should_prune()
        study.tell(trial, 0.0)
        assert not first
        return verdict

    complete(0.9)
    complete(0.5)
    # with two start-up trials this one would be cut against the median of those two
    assert not prunes_a_bad_second_task()
    for score in (0.4, 0.6):
        complete(score)  # five completed now, the unpruned 0.0 among them
    assert prunes_a_bad_second_task()


def test_a_study_pruned_by_the_older_pruner_is_not_resumed(tmp_path, monkeypatch):
    import optuna

    from corl_bench.tuning import check_resumable, storage_for

    monkeypatch.chdir(tmp_path)
    budget = {
        "preset": "smoke",
        "sequence": "cw3",
        "tuning_seeds": [10000],
        "fixed": [],
        "forgetting_penalty": 0.0,
    }

    def older_study(name, completed_before_the_pruned_one):
        """A study begun before the pruner was recorded in it (2 start-up trials), with one
        pruned trial after ``completed_before_the_pruned_one`` completed ones."""
        backend, where = storage_for(None, name)
        study = optuna.create_study(study_name=name, storage=backend, direction="maximize")
        study.set_user_attr("budget", budget)
        for _ in range(completed_before_the_pruned_one):
            study.tell(study.ask(), 0.5)
        study.tell(study.ask(), state=optuna.trial.TrialState.PRUNED)
        return backend, where

    # pruned after five completed: the current pruner would have cut it too, so it resumes
    backend, where = older_study("late", 5)
    check_resumable(backend, "late", budget, where)
    backend, where = older_study("early", 2)  # the current pruner would not have cut it
    with pytest.raises(UsageError, match=r"pruned trials \[2\] with an older pruner"):
        check_resumable(backend, "early", budget, where)


def test_a_resumed_study_draws_what_an_uninterrupted_one_draws(tmp_path, monkeypatch):
    """Each draw's sampler is seeded by the draw's index: a trial killed with its process is
    retried with its own parameters, the study then goes on as if it had never stopped, and
    no resumed study draws its first trials again (a sampler seeded once per process did)."""
    import optuna
    from optuna.trial import TrialState

    from corl_bench.tuning import draw_seed, next_draw, open_study, run_trials

    monkeypatch.chdir(tmp_path)

    def objective(trial):
        return trial.suggest_float("x", 0.0, 1.0) + trial.suggest_float("y", 1e-5, 1e-3, log=True)

    def params(study):
        return [t.params for t in study.trials if t.state.name == "COMPLETE"]

    whole, _ = open_study("whole", None, 0)
    run_trials(whole, objective, 5, sampler_seed=5)
    assert len({tuple(p.values()) for p in params(whole)}) == 5

    stopped, _ = open_study("stopped", None, 0)
    run_trials(stopped, objective, 2, sampler_seed=5)
    # the process dies inside the third trial; the next tune marks it failed and interrupted
    draw = next_draw(stopped)
    stopped.sampler = optuna.samplers.TPESampler(seed=draw_seed(5, *draw))
    interrupted = stopped.ask()
    interrupted.set_user_attr("draw", list(draw))
    objective(interrupted)
    stopped._storage.set_trial_user_attr(interrupted._trial_id, "interrupted", True)
    stopped._storage.set_trial_state_values(interrupted._trial_id, state=TrialState.FAIL)
    run_trials(stopped, objective, 3, sampler_seed=5)  # the resume
    assert stopped.trials[3].params == stopped.trials[2].params  # retried with its own draw
    assert params(stopped) == params(whole)

    # a trial that fails by itself (a crashed run) is not retried with the same parameters
    crashed, _ = open_study("crashed", None, 0)
    run_trials(crashed, objective, 2, sampler_seed=5)

    def crash(trial):
        objective(trial)
        raise RuntimeError("the run crashed")

    run_trials(crashed, crash, 1, sampler_seed=5)
    run_trials(crashed, objective, 1, sampler_seed=5)
    assert [t.state.name for t in crashed.trials] == ["COMPLETE", "COMPLETE", "FAIL", "COMPLETE"]
    assert crashed.trials[3].params != crashed.trials[2].params
    assert crashed.trials[3].user_attrs["draw"] == [2, 1]


def test_a_study_of_the_once_seeded_sampler_is_exported_but_never_continued(tmp_path, monkeypatch):
    import optuna

    from corl_bench.tuning import storage_for

    monkeypatch.chdir(tmp_path)
    backend, _ = storage_for(None, "old")
    old = optuna.create_study(study_name="old", storage=backend, direction="maximize")
    old.tell(old.ask(), 0.5)  # begun before the sampler was recorded
    with pytest.raises(UsageError, match="seeded once per process"):
        tune("finetune", "cw3", 2, study_name="old", fixed=CHEAP)
    study, _ = tune("finetune", "cw3", 1, study_name="old", fixed=CHEAP)  # complete: exportable
    assert len(study.trials) == 1
