"""The learning-budget study: how many updates does each learner need to learn a d4rl-m task alone?

Each learner is built exactly as ``corl-bench run`` builds it (its card at the ``quick``
preset, plus ``--set`` overrides), through the harness's own blocks: the method registry,
a guarded ``TaskData`` handle and the evaluator. Every task of d4rl-m is given to it alone,
as the first task of the sequence (the sequence reordered so that the task has index 0:
vqcd trains the masked planner of task 0 with a 1/3 mask, l2m its first modulator),
trained through ``begin_task`` / ``train_steps`` and evaluated at each point of ``--points``
(one run per (learner, task, seed)). The rows:

- ``bc``: the MLP behaviour-cloning learner (``separate``);
- ``diffuser-pad``: the diffuser learner on zero-padded, Gaussian-normalized states
  (``vqcd`` with ``method.alignment=pad``, ``method.strategy=finetune``);
- ``diffuser-qsa``: the diffuser learner in QSA's aligned space (``vqcd`` with
  ``method.strategy=finetune``);
- ``vqcd-task0``: vqcd as it is, masks and all, on its first task;
- ``dt``: l2m's Decision Transformer: ``dt [strategy.backbone=pretrained]`` on the backbone
  L2M assumes (pre-trained on data sharing no behaviour policy with d4rl-m's, then frozen,
  the task learned by its modulator; pre-trained first if not cached), plain ``dt`` on l2m's
  first-task backbone (trained on the task itself).

A row's records count only at its learner's current revision (``REVISIONS``: bumped, with
a note, by any change to what the learner computes at ``quick``); the page lists older
revisions apart, as superseded, and ``--resume`` redoes their evaluations.

``--set key=value`` overrides are part of a row's identity (``diffuser-pad
[learner.prediction=x0]`` is another row). ``--also key=value`` adds, for a setting that
changes only how a trained learner acts (``EVALUATION_ONLY``: the DT's
``learner.action_selection``), a row evaluated on the very states the row trains, so that
comparing the two costs evaluations, not trainings; from a kept state, the variant is first
evaluated at that state's point. ``run.steps_per_task`` is set to the largest
point, so what depends on the task's budget (QSA's fitting steps, schedules) is what a run
with that budget would get; evaluation uses 10 episodes (``--episodes``).

Every finished (row, task, seed, point) evaluation is appended to
``results/learning-budget/records.jsonl`` (committed), with the score, mean return, each
episode's length (where a Hopper or Walker2d policy falls), the training seconds so far,
the one-step plan error of diffusion planners (RMSE of s_hat_{t+1} against the data's
s_{t+1} on 256 fixed dataset windows, next to predicting no change) and where it ran.
The page ``results/learning-budget-d4rl-m.md`` and its figure are regenerated from those
records alone (``--page-only``; byte-identical on a rerun). A run's state after each
evaluation is kept beside the records (``checkpoints/``, not committed), so an interrupted
or extended run (a larger point later) continues from its last evaluation.

    corl-bench data build --seq d4rl-m --preset quick
    python benchmarks/scripts/learning_budget.py --resume  # the default plan, in priority order
    python benchmarks/scripts/learning_budget.py --learners bc,diffuser-pad --tasks hopper \\
        --seeds 0 --points 1000,2000 --set learner.prediction=x0
    python benchmarks/scripts/learning_budget.py --learners dt --tasks halfcheetah --seeds 0 \\
        --points 5000,10000 --set alignment.normalize=first_task \\
        --also learner.action_selection=mean --resume --here
    python benchmarks/scripts/learning_budget.py --page-only

Without ``--resume`` an evaluation already in the records is an error (one record per
evaluation, or with ``--here`` per evaluation and host). Each host builds its own d4rl-m
data, so the page compares a learner with BC only on records of one host; ``--here``
redoes on this host what another made (the BC references of this host's rows, say). Wall
times are this machine's (one torch thread unless CORL_BENCH_THREADS).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from corl_bench.config import resolve_config
from corl_bench.data import store
from corl_bench.data.builders import default_quality, task_dataset_id
from corl_bench.errors import UsageError
from corl_bench.methods.catalog import create_method
from corl_bench.paths import PROJECT_ROOT
from corl_bench.presets import get_preset
from corl_bench.pretraining import resolve_backbone
from corl_bench.protocol.evaluator import Evaluator
from corl_bench.protocol.guard import TaskData
from corl_bench.seeding import seed_everything
from corl_bench.sequences import SequenceSpec, get_sequence

SEQUENCE = "d4rl-m"
PRESET = "quick"
RESULTS = PROJECT_ROOT / "results"
RECORDS = RESULTS / "learning-budget" / "records.jsonl"
PAGE = RESULTS / "learning-budget-d4rl-m.md"
FIGURE = RESULTS / "learning-budget-d4rl-m.png"
COMMAND = "python benchmarks/scripts/learning_budget.py"
POINTS = (1000, 2000, 5000, 10000, 20000)
SEEDS = (0, 1, 2)
PLAN_WINDOWS = 256

# row name -> (method card, the --set overrides that build it)
LEARNERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "bc": ("separate", ()),
    "diffuser-pad": ("vqcd", ("method.alignment=pad", "method.strategy=finetune")),
    "diffuser-qsa": ("vqcd", ("method.strategy=finetune",)),
    "vqcd-task0": ("vqcd", ()),
    "dt": ("l2m", ()),
}

# A row's records count only while its learner's code and quick preset are what made them:
# a change that alters what a learner computes bumps its revision here (with a note), and the
# page lists the older revisions' rows apart, as superseded.
REVISIONS: dict[str, dict[int, str]] = {
    "bc": {1: "the BC learner with per-task heads"},
    "diffuser-pad": {
        1: "quick preset with epsilon prediction; padded state dims noised and sampled",
        2: "quick preset with x0 prediction; padded state dims not diffused",
    },
    "diffuser-qsa": {
        1: "quick preset with epsilon prediction",
        2: "quick preset with x0 prediction; QSA's state latents divided by rho",
        3: "quick preset with x0 prediction; QSA's state latents standardized per task; QSA "
        "fitted 10,000 steps (the study's budget x steps_ratio)",
        4: "as revision 3, QSA fitted 5,000 steps (quick's alignment.steps)",
    },
    "vqcd-task0": {
        1: "quick preset with epsilon prediction",
        2: "quick preset with x0 prediction; QSA's state latents divided by rho",
        3: "quick preset with x0 prediction; QSA's state latents standardized per task; QSA "
        "fitted 10,000 steps (the study's budget x steps_ratio)",
        4: "as revision 3, QSA fitted 5,000 steps (quick's alignment.steps)",
    },
    "dt": {
        1: "l2m's DT as of its L2M fixes",
        2: "the MLP's activation L2M's configs set (exact GELU, not GPT-2's tanh form)",
    },
}


# Settings that change only how a trained learner acts, never its training: ``--also KEY=VALUE``
# evaluates each point a second time with one of them, recorded as the row with the setting
# added (``dt [..., learner.action_selection=mean]``), on the same trained state, so a
# variant costs an evaluation, not a training. The keys are those the learners declare
# (``Learner.evaluation_only``) that a trained learner can switch (a ``set_<key>`` method);
# each maps to that setter.
def _switchable_evaluation_keys() -> dict[str, str]:
    from corl_bench.methods.registry import registered

    return {
        f"learner.{key}": f"set_{key}"
        for learner in registered("learner").values()
        for key in learner.evaluation_only
        if callable(getattr(learner, f"set_{key}", None))
    }


EVALUATION_ONLY: dict[str, str] = _switchable_evaluation_keys()


def evaluation_variants(sets: tuple[str, ...], also: list[str]) -> list[tuple[str, ...]]:
    """The row's own overrides, then one variant per ``--also`` setting."""
    return [tuple(sets)] + [tuple(sets) + (assignment,) for assignment in also]


def _apply_evaluation_setting(method, assignment: str | None) -> list:
    """Apply an evaluation-only ``KEY=VALUE`` to every learner of the method (None: nothing);
    returns what restores the previous values."""
    if assignment is None:
        return []
    key, value = assignment.split("=", 1)
    setter = EVALUATION_ONLY[key]
    restore = []
    for learner in method.strategy.learners():
        previous = getattr(learner, key.split(".", 1)[1])
        getattr(learner, setter)(value)
        restore.append((learner, setter, previous))
    return restore


def _restore_evaluation_setting(restore: list) -> None:
    for learner, setter, previous in restore:
        getattr(learner, setter)(previous)


def revision(record: dict) -> int:
    """The learner revision a record was made at (records before revisions existed: 1)."""
    return int(record.get("revision", 1))


def current(record: dict) -> bool:
    return revision(record) == max(REVISIONS[record["learner"]])


# the default plan, most informative first: on seed 0 up to 5k updates, task by task, BC (cheap,
# the reference), the diffuser on padded states and in QSA's space, vqcd's task-0 planner and
# the DT on the pre-trained backbone L2M assumes; then seeds 1-2 up to 5k (the quick budget,
# 2k, and the 0.8x-BC targets read over three seeds); then 10k and 20k on every seed; then the
# DT on l2m's first-task backbone (what l2m trains without pre-training data). A plan entry
# is (row, --set overrides, seeds, points, tasks or None for all). Options explored on one
# seed (QSA's latent scale, the prediction target, dim_mults) are run with --learners/--set.
_FIRST = [
    ("bc", ()),
    ("diffuser-pad", ()),
    ("diffuser-qsa", ()),
    ("vqcd-task0", ()),
    ("dt", ("strategy.backbone=pretrained",)),
]
_TASKS = ("hopper", "walker2d", "halfcheetah")
DEFAULT_PLAN = [
    *[(name, sets, (0,), POINTS[:3], (task,)) for task in _TASKS for name, sets in _FIRST],
    *[(name, sets, (1, 2), POINTS[:3], None) for name, sets in _FIRST],
    *[(name, sets, SEEDS, POINTS, None) for name, sets in _FIRST],
    ("dt", (), SEEDS, POINTS[:3], None),
]


# ------------------------------------------------------------------------------------------
# records
# ------------------------------------------------------------------------------------------
def row_key(name: str, sets: tuple[str, ...]) -> str:
    return name + (f" [{', '.join(sorted(sets))}]" if sets else "")


def load_records(path: Path | None = None) -> list[dict]:
    path = path or RECORDS
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def append_record(record: dict, path: Path | None = None) -> None:
    path = path or RECORDS
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as out:
        out.write(json.dumps(record, sort_keys=True) + "\n")


def _machine() -> str:
    cores = os.cpu_count()
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {cores} cores, torch threads {torch.get_num_threads()}"


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=PROJECT_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!results"],
            cwd=PROJECT_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return out + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ------------------------------------------------------------------------------------------
# one run: a learner on one task alone, evaluated at each point
# ------------------------------------------------------------------------------------------
def first_task_sequence(sequence: SequenceSpec, task_name: str) -> SequenceSpec:
    """The sequence with ``task_name`` moved to the front (indices renumbered): a task
    learned alone is the first task a continual method sees."""
    names = sequence.task_names
    if task_name not in names:
        raise UsageError(
            f"--tasks: {task_name} is not a task of {sequence.name} ({', '.join(names)})"
        )
    order = [names.index(task_name)] + [i for i, n in enumerate(names) if n != task_name]
    tasks = tuple(dataclasses.replace(sequence.tasks[i], index=k) for k, i in enumerate(order))
    return dataclasses.replace(sequence, tasks=tasks)


def _checkpoint_path(key: str, task: str, seed: int, last_point: int, rev: int) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in key)
    name = f"{safe}__{task}__seed{seed}__max{last_point}__r{rev}.pt"
    return RECORDS.parent / "checkpoints" / name


def _plan_error(method, handle: TaskData, task_index: int) -> dict | None:
    """One-step plan error of a diffusion planner on fixed dataset windows (None otherwise)."""
    learner = method.strategy.learner_for(task_index)
    if not hasattr(learner, "plan"):
        return None
    batch = method.aligned_batch(handle, np.random.default_rng(12345), PLAN_WINDOWS, 0)
    states, following = (
        batch["window"][:, 0],
        batch["window"][:, 1],
    )  # a window's first pair is always real
    was_training = learner.training
    learner.eval()
    with torch.no_grad():
        task = torch.full((states.shape[0],), task_index, dtype=torch.long)
        plan = learner.plan(states, generator=torch.Generator().manual_seed(0), task=task)
    learner.train(was_training)
    rmse = float((plan[:, 1] - following).square().mean().sqrt())
    still = float((states - following).square().mean().sqrt())
    return {"plan_error": rmse, "no_change_error": still}


def study_dataset_id(task, sequence: SequenceSpec) -> str:
    return task_dataset_id(
        task, task.quality or default_quality(sequence), get_preset(PRESET)["run"]
    )


def data_digest(dataset_id: str) -> str:
    """The first 12 hex digits of the dataset's build digest (:func:`store.digest`): which
    build of the task's data a record was made on."""
    return (store.digest(dataset_id) or "-")[:12]


def host(record: dict) -> str:
    """The CPU a record ran on (its machine string before the core count): the study's
    records from one host share its data build (each host builds d4rl-m itself; the
    records' ``data`` digests, where present, say which build)."""
    return record["machine"].split(",")[0]


def build_run(name: str, sets: tuple[str, ...], task_name: str, seed: int, budget: int = 0):
    """One (row, task, seed) run as built before its first update: (method after
    ``begin_task``, its guarded data handle, the task, the reordered sequence, the run config,
    the path of its kept state). ``budget`` is its ``run.steps_per_task`` (default: the
    study's largest point, which every study run uses)."""
    card, base_sets = LEARNERS[name]
    budget = budget or max(POINTS)
    sequence = first_task_sequence(get_sequence(SEQUENCE), task_name)
    task = sequence.tasks[0]
    config = resolve_config(
        card, sequence, PRESET, [*base_sets, *sets, f"run.steps_per_task={budget}"]
    )
    # a row with strategy.backbone=pretrained loads (or first pre-trains) the backbone a
    # run of this config would load, as corl-bench run does before its jobs
    resolve_backbone(card, config, sequence, PRESET, progress=False)
    data = store.load(study_dataset_id(task, sequence))
    seed_everything(seed)  # as the driver does before it builds a method
    method = create_method(config, sequence, seed)
    handle = TaskData([task], [data], phase=0)
    method.begin_task(task, handle)
    ckpt = _checkpoint_path(row_key(name, sets), task_name, seed, budget, max(REVISIONS[name]))
    return method, handle, task, sequence, config["run"], ckpt


def run_one(
    name: str,
    sets: tuple[str, ...],
    task_name: str,
    seed: int,
    points: list[int],
    done: set,
    episodes: int,
    log,
    also: list[str] | None = None,
) -> list[dict]:
    """Train one (row, task, seed) run to max(points), evaluating at each point not in
    ``done``, and each ``also`` variant (an evaluation-only setting) on the same state."""
    also = list(also or [])
    variants = evaluation_variants(sets, also)
    key = row_key(name, sets)
    budget = max(max(points), max(POINTS))
    method, handle, task, sequence, run, ckpt = build_run(name, sets, task_name, seed, budget)
    evaluator = Evaluator(
        sequence,
        episodes,
        episodes,
        seed,  # every episode in one batch of envs
        reference_scores=run.get("reference_scores"),
    )
    # continue from the kept state if it lies before the first point still to do (a state
    # past an undone point, e.g. another host's point redone with --here, is not used)
    updates, train_s, loss = 0, 0.0, None  # loss: the last training loss (None: not known)
    rev = max(REVISIONS[name])
    todo = [
        p
        for p in points
        if any((row_key(name, v), task_name, seed, p) not in done for v in variants)
    ]
    if ckpt.exists() and todo:
        state = torch.load(ckpt, weights_only=False)
        # the kept state is the one at its point: a variant still to do there is evaluated on
        # it; a row's own point still to do there (never the case on one host) as well
        if state["updates"] < min(todo) or (also and state["updates"] == min(todo)):
            method.load_state_dict(state["method"])
            torch.set_rng_state(state["torch_rng"])
            updates, train_s = int(state["updates"]), float(state["train_s"])
            loss = state.get("loss")
            log(f"  continuing {key} / {task_name} / seed {seed} from {updates} updates")

    def evaluate(sets, extra, point: int, loss, train_s: float) -> dict:
        """Evaluate the trained state at ``point`` as the row ``name [sets]`` (``extra``: the
        evaluation-only setting the variant adds, applied for this evaluation only); append
        and return its record."""
        key = row_key(name, sets)
        restore = _apply_evaluation_setting(method, extra)
        try:
            started = time.perf_counter()
            score = evaluator.evaluate_task(method, task)
            eval_s = time.perf_counter() - started
        finally:
            _restore_evaluation_setting(restore)
        record = {
            "row": key,
            "learner": name,
            "revision": rev,
            "method": LEARNERS[name][0],
            "overrides": sorted(sets),
            "task": task_name,
            "seed": seed,
            "updates": point,
            "score": score.score,
            "mean_return": score.mean_return,
            "episodes": score.episodes,
            "loss": loss,
            "train_s": round(train_s, 2),
            "eval_s": round(eval_s, 2),
            "s_per_update": train_s / point,
            "commit": _commit(),
            "machine": _machine(),
            "data": data_digest(study_dataset_id(task, sequence)),
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        }
        if extra is not None:
            record["evaluation_only"] = [extra]
        plan = _plan_error(method, handle, task.index)
        if plan is not None:
            record.update({k: round(v, 4) for k, v in plan.items()})
        append_record(record)
        log(
            f"  {key} / {task_name} / seed {seed} / {point}: score {score.score:.3f} "
            f"(return {score.mean_return:.0f}), {train_s / point * 1000:.0f} ms/update, "
            f"eval {eval_s:.0f} s"
            + (
                f", plan error {plan['plan_error']:.3f} (no change {plan['no_change_error']:.3f})"
                if plan
                else ""
            )
        )
        return record

    records = []
    for point in sorted(points):
        if point < updates or (point == updates and point not in todo):
            continue
        if point > updates:
            started = time.perf_counter()
            loss = method.train_steps(point - updates)["loss"]
            train_s += time.perf_counter() - started
            updates = point
        for variant, extra in zip(variants, [None, *also]):
            variant_key = row_key(name, variant)
            if (variant_key, task_name, seed, point) in done:
                continue
            records.append(evaluate(variant, extra, point, loss, train_s))
        if updates < budget:  # a run that reached the budget is never continued
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            torch.save(
                {
                    "updates": updates,
                    "train_s": train_s,
                    "loss": loss,
                    "method": method.state_dict(),
                    "torch_rng": torch.get_rng_state(),
                },
                ckpt,
            )
        else:
            ckpt.unlink(missing_ok=True)
    evaluator.close()
    return records


# ------------------------------------------------------------------------------------------
# the page
# ------------------------------------------------------------------------------------------
def _row_order(key: str) -> tuple:
    """Rows in LEARNERS' order, each learner's variants after it by name (a row's
    evaluation-only variants right after it: ``dt [a]`` before ``dt [a, b]``)."""
    name = key.split(" ")[0]
    return (list(LEARNERS).index(name) if name in LEARNERS else 99, key.rstrip("]"))


def _cell(values: list[float]) -> str:
    if not values:
        return ""
    mean = float(np.mean(values))
    if len(values) == 1:
        return f"{mean:.3f} (n=1)"
    return f"{mean:.3f} ± {float(np.std(values, ddof=1)):.3f} (n={len(values)})"


def _tables(records: list[dict], level: str = "##") -> list[str]:
    """One table per task: a row per (learner, overrides), a column per update count."""
    tasks = [t for t in get_sequence(SEQUENCE).task_names if any(r["task"] == t for r in records)]
    rows = sorted(
        {r["row"] for r in records},
        key=_row_order,
    )
    points = sorted({r["updates"] for r in records})
    lines = []
    for task in tasks:
        lines += [
            f"{level} {task}",
            "",
            "| learner | "
            + " | ".join(f"{p:,} updates" for p in points)
            + " | s / update | plan error / no change (last point) |",
            "|---|" + "---|" * (len(points) + 2),
        ]
        for key in rows:
            mine = [r for r in records if r["row"] == key and r["task"] == task]
            if not mine:
                continue
            cells = [_cell([r["score"] for r in mine if r["updates"] == p]) for p in points]
            last = max(r["updates"] for r in mine)
            at_last = [r for r in mine if r["updates"] == last]
            speed = np.mean([r["s_per_update"] for r in at_last])
            plans = [
                r["plan_error"] / r["no_change_error"]
                for r in at_last
                if r.get("plan_error") is not None
            ]
            plan = f"{np.mean(plans):.2f} (at {last:,})" if plans else "-"
            lines.append(f"| {key} | " + " | ".join(cells) + f" | {speed:.3f} | {plan} |")
        lines.append("")
    return lines


TARGET = 0.8  # issue 17: every learner within 0.8x the BC learner's score on each task


def _against_bc(records: list[dict]) -> list[str]:
    """Each learner's mean score over BC's at the same task and point, on the (seed, host)
    pairs both have (a learner and BC on one host's data build), and the first point at
    which it reaches :data:`TARGET`."""
    tasks = [t for t in get_sequence(SEQUENCE).task_names if any(r["task"] == t for r in records)]
    points = sorted({r["updates"] for r in records})
    bc = {
        (r["task"], r["updates"], r["seed"], host(r)): r["score"]
        for r in records
        if r["row"] == "bc"
    }
    rows = sorted(
        {r["row"] for r in records if r["learner"] != "bc"},
        key=_row_order,
    )
    lines = [
        "## Against BC",
        "",
        "A learner's mean score over `bc`'s at the same task and number of updates, on the "
        "seeds both have on the same host (n pairs): each host builds its own d4rl-m data, "
        "and on one seed BC's Hopper score differs by up to 2x between two builds, so a "
        "learner is compared with BC on the data it was trained on. The target is "
        f"{TARGET}x BC within 10,000 updates. The last "
        "column is the first point from which on every measured point reaches it (a budget "
        "one can choose), or the last point measured when the last one misses it. Where a "
        "row misses it, why is measured in the learner's card (the padded planner on Hopper, "
        "which imitates the behaviour's falling gait as BC does: "
        "[docs/methods/vqcd.md](../docs/methods/vqcd.md"
        "#the-padded-planner-on-hopper-030-as-bc-on-the-same-data), "
        "with `benchmarks/scripts/planner_eval.py`).",
        "",
        "| learner | task | " + " | ".join(f"{p:,}" for p in points) + f" | {TARGET}x BC from |",
        "|---|---|" + "---|" * (len(points) + 1),
    ]
    for key in rows:
        for task in tasks:
            mine = {
                (r["updates"], r["seed"], host(r)): r["score"]
                for r in records
                if r["row"] == key and r["task"] == task
            }
            if not mine:
                continue
            cells, ratios = [], []
            for point in points:
                pairs = sorted((s, h) for (p, s, h) in mine if p == point and (task, p, s, h) in bc)
                reference = (
                    float(np.mean([bc[(task, point, s, h)] for s, h in pairs])) if pairs else 0
                )
                if not pairs or reference <= 0:
                    cells.append("")
                    continue
                ratio = float(np.mean([mine[(point, s, h)] for s, h in pairs])) / reference
                cells.append(f"{ratio:.2f} (n={len(pairs)})")
                ratios.append((point, ratio))
            held = None  # the first point from which on every compared point reaches TARGET
            for point, ratio in reversed(ratios):
                if ratio < TARGET:
                    break
                held = point
            if held is not None:
                verdict = f"{held:,}"
            elif ratios:
                verdict = f"not at {ratios[-1][0]:,}"
            else:
                verdict = "no BC run to compare"
            lines.append(f"| {key} | {task} | " + " | ".join(cells) + f" | {verdict} |")
    return lines + [""]


def _label(index: int) -> str:
    return chr(ord("A") + index)


def _where(records: list[dict], machines: list[str]) -> list[str]:
    """Which machine made which records: each machine builds its own d4rl-m data, and
    MuJoCo's last-bit differences give other episodes, so a plan error (and a wall time) is
    comparable only between records of one machine; scores are draws of the same
    distribution."""
    label = {m: _label(i) for i, m in enumerate(machines)}
    tasks = [t for t in get_sequence(SEQUENCE).task_names if any(r["task"] == t for r in records)]
    lines = [
        "## Where the records ran",
        "",
        "Each machine builds its own d4rl-m data (the same generator and seeds; MuJoCo's "
        "last-bit differences give other episodes): scores are draws of one distribution, "
        "but a plan error or a wall time compares only between records of one machine "
        "(machines as labelled at the top). Records per machine, seeds in brackets:",
        "",
        "| learner | " + " | ".join(tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    for key in sorted({r["row"] for r in records}, key=_row_order):
        cells = []
        for task in tasks:
            parts = []
            for machine in machines:
                here = [
                    r
                    for r in records
                    if r["row"] == key and r["task"] == task and r["machine"] == machine
                ]
                if here:
                    seeds = ",".join(str(s) for s in sorted({r["seed"] for r in here}))
                    parts.append(f"{label[machine]}: {len(here)} ({seeds})")
            cells.append(", ".join(parts))
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return lines + [""]


def render_page(records: list[dict]) -> str:
    """The markdown page, a pure function of the records: the current revision of every
    learner in the tables and the figure, older revisions apart (superseded)."""
    commits = sorted({r["commit"] for r in records})
    machines = sorted({r["machine"] for r in records})
    dates = sorted(r["date"] for r in records)
    lines = [
        "# Learning budget on d4rl-m: each learner on each task alone",
        "",
        f"- command: `{COMMAND} --resume` (page only: `{COMMAND} --page-only`)",
        f"- commit{'s' if len(commits) > 1 else ''}: {', '.join(commits) or '-'}",
        f"- dates: {dates[0]} to {dates[-1]}" if dates else "- dates: -",
        f"- machine{'s' if len(machines) > 1 else ''}: "
        + ("; ".join(f"{_label(i)} = {m}" for i, m in enumerate(machines)) or "-"),
        f"- preset `{PRESET}` (its data and learner scaling), "
        "`run.steps_per_task` = the largest point; "
        "score = D4RL-normalized return of the evaluator's episodes; "
        "mean ± sample std over the records (n: one per seed and host; a seed run on two "
        "hosts counts twice)",
        "",
        "Rows: `bc` = the MLP BC learner (`separate`); `diffuser-pad` = the diffuser learner "
        "on padded states (`vqcd`, `method.alignment=pad`, `method.strategy=finetune`); "
        "`diffuser-qsa` = the diffuser learner in QSA's space "
        "(`vqcd`, `method.strategy=finetune`); `vqcd-task0` = vqcd's masked planner "
        "of its first task; `dt` = l2m's Decision Transformer on its first-task backbone, "
        "`dt [strategy.backbone=pretrained]` on a backbone pre-trained on d4rl-m's random and "
        "expert levels (`corl-bench pretrain --method l2m --on d4rl-disjoint-levels`), frozen, "
        "the task learned by its modulator. Brackets: `--set` overrides; a row whose brackets "
        "add an evaluation-only setting (`learner.action_selection`: how the DT picks each "
        "action token; argmax is L2M's and the card's) was evaluated on the very trained "
        "states of the row without it (`--also`), so the two differ only in how they act.",
        "",
    ]
    live = [r for r in records if current(r)]
    lines += _tables(live)
    lines += _against_bc(live)
    lines += ["![learning curves](learning-budget-d4rl-m.png)", ""]
    if len(machines) > 1:
        lines += _where(live, machines)
    old = sorted({(r["learner"], revision(r)) for r in records if not current(r)})
    if old:
        lines += [
            "## Superseded rows",
            "",
            "Made before a change to what the learner computes; kept for the record, not "
            "comparable with the tables above.",
            "",
        ]
        for learner, rev in old:
            lines += [f"### {learner}, revision {rev}: {REVISIONS[learner][rev]}", ""]
            lines += _tables(
                [r for r in records if r["learner"] == learner and revision(r) == rev], "####"
            )

    return "\n".join(lines)


def render_figure(records: list[dict], path: Path) -> None:
    import matplotlib

    records = [r for r in records if current(r)]
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matplotlib.rcParams["svg.hashsalt"] = "learning-budget"
    tasks = [t for t in get_sequence(SEQUENCE).task_names if any(r["task"] == t for r in records)]
    fig, axes = plt.subplots(
        1, max(len(tasks), 1), figsize=(4 * max(len(tasks), 1), 3.2), squeeze=False
    )
    for ax, task in zip(axes[0], tasks):
        for key in sorted({r["row"] for r in records if r["task"] == task}):
            mine = [r for r in records if r["row"] == key and r["task"] == task]
            points = sorted({r["updates"] for r in mine})
            means = [np.mean([r["score"] for r in mine if r["updates"] == p]) for p in points]
            ax.plot(points, means, marker="o", markersize=3, label=key)
        ax.set_xscale("log")
        ax.set_title(task)
        ax.set_xlabel("updates")
        ax.set_ylabel("score")
    axes[0][-1].legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)


def write_page(records: list[dict]) -> None:
    PAGE.parent.mkdir(parents=True, exist_ok=True)
    PAGE.write_text(render_page(records))
    if records:
        render_figure(records, FIGURE)


def refresh_page() -> None:
    """The page and figure from every record, one writer at a time. Two study processes
    (two lanes of one study) each rewrite them after each evaluation; without the lock the
    later writer could write what it read before the other's record was appended, and the
    page would lack a record the file holds."""
    import fcntl  # POSIX, as the harness's process checks are

    RECORDS.parent.mkdir(parents=True, exist_ok=True)
    with open(RECORDS.parent / ".page.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        write_page(load_records())


# ------------------------------------------------------------------------------------------
# the command
# ------------------------------------------------------------------------------------------
def _plan_from_args(args) -> list[tuple]:
    if not (args.learners or args.seeds or args.points or args.assignments):
        return DEFAULT_PLAN
    names = [n.strip() for n in (args.learners or ",".join(LEARNERS)).split(",") if n.strip()]
    unknown = [n for n in names if n not in LEARNERS]
    if unknown:
        raise UsageError(f"--learners: unknown {', '.join(unknown)}; valid: {', '.join(LEARNERS)}")
    seeds = tuple(int(s) for s in args.seeds.split(",")) if args.seeds else SEEDS
    points = tuple(sorted(int(p) for p in args.points.split(","))) if args.points else POINTS
    if any(p < 1 for p in points):
        raise UsageError("--points must be positive update counts")
    return [(name, tuple(args.assignments), seeds, points, None) for name in names]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--learners", default=None, help=f"comma list of {', '.join(LEARNERS)} (default: the plan)"
    )
    parser.add_argument("--tasks", default=None, help="comma list of d4rl-m tasks (default: all)")
    parser.add_argument("--seeds", default=None, help="comma list (default 0,1,2)")
    parser.add_argument(
        "--points", default=None, help="comma list of update counts (default 1000,...,20000)"
    )
    parser.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="card override for every selected learner (part of the row's name)",
    )
    parser.add_argument(
        "--also",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="evaluate each point again with this evaluation-only setting "
        f"({', '.join(EVALUATION_ONLY)}), as its own row, on the same trained state",
    )
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument(
        "--resume", action="store_true", help="skip evaluations already in the records"
    )
    parser.add_argument(
        "--here",
        action="store_true",
        help="count as done only evaluations made on this host (its own data build): "
        "to give a learner's records a BC reference on the same data",
    )
    parser.add_argument(
        "--page-only", action="store_true", help="regenerate the page from the records only"
    )
    parser.add_argument(
        "--results", default=None, help="another results folder (a trial run; default results/)"
    )
    args = parser.parse_args(argv)
    if args.results:
        global RECORDS, PAGE, FIGURE
        root = Path(args.results)
        RECORDS, PAGE, FIGURE = (
            root / "learning-budget" / "records.jsonl",
            root / PAGE.name,
            root / FIGURE.name,
        )
    try:
        if args.page_only:
            refresh_page()
            return 0
        torch.set_num_threads(int(os.environ.get("CORL_BENCH_THREADS", "1")))
        plan = _plan_from_args(args)
        for assignment in args.also:
            if assignment.split("=", 1)[0] not in EVALUATION_ONLY or "=" not in assignment:
                raise UsageError(
                    f"--also {assignment!r}: only an evaluation-only KEY=VALUE "
                    f"({', '.join(EVALUATION_ONLY)})"
                )
        tasks = (
            [t.strip() for t in args.tasks.split(",")]
            if args.tasks
            else get_sequence(SEQUENCE).task_names
        )
        for task in tasks:
            first_task_sequence(
                get_sequence(SEQUENCE), task
            )  # an unknown task fails before any training
        here = host({"machine": _machine()})
        done = {
            (r["row"], r["task"], r["seed"], r["updates"])
            for r in load_records()
            if current(r) and (not args.here or host(r) == here)
        }
        wanted = {
            (row_key(name, variant), task, seed, p)
            for name, sets, seeds, points, only in plan
            for variant in evaluation_variants(sets, args.also)
            for seed in seeds
            for task in tasks
            if only is None or task in only
            for p in points
        }
        if not args.resume and wanted & done:
            raise UsageError(
                f"{len(wanted & done)} of these evaluations are already in {RECORDS.name}: "
                "pass --resume to skip them"
            )
        for name, sets, seeds, points, only in plan:
            key = row_key(name, sets)
            for seed in seeds:
                for task in [t for t in tasks if only is None or t in only]:
                    todo = [
                        p
                        for p in points
                        if any(
                            (row_key(name, v), task, seed, p) not in done
                            for v in evaluation_variants(sets, args.also)
                        )
                    ]
                    if not todo:
                        continue
                    print(
                        f"{key} / {task} / seed {seed}: points {', '.join(map(str, todo))}",
                        flush=True,
                    )
                    for record in run_one(
                        name,
                        sets,
                        task,
                        seed,
                        list(points),
                        done,
                        args.episodes,
                        lambda line: print(line, flush=True),
                        also=args.also,
                    ):
                        done.add((record["row"], record["task"], record["seed"], record["updates"]))
                    refresh_page()
        refresh_page()
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
