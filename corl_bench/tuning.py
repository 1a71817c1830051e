"""Optuna studies over a method's search space, with an equal, recorded budget.

- Sampler: TPE seeded with ``--seed``; trials run sequentially are reproducible.
- Objective: average performance after the last task, on tuning seeds disjoint from the
  evaluation seeds (``seeding.TUNING_SEED_OFFSET + k``), minus ``forgetting_penalty`` x
  forgetting when asked (documented in the study's user attributes).
- Pruning: a median pruner fed the average score over the tasks seen so far after each task.
- Storage: a journal file under ``results/tuning/`` by default (safe for local workers), or any
  Optuna RDB URL. Studies resume with ``load_if_exists``; trials killed mid-way are failed by
  heartbeats (RDB storages).
- ``--export`` writes the best values into the card's ``tuned:`` section with provenance.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
import socket
from pathlib import Path

import numpy as np
import yaml

from corl_bench import __version__
from corl_bench.config import card_path, load_card
from corl_bench.errors import UsageError
from corl_bench.metrics import average_performance, forgetting
from corl_bench.seeding import TUNING_SEED_OFFSET

DEFAULT_STORAGE_DIR = Path("results") / "tuning"


def tunable_methods() -> list[str]:
    """Every continual (non-reference) method whose card has a search space: one budget for all."""
    from corl_bench.methods.registry import describe, method_names

    return [n for n in method_names() if not describe(n)["reference"] and load_card(n).get("search_space")]


def suggest(trial, space: dict) -> list[str]:
    """Card search space -> ``--set`` assignments for one trial."""
    assignments = []
    for key, spec in space.items():
        kind = spec.get("type", "float")
        if kind == "float":
            value = trial.suggest_float(key, float(spec["low"]), float(spec["high"]), log=bool(spec.get("log")))
        elif kind == "int":
            value = trial.suggest_int(key, int(spec["low"]), int(spec["high"]), log=bool(spec.get("log")))
        elif kind == "categorical":
            value = trial.suggest_categorical(key, list(spec["choices"]))
        else:
            raise UsageError(f"search space of {key}: unknown type '{kind}' (float, int, categorical)")
        assignments.append(f"{key}={value}")
    return assignments


def storage_for(url: str | None, study: str):
    import optuna

    if url is None:
        DEFAULT_STORAGE_DIR.mkdir(parents=True, exist_ok=True)
        path = DEFAULT_STORAGE_DIR / f"{study}.journal"
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(str(path))), str(path)
    if url.startswith(("sqlite", "postgresql", "mysql")):
        return optuna.storages.RDBStorage(url, heartbeat_interval=60, grace_period=120), url
    raise UsageError(f"unknown storage '{url}'; use a journal (default) or an RDB URL (sqlite:///..., postgresql://...)")


def check_resumable(storage, study_name: str, budget: dict, where: str) -> None:
    """A study resumed (e.g. after its process was killed) must go on with the budget it
    began with, or its trials would not compare."""
    try:
        before = storage.get_study_user_attrs(storage.get_study_id_from_name(study_name)).get("budget")
    except KeyError:  # a new study
        return
    if before:
        differs = [key for key in ("preset", "sequence", "tuning_seeds", "fixed", "forgetting_penalty")
                   if before.get(key) != budget[key]]
        if differs:
            shown = ", ".join(f"{key} {before.get(key)!r} (now {budget[key]!r})" for key in differs)
            raise UsageError(f"study '{study_name}' in {where} was begun with {shown}; resume it with the "
                             "same options or name another --study")


def fail_dead_trials(study) -> None:
    """Trials left ``RUNNING`` by a process of this host that no longer exists (killed) are
    marked failed and left out of the budget (RDB storages also do this by heartbeat)."""
    import optuna

    host = socket.gethostname()
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        worker = trial.user_attrs.get("worker") or {}
        if worker.get("host") == host and not _alive(int(worker.get("pid", -1))):
            study._storage.set_trial_user_attr(trial._trial_id, "interrupted", True)  # not part of the budget
            study._storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def tune(method: str, sequence_name: str, trials: int, preset: str = "smoke", seed: int = 0,
         storage: str | None = None, study_name: str | None = None, tuning_seeds: int = 1,
         forgetting_penalty: float = 0.0, progress: bool = False, out: Path | None = None,
         fixed: list[str] | None = None):
    import optuna

    from corl_bench.experiment import execute, plan_experiment

    card = load_card(method)
    space = card.get("search_space") or {}
    if not space:
        raise UsageError(f"method '{method}' has no search_space in its card (references are not tuned)")
    study_name = study_name or f"{method}-{sequence_name}-{preset}-s{seed}"
    backend, where = storage_for(storage, study_name)
    seeds = [TUNING_SEED_OFFSET + seed * 100 + k for k in range(tuning_seeds)]
    budget = {"trials": trials, "preset": preset, "tuning_seeds": seeds, "fixed": fixed or [],
              "forgetting_penalty": forgetting_penalty, "sequence": sequence_name}
    check_resumable(backend, study_name, budget, where)
    study = optuna.create_study(
        study_name=study_name, storage=backend, direction="maximize", load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=seed),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0),
    )
    fail_dead_trials(study)
    study.set_user_attr("budget", budget)
    root = Path(out) if out else DEFAULT_STORAGE_DIR / study_name

    def objective(trial):
        trial.set_user_attr("worker", {"host": socket.gethostname(), "pid": os.getpid()})
        assignments = list(fixed or []) + suggest(trial, space)
        plan = plan_experiment([method], sequence_name, seeds, preset, assignments,
                               root / f"trial{trial.number}", "cpu")

        def report(task_index: int, last: np.ndarray) -> None:
            trial.report(float(np.nanmean(last[task_index, : task_index + 1])), step=task_index)
            if trial.should_prune():
                raise optuna.TrialPruned()

        outcomes = execute(plan, progress=progress, on_task_end=report)
        failed = [o for o in outcomes if o.status != "finished"]
        if failed:
            if "TrialPruned" in (failed[0].reason or ""):
                raise optuna.TrialPruned()
            raise RuntimeError(f"trial failed: {failed[0].reason}")
        values = []
        for outcome in outcomes:
            value = average_performance(outcome.last)
            if forgetting_penalty and outcome.last.shape[0] > 1:
                value -= forgetting_penalty * forgetting(outcome.last)
            values.append(value)
        return float(np.mean(values))

    done = [t for t in study.trials if t.state.is_finished() and not t.user_attrs.get("interrupted")]
    remaining = max(0, trials - len(done))
    study.optimize(objective, n_trials=remaining)
    return study, where


def export_tuned(study, storage_where: str, method: str, sequence_name: str, cards_dir: Path | None = None) -> Path:
    """Write the best trial's values into the card's ``tuned:`` section (the rest of the
    card, comments included, is left as written)."""
    best = study.best_trial
    budget = study.user_attrs.get("budget", {})
    entry = {f"{method}@{sequence_name}": {
        "values": dict(best.params),
        "study": study.study_name, "storage": storage_where, "trial": best.number,
        "objective": float(best.value), "trials": budget.get("trials"), "preset": budget.get("preset"),
        "tuning_seeds": budget.get("tuning_seeds"), "date": _dt.date.today().isoformat(),
        "corl_bench": __version__,
    }}
    path = card_path(method, cards_dir) if cards_dir else card_path(method)
    text = path.read_text()
    existing = (yaml.safe_load(text) or {}).get("tuned") or {}
    existing.update(entry)
    block = "tuned:                          # written by `corl-bench tune --export`; used by `run --tuned`\n"
    block += "\n".join("  " + line for line in yaml.safe_dump(existing, sort_keys=True).splitlines()) + "\n"
    text = re.sub(r"\ntuned:.*\Z", "\n", text, flags=re.S).rstrip("\n") + "\n" + block
    path.write_text(text)
    return path
