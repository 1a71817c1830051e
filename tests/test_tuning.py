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
CHEAP = ["run.eval_episodes=1", "run.num_envs=1", "run.steps_per_task=10"]


def _study(tmp_path, name):
    return tune("finetune", "cw3", FAST, preset="smoke", seed=7, study_name=name, out=tmp_path / name, fixed=CHEAP)


def test_same_seed_sequentially_gives_the_same_best_parameters(tmp_path, monkeypatch, cw3_smoke_data):
    monkeypatch.chdir(tmp_path)
    first, where = _study(tmp_path, "a")
    second, _ = _study(tmp_path, "b")
    assert len(first.trials) == FAST
    assert first.best_params == second.best_params and first.best_value == second.best_value
    assert (tmp_path / "results" / "tuning" / "a.journal").exists()
    # resumable: asking again for the same number of trials runs none
    again, _ = _study(tmp_path, "a")
    assert len(again.trials) == FAST

    cards = tmp_path / "cards"
    shutil.copytree(CARDS_DIR, cards)
    path = export_tuned(first, where, "finetune", "cw3", cards_dir=cards)
    text = path.read_text()
    assert "# CW: reset_optimizer_on_task_change=True" in text  # the card's comments survive
    entry = yaml.safe_load(text)["tuned"]["finetune@cw3"]
    assert entry["values"] == first.best_params and entry["trial"] == first.best_trial.number
    assert entry["trials"] == FAST and entry["preset"] == "smoke" and entry["tuning_seeds"]
    from corl_bench.sequences import get_sequence

    tuned = resolve_config("finetune", get_sequence("cw3"), "smoke", tuned=True, cards_dir=cards)
    for key, value in first.best_params.items():
        section, field = key.split(".")
        assert tuned[section][field] == value
    assert tuned["provenance"]["tuned"]["study"] == "a"


def test_tuned_without_a_study_is_a_usage_error(cw3):
    with pytest.raises(UsageError, match="no tuned values"):
        resolve_config("finetune", cw3, "smoke", tuned=True)


def test_references_are_not_tuned():
    names = tunable_methods()
    assert "finetune" in names and "ewc" in names
    assert "multitask" not in names and "separate" not in names
