"""Optuna studies over a method's search space, with an equal, recorded budget.

- Sampler: TPE, seeded per draw from ``--seed`` and the draw's index (the trials counted
  before it; :func:`draw_seed`), so trials run sequentially are reproducible, a study
  stopped and resumed draws what an uninterrupted one draws (a trial killed with its
  process is retried with its own parameters), and a resumed study never repeats its first
  draws, as a sampler seeded once per process would.
- Objective: average performance after the last task, on tuning seeds disjoint from the
  evaluation seeds (``seeding.TUNING_SEED_OFFSET + k``), minus ``forgetting_penalty`` x
  forgetting when asked (documented in the study's user attributes).
- Pruning: a median pruner fed the average score over the tasks seen so far after each task,
  from the second task on, once :data:`PRUNER` ``n_startup_trials`` trials have completed.
- Trials: trial k of a study runs under ``trial<k>`` of the study's own directory beside its
  storage (:func:`trial_root`), so two studies of one name on two storages never share one.
- Storage: a journal file under ``results/tuning/`` by default (safe for several local worker
  processes: ``workers``), or any Optuna RDB URL (sqlite for one process, PostgreSQL for many
  machines). Studies resume with ``load_if_exists``; trials killed mid-way are marked failed:
  by heartbeats on RDB storages, by a check of the recorded worker process on journals.
- Budget: completed and pruned trials count; a failed trial is recorded and retried on resume.
  ``tune_all`` gives every continual method the same budget and records it.
- ``--export`` writes the best values into the card's ``tuned:`` section with provenance.
"""

from __future__ import annotations

import datetime as _dt
import json
import re
import socket
from pathlib import Path

import numpy as np
import yaml

from corl_bench import __version__
from corl_bench.config import card_path, load_card
from corl_bench.errors import UsageError
from corl_bench.lock import is_alive, this_process
from corl_bench.metrics import average_performance, forgetting
from corl_bench.seeding import TUNING_SEED_OFFSET

DEFAULT_STORAGE_DIR = Path("results") / "tuning"

# The median pruner's settings, recorded in each study (``pruner``). No pruning on the first
# task's score (``n_warmup_steps``): before a second task a continual strategy's
# hyperparameters (a penalty's coefficient, a memory's size) have had no effect, so ranking on
# it prunes on learning-rate luck and noise. Five completed trials before any is pruned
# (Optuna's default): against the median of two, one lucky evaluation draw cut eight of ten
# trials of a study. Studies begun before this record (2 start-up trials) resume only if no
# trial of theirs was pruned before five had completed: the two pruners differ only there.
PRUNER = {"kind": "median", "n_startup_trials": 5, "n_warmup_steps": 1}
# How the sampler is seeded, recorded in each study (``sampler``). Studies begun before this
# record had one sampler seeded once per process: resumed, they drew their first trials'
# parameters again (ewc-bc and replay-bc on d4rl-m repeated 2 and 4 of them), so such a study
# is only exported, never continued.
SAMPLER = {"kind": "tpe", "seeding": "per-draw"}


def draw_seed(sampler_seed: int, index: int, attempt: int = 0) -> int:
    """The TPE sampler's seed for draw ``index`` of a study (the trials counted before it),
    ``attempt`` the number of earlier trials at that index that failed by themselves."""
    return int(np.random.SeedSequence([sampler_seed, index, attempt]).generate_state(1)[0])


def next_draw(study) -> tuple[int, int]:
    """``(index, attempt)`` of the study's next draw: index = its completed and pruned
    trials; attempt = its trials at that index that failed by themselves (a crashed run: the
    next attempt draws anew). A trial killed with its process (``interrupted``) is not an
    attempt: its retry draws the same parameters."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    index = sum(t.state in (TrialState.COMPLETE, TrialState.PRUNED) for t in trials)
    attempt = sum(
        t.state == TrialState.FAIL
        and not t.user_attrs.get("interrupted")
        and (t.user_attrs.get("draw") or [None])[0] == index
        for t in trials
    )
    return index, attempt


def run_trials(study, objective, n_trials: int, sampler_seed: int) -> None:
    """``n_trials`` trials, each sampled by a TPE sampler seeded for its draw."""
    import optuna

    def drawn(draw):
        def run(trial):
            trial.set_user_attr("draw", list(draw))
            return objective(trial)

        return run

    for _ in range(n_trials):
        draw = next_draw(study)
        study.sampler = optuna.samplers.TPESampler(seed=draw_seed(sampler_seed, *draw))
        study.optimize(drawn(draw), n_trials=1, catch=(RuntimeError,))


def tunable_methods() -> list[str]:
    """Every continual (non-reference) method whose card has a search space: one budget for all."""
    from corl_bench.methods.catalog import describe, method_names

    return [
        n
        for n in method_names()
        if not describe(n)["reference"] and load_card(n).get("search_space")
    ]


def suggest(trial, space: dict) -> list[str]:
    """Card search space -> ``--set`` assignments for one trial."""
    assignments = []
    for key, spec in space.items():
        kind = spec.get("type", "float")
        if kind == "float":
            value = trial.suggest_float(
                key, float(spec["low"]), float(spec["high"]), log=bool(spec.get("log"))
            )
        elif kind == "int":
            value = trial.suggest_int(
                key, int(spec["low"]), int(spec["high"]), log=bool(spec.get("log"))
            )
        elif kind == "categorical":
            value = trial.suggest_categorical(key, list(spec["choices"]))
        else:
            raise UsageError(
                f"search space of {key}: unknown type '{kind}' (float, int, categorical)"
            )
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
    raise UsageError(
        f"unknown storage '{url}'; use a journal (default) or an RDB URL (sqlite:///..., postgresql://...)"
    )


def storage_dir(url: str | None) -> Path:
    """The directory a study's files live in, beside its storage: the default journal's
    directory, a SQLite file's directory, or ``$CORL_BENCH_DATA/tuning`` for a server database."""
    if url is None:
        return DEFAULT_STORAGE_DIR
    if url.startswith("sqlite:///") and url[len("sqlite:///") :] not in ("", ":memory:"):
        return Path(url[len("sqlite:///") :]).expanduser().parent
    from corl_bench.paths import cache_root

    return cache_root() / "tuning"


def trial_root(study, url: str | None) -> Path:
    """Where the study's trials write their runs (``trial<k>`` inside): a directory of this
    study only, beside its storage (:func:`storage_dir`), named by the study and an id drawn
    when the study was created and kept in its user attributes (``trials_dir``). A study of
    the same name on a fresh storage gets a fresh directory; a resumed one finds its own."""
    import uuid

    name = study.user_attrs.get("trials_dir")
    if not name:
        study.set_user_attr("trials_dir", f"{study.study_name}-{uuid.uuid4().hex[:8]}")
        name = study.user_attrs["trials_dir"]
    return storage_dir(url) / name


def mark_worker(trial) -> None:
    """Record which local process runs ``trial`` (host, pid, process start), for
    :func:`fail_stale_trials`."""
    trial.set_user_attr("worker", this_process())


def fail_stale_trials(study) -> list[int]:
    """Mark as failed the running trials whose local worker process is gone; returns their numbers.

    RDB storages do this themselves with heartbeats (any machine); journal files have no
    heartbeat, so a trial records its host and process and a later ``tune`` on the same
    host fails it when that process no longer exists. Trials of other hosts are left alone.
    """
    from optuna.trial import TrialState

    host, failed = socket.gethostname(), []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        worker = trial.user_attrs.get("worker") or {}
        if worker.get("host") == host and not is_alive(worker):
            study._storage.set_trial_user_attr(trial._trial_id, "interrupted", True)
            study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
            failed.append(trial.number)
    return failed


def check_resumable(storage, study_name: str, budget: dict, where: str) -> None:
    """A study resumed (e.g. after its process was killed) must go on with the budget it
    began with, and the pruner of :data:`PRUNER`, or its trials would not compare."""
    try:
        study_id = storage.get_study_id_from_name(study_name)
    except KeyError:  # a new study
        return
    attrs = storage.get_study_user_attrs(study_id)
    before, recorded = attrs.get("budget"), attrs.get("pruner")
    if recorded is None:  # begun with 2 start-up trials: the same pruner from 5 completed on
        from optuna.trial import TrialState

        trials = storage.get_all_trials(study_id, states=(TrialState.COMPLETE, TrialState.PRUNED))
        done = sorted(t.datetime_complete for t in trials if t.state == TrialState.COMPLETE)
        early = [
            t.number
            for t in trials
            if t.state == TrialState.PRUNED
            and sum(d < t.datetime_complete for d in done) < PRUNER["n_startup_trials"]
        ]
        if early:
            raise UsageError(
                f"study '{study_name}' in {where} pruned trials {early} with an older pruner "
                f"(2 start-up trials, now {PRUNER['n_startup_trials']}); its trials would not "
                "compare with a resumed study's: move it aside or name another --study"
            )
    elif recorded != PRUNER:
        raise UsageError(
            f"study '{study_name}' in {where} was begun with pruner {recorded!r} "
            f"(now {PRUNER!r}); name another --study"
        )
    if before:
        differs = [
            key
            for key in ("preset", "sequence", "tuning_seeds", "fixed", "forgetting_penalty")
            if before.get(key) != budget[key]
        ]
        if differs:
            shown = ", ".join(f"{key} {before.get(key)!r} (now {budget[key]!r})" for key in differs)
            raise UsageError(
                f"study '{study_name}' in {where} was begun with {shown}; resume it with the "
                "same options or name another --study"
            )


def _study_name(method: str, sequence_name: str, preset: str, seed: int) -> str:
    return f"{method}-{sequence_name}-{preset}-s{seed}"


def open_study(study_name: str, storage: str | None, sampler_seed: int):
    """The study ``study_name`` in ``storage`` (loaded where it exists, else created),
    maximizing with a seeded TPE sampler; returns it and where it is stored. Loading writes
    nothing: a journal grows only by what a tuning does (``create_study(load_if_exists=True)``
    would append a creation record to it at every resume)."""
    import optuna

    backend, where = storage_for(storage, study_name)
    options = {
        "study_name": study_name,
        "storage": backend,
        "sampler": optuna.samplers.TPESampler(seed=sampler_seed),
        "pruner": optuna.pruners.MedianPruner(
            n_startup_trials=PRUNER["n_startup_trials"], n_warmup_steps=PRUNER["n_warmup_steps"]
        ),
    }
    try:
        study = optuna.load_study(**options)
    except KeyError:  # not there yet (a worker beside this one may be creating it too)
        study = optuna.create_study(direction="maximize", load_if_exists=True, **options)
    return study, where


def set_attr(study, key: str, value) -> None:
    """Record ``value`` under ``key`` in the study unless it is recorded there already (as
    JSON compares it), so resuming a study with the same options leaves its storage as it is."""
    if study.user_attrs.get(key) != json.loads(json.dumps(value)):
        study.set_user_attr(key, value)


def _objective(spec: dict):
    """The trial objective of a study described by ``spec`` (plain values, so a worker
    process can rebuild it)."""
    import optuna

    from corl_bench.experiment import execute, plan_experiment

    space = load_card(spec["method"]).get("search_space") or {}

    def objective(trial):
        mark_worker(trial)
        assignments = list(spec["fixed"]) + suggest(trial, space)
        plan = plan_experiment(
            [spec["method"]],
            spec["sequence"],
            spec["seeds"],
            spec["preset"],
            assignments,
            Path(spec["root"]) / f"trial{trial.number}",
            "cpu",
            param_budget=spec.get("param_budget"),
        )

        def report(task_index: int, last: np.ndarray) -> None:
            trial.report(float(np.nanmean(last[task_index, : task_index + 1])), step=task_index)
            if trial.should_prune():
                raise optuna.TrialPruned()

        outcomes = execute(plan, progress=spec["progress"], on_task_end=report)
        failed = [o for o in outcomes if o.status != "finished"]
        if failed:
            if "TrialPruned" in (failed[0].reason or ""):
                raise optuna.TrialPruned()
            raise RuntimeError(f"trial failed: {failed[0].reason}")
        values = []
        for outcome in outcomes:
            value = average_performance(outcome.last)
            if spec["forgetting_penalty"] and outcome.last.shape[0] > 1:
                value -= spec["forgetting_penalty"] * forgetting(outcome.last)
            values.append(value)
        return float(np.mean(values))

    return objective


def _counted(study) -> int:
    """Trials that count against the budget: completed and pruned (a failed one is retried)."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def _worker(spec: dict, worker: int, trials: int) -> None:
    """One local worker process: its own sampler seed, the shared study, ``trials`` trials."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study, _ = open_study(spec["study"], spec["storage"], spec["seed"] + worker)
    run_trials(study, _objective(spec), trials, spec["seed"] + worker)


def tune(
    method: str,
    sequence_name: str,
    trials: int,
    preset: str = "smoke",
    seed: int = 0,
    storage: str | None = None,
    study_name: str | None = None,
    tuning_seeds: int = 1,
    forgetting_penalty: float = 0.0,
    progress: bool = False,
    out: Path | None = None,
    fixed: list[str] | None = None,
    workers: int = 1,
    param_budget: int | None = None,
):
    """Run the study up to ``trials`` completed or pruned trials; returns ``(study, storage)``.

    ``workers > 1`` starts that many local processes on the one study (a journal file or a
    server database; sqlite is for one process). Worker k samples with seed ``seed + k``,
    and the trials interleave, so only ``workers == 1`` is reproducible trial for trial.
    A trial that fails (a crashed run) is recorded as failed and the study goes on.
    """
    import optuna

    card = load_card(method)
    if not (card.get("search_space") or {}):
        raise UsageError(
            f"method '{method}' has no search_space in its card (references are not tuned)"
        )
    if trials < 1:
        raise UsageError(f"--trials must be at least 1, got {trials}")
    clash = sorted({a.split("=", 1)[0].strip() for a in fixed or []} & set(card["search_space"]))
    if clash:
        raise UsageError(
            f"--set {clash[0]}: is a key of {method}'s search space; the study chooses it"
        )
    if fixed:  # a bad --set stops here, not as a failed trial
        from corl_bench.config import resolve_config
        from corl_bench.sequences import get_sequence

        resolve_config(method, get_sequence(sequence_name), preset, list(fixed))
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if workers > 1 and storage is not None and storage.startswith("sqlite"):
        raise UsageError(
            "sqlite is for one process; with --workers use the default journal or a PostgreSQL URL"
        )
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study_name = study_name or _study_name(method, sequence_name, preset, seed)
    seeds = [TUNING_SEED_OFFSET + seed * 100 + k for k in range(tuning_seeds)]
    backend, where = storage_for(storage, study_name)
    check_resumable(
        backend,
        study_name,
        {
            "preset": preset,
            "sequence": sequence_name,
            "tuning_seeds": seeds,
            "fixed": fixed or [],
            "forgetting_penalty": forgetting_penalty,
        },
        where,
    )
    study, where = open_study(study_name, storage, seed)
    fail_stale_trials(study)
    if study.user_attrs.get("sampler") != SAMPLER:
        if study.trials and _counted(study) < trials:
            raise UsageError(
                f"study '{study_name}' in {where} was begun with a sampler seeded once per "
                "process, which draws its first trials again when resumed; move it aside or "
                "name another --study"
            )
        if not study.trials:
            set_attr(study, "sampler", SAMPLER)
    set_attr(study, "pruner", PRUNER)
    set_attr(
        study,
        "budget",
        {
            "trials": trials,
            "preset": preset,
            "tuning_seeds": seeds,
            "fixed": fixed or [],
            "forgetting_penalty": forgetting_penalty,
            "sequence": sequence_name,
            "workers": workers,
            "sampler_seed": seed,
            "param_budget": param_budget,
        },
    )
    spec = {
        "method": method,
        "sequence": sequence_name,
        "preset": preset,
        "seeds": seeds,
        "fixed": list(fixed or []),
        "forgetting_penalty": forgetting_penalty,
        "progress": progress and workers == 1,
        "study": study_name,
        "storage": storage,
        "seed": seed,
        "param_budget": param_budget,
        "root": str(Path(out) if out else trial_root(study, storage)),
    }
    remaining = max(0, trials - _counted(study))
    if workers == 1 or remaining <= 1:
        run_trials(study, _objective(spec), remaining, seed)
        return study, where
    import multiprocessing

    context = multiprocessing.get_context("spawn")  # torch and forked threads do not mix
    shares = [remaining // workers + (k < remaining % workers) for k in range(workers)]
    processes = [
        context.Process(target=_worker, args=(spec, k, n), name=f"tune-worker-{k}")
        for k, n in enumerate(shares)
        if n > 0
    ]
    for process in processes:
        process.start()
    for process in processes:
        process.join()
    broken = [p.name for p in processes if p.exitcode != 0]
    study, _ = open_study(study_name, storage, seed)
    fail_stale_trials(study)
    if broken:
        raise RuntimeError(
            f"tuning workers {', '.join(broken)} exited with an error; the study keeps its trials "
            "and the same command resumes it"
        )
    return study, where


def tune_all(
    sequence_name: str,
    trials: int,
    preset: str = "smoke",
    seed: int = 0,
    storage: str | None = None,
    tuning_seeds: int = 1,
    forgetting_penalty: float = 0.0,
    progress: bool = False,
    workers: int = 1,
    methods: list[str] | None = None,
    record_dir: Path | None = None,
    param_budget: int | None = None,
    fixed: list[str] | None = None,
):
    """Tune every continual method with a search space (or the subset ``methods``) on one
    budget (trials, preset, seeds, and the ``fixed`` ``--set`` assignments every trial runs
    with, e.g. a per-trial ``run.steps_per_task``), and record that budget and each method's
    study in ``all-baselines-<seq>-<preset>-s<seed>.json``.

    The record is one budget's: a later call with the same budget (another subset, or a
    stopped call resumed) adds its studies to it, and a call with another budget is refused,
    so the record never mixes two budgets. ``left_out`` names the tunable methods not tuned
    on it yet (the runs' own provenance is what the pages' fairness block reads; the record
    is the tuning's account of itself)."""
    from corl_bench.results import write_json

    tunable = tunable_methods()
    methods = methods or tunable
    untunable = [m for m in methods if m not in tunable]
    if untunable:
        raise UsageError(
            f"not a continual method with a search space: {', '.join(untunable)} "
            "(`corl-bench list methods`; references are not tuned)"
        )
    results, record = (
        [],
        {
            "sequence": sequence_name,
            "trials": trials,
            "preset": preset,
            "seed": seed,
            "tuning_seeds": [TUNING_SEED_OFFSET + seed * 100 + k for k in range(tuning_seeds)],
            "forgetting_penalty": forgetting_penalty,
            "workers": workers,
            "param_budget": param_budget,
            "fixed": list(fixed or []),
            "date": _dt.date.today().isoformat(),
            "corl_bench": __version__,
            "studies": {},
        },
    )
    path = (
        Path(record_dir or storage_dir(storage))
        / f"all-baselines-{sequence_name}-{preset}-s{seed}.json"
    )
    if path.exists():
        record["studies"] = _same_budget_studies(path, record)
    for method in methods:
        study, where = tune(
            method,
            sequence_name,
            trials,
            preset,
            seed,
            storage,
            None,
            tuning_seeds,
            forgetting_penalty,
            progress,
            fixed=fixed,
            workers=workers,
            param_budget=param_budget,
        )
        results.append((method, study, where))
        try:
            best = study.best_trial
        except ValueError:  # no completed trial (all pruned or failed)
            best = None
        record["studies"][method] = {
            "study": study.study_name,
            "storage": where,
            "counted_trials": _counted(study),
            "best_trial": None if best is None else best.number,
            "objective": None if best is None else float(best.value),
        }
        record["left_out"] = [m for m in tunable if m not in record["studies"]]
        write_json(path, record)  # after each method: a stopped run still says what it did
    return results, path


# What a record's budget is: every field but when and by which version it was written, and
# what was tuned on it.
_NOT_BUDGET = ("date", "corl_bench", "studies", "left_out")


def _same_budget_studies(path: Path, record: dict) -> dict:
    """The studies of the record at ``path``, which must hold the budget of ``record``."""
    import json

    try:
        before = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"{path}: not a readable tuning record ({err})") from None
    if not isinstance(before, dict):
        raise UsageError(f"{path}: not a tuning record (a JSON object)")
    differs = [key for key in record if key not in _NOT_BUDGET and before.get(key) != record[key]]
    if differs:
        shown = ", ".join(f"{key} {before.get(key)!r} (now {record[key]!r})" for key in differs)
        raise UsageError(
            f"{path} records another budget: {shown}; tune on its budget, or keep this one "
            "apart with another --storage"
        )
    return dict(before.get("studies") or {})


def export_tuned(
    study, storage_where: str, method: str, sequence_name: str, cards_dir: Path | None = None
) -> Path:
    """Write the best trial's values into the card's ``tuned:`` section (the rest of the
    card, comments included, is left as written)."""
    from optuna.trial import TrialState

    best = study.best_trial
    budget = study.user_attrs.get("budget", {})
    states = [t.state for t in study.get_trials(deepcopy=False)]
    entry = {
        f"{method}@{sequence_name}": {
            "values": dict(best.params),
            "study": study.study_name,
            "storage": storage_where,
            "trial": best.number,
            "objective": float(best.value),
            "trials": budget.get("trials"),
            # of the counted trials, how many ran every task and how many the pruner cut
            "complete_trials": states.count(TrialState.COMPLETE),
            "pruned_trials": states.count(TrialState.PRUNED),
            "preset": budget.get("preset"),
            "tuning_seeds": budget.get("tuning_seeds"),
            "workers": budget.get("workers", 1),
            "param_budget": budget.get("param_budget"),
            "fixed": budget.get("fixed") or [],
            "forgetting_penalty": budget.get("forgetting_penalty", 0.0),
            "date": _dt.date.today().isoformat(),
            "corl_bench": __version__,
        }
    }
    path = card_path(method, cards_dir) if cards_dir else card_path(method)
    text = path.read_text()
    existing = (yaml.safe_load(text) or {}).get("tuned") or {}
    existing.update(entry)
    block = (
        "tuned:                          "
        "# written by `corl-bench tune --export`; used by `run --tuned`\n"
    )
    block += (
        "\n".join("  " + line for line in yaml.safe_dump(existing, sort_keys=True).splitlines())
        + "\n"
    )
    text = re.sub(r"\ntuned:.*\Z", "\n", text, flags=re.S).rstrip("\n") + "\n" + block
    path.write_text(text)
    return path
