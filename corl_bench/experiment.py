"""An experiment: methods x seeds on one sequence, each (method, seed) one job.

Everything a user can get wrong (method, sequence, preset, --set key, task-agnostic
capability) is checked before the first job starts. A job that fails is recorded as
failed with its reason; the other jobs go on and keep their results.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import torch

from corl_bench.config import resolve_config
from corl_bench.data.builders import ensure_sequence_data, missing_inputs
from corl_bench.errors import UsageError
from corl_bench.methods.registry import create_method, method_names
from corl_bench.protocol.driver import RunOutcome, load_datasets, run_method
from corl_bench.results import run_dir, write_json
from corl_bench.sequences import get_sequence


@dataclass
class ExperimentPlan:
    sequence: object
    methods: list[str]
    seeds: list[int]
    configs: dict[str, dict]
    out: Path
    device: str
    task_agnostic: bool


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda asked for, but torch sees no CUDA device")
    if device not in ("cpu", "cuda"):
        raise UsageError(f"unknown device '{device}'; valid: auto, cpu, cuda")
    return device


def parse_list(text: str, what: str) -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise UsageError(f"--{what} needs at least one value")
    return items


def parse_seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in parse_list(text, "seeds")]
    except ValueError as err:
        raise UsageError(f"--seeds expects integers like 0,1,2, got '{text}'") from err


def plan_experiment(
    methods: list[str],
    sequence_name: str,
    seeds: list[int],
    preset: str,
    assignments: list[str] | None = None,
    out: Path | None = None,
    device: str = "cpu",
    task_agnostic: bool = False,
    tuned: bool = False,
    param_budget: int | None = None,
) -> ExperimentPlan:
    sequence = get_sequence(sequence_name)
    sequence.require_available()
    if methods == ["all"]:
        methods = method_names()
    configs = {name: resolve_config(name, sequence, preset, assignments, tuned) for name in methods}
    if param_budget is not None:  # matched capacity: each learner's width fitted to the budget
        from corl_bench.capacity import fit_param_budget

        configs = {name: fit_param_budget(config, sequence, param_budget) for name, config in configs.items()}
    lacking = missing_inputs(sequence, next(iter(configs.values()))["data"]["sources"])
    if lacking:
        raise UsageError(f"sequence '{sequence.name}' cannot run here yet: {lacking}")
    device = resolve_device(device)
    if task_agnostic:
        for name, config in configs.items():
            if create_method(config, sequence, 0, "cpu").needs_task_id:
                raise UsageError(f"method '{name}' needs the task id at evaluation; drop it or --task-agnostic")
    out = Path(out) if out else Path("results") / f"{sequence.name}-{preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    return ExperimentPlan(sequence, methods, seeds, configs, out, device, task_agnostic)


def execute(plan: ExperimentPlan, progress: bool = True, resume: bool = False, on_task_end=None) -> list[RunOutcome]:
    """Run every job; with ``resume``, finished jobs are kept and interrupted ones continue
    from their last finished task."""
    first = next(iter(plan.configs.values()))["run"]
    sources = next(iter(plan.configs.values()))["data"]["sources"]
    dataset_ids = ensure_sequence_data(plan.sequence, first["quality"], first, progress, sources=sources)
    datasets = load_datasets(plan.sequence, dataset_ids)
    write_json(plan.out / "experiment.json", {
        "sequence": plan.sequence.name, "methods": plan.methods, "seeds": plan.seeds,
        "device": plan.device, "task_agnostic": plan.task_agnostic, "datasets": dataset_ids,
    })
    from corl_bench.pretraining import resolve_backbone

    for name, config in plan.configs.items():  # run pre-trains what it lacks
        resolve_backbone(name, config, plan.sequence, config["provenance"]["preset"], progress)
    outcomes = []
    for seed in plan.seeds:
        for name in plan.methods:
            # task-agnostic runs sit beside the task-aware ones, so a report shows both
            label = f"{name}-task-agnostic" if plan.task_agnostic else name
            path = run_dir(plan.out, plan.sequence.name, label, seed)
            if resume and _finished(path):
                outcomes.append(RunOutcome(name, seed, path, "finished", reason="kept (already finished)"))
                continue
            try:
                outcome = run_method(name, plan.sequence, seed, _copy(plan.configs[name]), datasets, dataset_ids,
                                     path, plan.device, plan.task_agnostic, progress, resume=resume,
                                     on_task_end=on_task_end)
            except UsageError:
                raise
            except Exception as err:  # one failing job never loses another job's results
                reason = f"{type(err).__name__}: {err}"
                write_json(path / "status.json", {"status": "failed", "reason": reason,
                                                  "traceback": traceback.format_exc()})
                outcome = RunOutcome(name, seed, path, "failed", reason=reason)
            outcomes.append(outcome)
    return outcomes


def _finished(path: Path) -> bool:
    import json

    status = path / "status.json"
    return status.exists() and json.loads(status.read_text()).get("status") == "finished"


def _copy(config: dict) -> dict:
    import copy

    return copy.deepcopy(config)
