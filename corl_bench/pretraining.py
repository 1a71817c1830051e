"""Backbone pre-training for methods that modulate a pre-trained model (L2M).

``corl-bench pretrain --method l2m --on SOURCE --seq SEQ`` trains the method's learner on a
pre-training set, jointly (task-balanced batches), and caches the backbone's weights under
``$CORL_BENCH_DATA/backbones/``. L2M pre-trains on tasks outside the evaluation sequence, so
a source must share no behaviour policy with the sequence's data: every source is checked
against the sequence's datasets (the policies each quality level is rolled out by, from the
shipped ``levels.json``), and one that overlaps is refused. Sources:

- ``mt40``: Meta-World MT50 minus the CW10 tasks, scripted-expert data (what L2M does for CW);
- ``d4rl-disjoint-levels``: the same MuJoCo envs at every quality level whose behaviour
  policies the sequence's level does not use (for d4rl-m, medium: random and expert; for
  d4rl-mr: expert, since medium-replay holds the random warm-up; for d4rl-me: random). For
  d4rl-fr there is none: full-replay holds rollouts of every snapshot and the random warm-up;
- ``d4rl-levels:L1,L2``: the levels named, refused when one overlaps the sequence's;
- ``d4rl-other-levels``: every other level; refused wherever it overlaps (for d4rl-m it
  holds medium-replay, whose last stretch is rolled out by the medium snapshot itself);
- ``first-task``: no pre-training: the backbone is trained on the sequence's first task
  inside the continual run, then frozen (the method's own ``backbone: first-task`` mode).

Optimizer and schedule as L2M's pre-training (ml-jku/L2M ``DecisionTransformerSb3``: AdamW
with the minGPT decay groups, ``warmup_steps`` linear warm-up, then ``CosineAnnealingLR``
with ``T_max`` the total steps and ``eta_min`` 1e-6, chained by ``SequentialLR``), from the
card's ``strategy.pretrain_*`` keys.

``corl-bench run`` pre-trains whatever a run with ``strategy.backbone=pretrained`` lacks, from
the run's own resolved config (its ``--set`` assignments included). The cache file's name
carries a digest of every setting that changes the backbone (:func:`backbone_settings`), so
a run never loads a backbone of another configuration. A backbone shipped under
``datasets/backbones/`` (the same file name and sidecar, its sha256 checked) stands in for
a cached one, so a run whose settings match it needs no pre-training. An interrupted
pre-training resumes from its last checkpoint (``<name>.partial.pt`` beside the backbone,
same key) to the backbone the uninterrupted one gives.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import torch
from tqdm import tqdm

from corl_bench import checkpoint as checkpoints
from corl_bench.atomic import atomic_write_bytes, file_sha256
from corl_bench.config import resolve_config
from corl_bench.errors import UsageError, unknown_choice
from corl_bench.methods.registry import learner_class
from corl_bench.paths import SHIPPED_BACKBONES_DIR, cache_root
from corl_bench.progress import format_duration
from corl_bench.results import write_json
from corl_bench.sequences import SequenceSpec, TaskSpec, adhoc_sequence

SOURCES = ("mt40", "d4rl-disjoint-levels", "d4rl-levels:L1,L2", "d4rl-other-levels", "first-task")
LEVELS_PREFIX = "d4rl-levels:"
CW10 = (
    "hammer-v3",
    "push-wall-v3",
    "faucet-close-v3",
    "push-back-v3",
    "stick-pull-v3",
    "handle-press-side-v3",
    "push-v3",
    "shelf-place-v3",
    "window-close-v3",
    "peg-unplug-side-v3",
)
D4RL_QUALITIES = ("random", "medium", "expert", "medium-expert", "medium-replay", "full-replay")
# the keys of the card's strategy section that shape pre-training (with their L2M values there)
PRETRAIN_KEYS = ("pretrain_lr", "pretrain_weight_decay", "pretrain_warmup_steps", "pretrain_lr_min")


def default_source(sequence: SequenceSpec) -> str:
    kinds = {t.kind for t in sequence.tasks}
    if kinds == {"metaworld"}:
        return "mt40"
    if kinds == {"mujoco"}:
        return "d4rl-disjoint-levels"
    return "first-task"


# behaviour policies ----------------------------------------------------------------------
def behaviour_policies(task: TaskSpec, quality: str) -> set[tuple[str, str]]:
    """The policies that roll out ``task``'s data at ``quality``: (env, policy) pairs, the
    policy a shipped snapshot's file or ``"random"``. A Meta-World task is one scripted
    expert whatever its action noise."""
    if task.kind == "metaworld":
        return {(task.name, "scripted-expert")}
    from corl_bench.data.mujoco_builder import behavior_name, plan_segments, read_levels

    name = behavior_name(task)
    levels, _ = read_levels(name)
    return {(name, segment.policy or "random") for segment in plan_segments(levels, quality, 10**9)}


def sequence_quality(sequence: SequenceSpec, config: dict | None = None) -> str:
    run = (config or {}).get("run", {})
    return run.get("quality") or sequence.tasks[0].quality or "expert"


def overlap(
    pretraining: SequenceSpec, sequence: SequenceSpec, quality: str
) -> set[tuple[str, str]]:
    """The behaviour policies the pre-training tasks share with the sequence's data."""
    used = set().union(*(behaviour_policies(t, quality) for t in sequence.tasks))
    seen = set().union(*(behaviour_policies(t, t.quality or "expert") for t in pretraining.tasks))
    return used & seen


def _levels_sequence(name: str, levels: list[str], sequence: SequenceSpec) -> SequenceSpec:
    specs = [
        adhoc_sequence(f"pretrain-{q}", t.kind, [{"env": _env_key(t)}], quality=q).tasks[0]
        for q in levels
        for t in sequence.tasks
    ]
    return SequenceSpec(
        name,
        f"quality levels {', '.join(levels)}",
        tuple(replace(t, index=i, name=f"{t.name}-{t.quality}") for i, t in enumerate(specs)),
    )


def _env_key(task: TaskSpec) -> str:
    return task.name  # d4rl sequences name each task by its env key in sequences.yaml


def disjoint_levels(sequence: SequenceSpec, quality: str) -> list[str]:
    """The levels of the sequence's envs that share no behaviour policy with its data."""
    used = set().union(*(behaviour_policies(t, quality) for t in sequence.tasks))
    return [
        q
        for q in D4RL_QUALITIES
        if not used & set().union(*(behaviour_policies(t, q) for t in sequence.tasks))
    ]


def pretraining_sequence(
    source: str, sequence: SequenceSpec, limit: int | None = None, quality: str | None = None
) -> SequenceSpec:
    """The source's tasks; a source that shares a behaviour policy with the sequence's data
    (at ``quality``, default the sequence's) is refused."""
    quality = quality or sequence_quality(sequence)
    if source == "mt40":
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        names = [n for n in ALL_V3_ENVIRONMENTS if n not in CW10]
        pretraining = adhoc_sequence("mt40", "metaworld", names[:limit] if limit else names)
    elif (
        source == "d4rl-disjoint-levels"
        or source == "d4rl-other-levels"
        or source.startswith(LEVELS_PREFIX)
    ):
        if {t.kind for t in sequence.tasks} != {"mujoco"}:
            raise UsageError(
                f"pre-training source {source} needs a D4RL-style MuJoCo sequence, "
                f"not {sequence.name}"
            )
        if source == "d4rl-disjoint-levels":
            levels = disjoint_levels(sequence, quality)
            if not levels:
                raise UsageError(
                    f"no quality level of {', '.join(sequence.task_names)} "
                    f"shares no behaviour policy with {sequence.name}'s {quality} data "
                    f"({quality} holds rollouts of the random warm-up and "
                    "of every snapshot it covers); pre-train elsewhere and pass "
                    "strategy.backbone_path, or use strategy.backbone=first-task"
                )
        elif source == "d4rl-other-levels":
            levels = [q for q in D4RL_QUALITIES if q != quality]
        else:
            levels = [q.strip() for q in source[len(LEVELS_PREFIX) :].split(",") if q.strip()]
            if not levels:
                raise UsageError(
                    f"pre-training source {source!r} names no level, e.g. d4rl-levels:random,expert"
                )
            for level in levels:
                if level not in D4RL_QUALITIES:
                    raise unknown_choice("quality level", level, list(D4RL_QUALITIES))
        pretraining = _levels_sequence(source, levels, sequence)
        if limit:
            pretraining = replace(pretraining, tasks=pretraining.tasks[:limit])
    else:
        raise unknown_choice(
            "pre-training source", source, [s for s in SOURCES if s != "first-task"]
        )
    shared = overlap(pretraining, sequence, quality)
    if shared:
        policies = ", ".join(f"{env} {policy}" for env, policy in sorted(shared))
        hint = ", or d4rl-disjoint-levels" if source.startswith("d4rl") else ""
        raise UsageError(
            f"pre-training source {source} shares behaviour policies with {sequence.name}'s "
            f"{quality} data ({policies}): a backbone must never see the evaluation tasks' "
            f"behaviour policies; pick another source{hint}"
        )
    return pretraining


# the cache key -----------------------------------------------------------------------------
def backbone_settings(
    method: str, source: str, config: dict, sequence: SequenceSpec, limit: int | None = None
) -> dict:
    """Everything that changes the pre-trained backbone: the learner (its architecture and
    training keys, not those it reads only when acting: ``Learner.evaluation_only``, the
    target return and the DT's action selection), the alignment, the
    pre-training optimizer keys and steps, the data size, the precision, the pre-training
    tasks and the sequence's padded widths."""
    run, strategy = config["run"], config.get("strategy", {})
    evaluation_only = learner_class(config["method"]["learner"]).evaluation_only
    return {
        "method": method,
        "learner_kind": config["method"]["learner"],
        "source": source,
        "limit": limit,
        "learner": {k: v for k, v in sorted(config["learner"].items()) if k not in evaluation_only},
        "alignment": {k: v for k, v in sorted(config.get("alignment", {}).items())},
        "pretrain": {k: strategy.get(k) for k in PRETRAIN_KEYS},
        "run": {
            k: run.get(k)
            for k in (
                "pretrain_steps",
                "dataset_episodes",
                "dataset_transitions",
                "precision",
                "quality",
            )
        },
        "widths": [sequence.max_obs_dim, sequence.max_act_dim],
    }


def backbone_key(
    method: str, source: str, config: dict, sequence: SequenceSpec, limit: int | None = None
) -> str:
    text = json.dumps(
        backbone_settings(method, source, config, sequence, limit), sort_keys=True, default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def backbone_file(
    method: str, source: str, config: dict, sequence: SequenceSpec, limit: int | None = None
) -> Path:
    preset = config.get("provenance", {}).get("preset", "custom")
    label = source.replace(":", "-").replace(",", "+")
    key = backbone_key(method, source, config, sequence, limit)
    return cache_root() / "backbones" / f"{method}-{label}-{preset}-{key}.pt"


def find_backbone(
    method: str, source: str, config: dict, sequence: SequenceSpec, limit: int | None = None
) -> Path | None:
    """The backbone ``config`` needs, checked: the cache's, else the one shipped under
    ``datasets/backbones/`` with the same name (so the same key); None when neither has it.
    A shipped backbone is what ``corl-bench pretrain`` wrote, sidecar included: a run that
    finds it skips the pre-training its settings would otherwise pay for."""
    cached = backbone_file(method, source, config, sequence, limit)
    if cached.exists():
        check_backbone(cached, shipped=False)
        return cached
    shipped = SHIPPED_BACKBONES_DIR / cached.name
    if shipped.exists():
        check_backbone(shipped, shipped=True)
        return shipped
    return None


def check_backbone(path: Path, shipped: bool) -> dict:
    """A backbone file's sidecar: present, readable, of this file's key and, where it holds a
    checksum (every shipped one must), of these very bytes. Returns the sidecar."""
    sidecar = path.with_suffix(".json")
    where = "shipped backbone" if shipped else "cached backbone"
    try:
        meta = json.loads(sidecar.read_text())
    except (OSError, ValueError) as error:
        raise UsageError(
            f"{where} {path} has no readable sidecar {sidecar.name} ({error.__class__.__name__}); "
            "delete the file to pre-train it again"
        ) from None
    key = path.stem.rsplit("-", 1)[-1]
    if not isinstance(meta, dict) or meta.get("key") != key:
        raise UsageError(
            f"{where} {path}: its sidecar {sidecar.name} is not of key {key}; "
            "delete both to pre-train it again"
        )
    digest = meta.get("sha256")
    if digest is None and shipped:
        raise UsageError(
            f"{where} {path}: its sidecar {sidecar.name} holds no sha256; a shipped backbone "
            "must carry the checksum `corl-bench pretrain` writes"
        )
    if digest is not None and file_sha256(path) != digest:
        raise UsageError(
            f"{where} {path} does not match the sha256 in {sidecar.name} (corrupted or "
            "replaced); delete both to pre-train it again"
        )
    return meta


# the schedule ------------------------------------------------------------------------------
# an interrupted pre-training continues from its last checkpoint (every CHECKPOINT_EVERY
# steps, a multiple of the 500-step loss chunks), kept beside the backbone's file under the
# same key, so only a pre-training of the very same backbone resumes it
CHECKPOINT_EVERY = 1000
PARTIAL_KEYS = ("step", "method", "rng", "losses", "chunk_loss")


def partial_file(path: Path) -> Path:
    return path.with_name(path.stem + ".partial.pt")


def warmup_cosine(step: int, total: int, warmup: int, lr: float, lr_min: float) -> float:
    """L2M's pre-training learning rate at update ``step`` (0-based): ``lr * (step + 1) /
    warmup`` during the warm-up, then a cosine from ``lr`` towards ``lr_min`` over ``total``
    updates counted from the warm-up's end (``SequentialLR`` of ``LambdaLR`` and
    ``CosineAnnealingLR(T_max=total, eta_min=lr_min)``)."""
    if step < warmup:
        return lr * min((step + 1) / warmup, 1.0)
    elapsed = step - warmup
    return lr_min + (lr - lr_min) * (1 + math.cos(math.pi * elapsed / max(total, 1))) / 2


def pretraining_optimizer(learner, strategy: dict) -> torch.optim.Optimizer:
    """AdamW over the learner's decay groups (weight decay on Linear weights only, as L2M)."""
    from corl_bench.methods.optim import adam

    groups = learner.optimizer_groups(float(strategy["pretrain_weight_decay"]))
    return adam(groups, lr=float(strategy["pretrain_lr"]), decoupled=True)


# pre-training ------------------------------------------------------------------------------
def pretrain(
    method: str,
    source: str,
    sequence: SequenceSpec,
    preset: str,
    assignments: list[str] | None = None,
    progress: bool = True,
    limit: int | None = None,
    config: dict | None = None,
    log=None,
    workers: int = 1,
) -> Path:
    """Train ``method``'s learner jointly on the source's tasks; cache and return the backbone.
    ``config``: the run's resolved config (else resolved from ``preset`` and ``assignments``).
    ``log`` (a ``corl_bench.progress.ProgressLog``): a line at the start and the end, and one
    (rate-limited) per 500 steps with the loss, the time elapsed and an estimate of the rest.
    ``workers``: how many of its missing datasets are built at once."""
    from corl_bench.data import store
    from corl_bench.data.builders import build_missing, task_dataset_id
    from corl_bench.data.sources import load_source
    from corl_bench.methods.catalog import create_method
    from corl_bench.protocol.guard import TaskData
    from corl_bench.seeding import global_rng_state, seed_everything, set_global_rng_state

    if source == "first-task":
        raise UsageError(
            "first-task needs no pre-training: run with --set strategy.backbone=first-task"
        )
    config = (
        copy.deepcopy(config)
        if config is not None
        else resolve_config(method, sequence, preset, assignments)
    )
    missing = [k for k in PRETRAIN_KEYS if config.get("strategy", {}).get(k) is None]
    if missing:
        raise UsageError(
            f"{method} has no pre-training keys ({', '.join('strategy.' + k for k in missing)}); "
            f"only methods with a backbone to pre-train (l2m) can be pre-trained"
        )
    path = backbone_file(method, source, config, sequence, limit)
    settings = backbone_settings(method, source, config, sequence, limit)
    pretraining = pretraining_sequence(
        source, sequence, limit, quality=sequence_quality(sequence, config)
    )
    run = config["run"]
    steps = int(run["pretrain_steps"])
    begun = time.perf_counter()
    if log is not None:
        log.line(
            f"pre-train {method} on {source}: {len(pretraining.tasks)} tasks, {steps} steps",
            always=True,
        )
    datasets = []
    missing = [
        (t, t.quality or "expert")
        for t in pretraining.tasks
        if not store.exists(task_dataset_id(t, t.quality or "expert", run))
    ]
    # a line before and after each build, as run's data set-up logs
    build_missing(missing, run, progress, log, workers, desc=f"pre-training data [{source}]")
    for task in pretraining.tasks:
        datasets.append(load_source(task_dataset_id(task, task.quality or "expert", run), task))
    if pretraining.max_obs_dim > sequence.max_obs_dim:
        raise UsageError(
            f"pre-training tasks have {pretraining.max_obs_dim}-d states, wider than "
            f"{sequence.name}'s {sequence.max_obs_dim}; the backbone would not fit the run"
        )
    # the learner sees the target sequence's padded widths, so its backbone fits the run
    config["alignment"]["obs_width"] = config["alignment"].get("obs_width") or sequence.max_obs_dim
    strategy = config["strategy"]
    config["strategy"] = {**strategy, "backbone": "first-task", "backbone_path": None}
    config["method"]["strategy"] = "multitask"
    seed_everything(0)
    model = create_method(config, _padded(pretraining, sequence), seed=0)
    handle = TaskData(list(model.sequence.tasks), datasets, phase=0)
    started = time.perf_counter()
    model.begin_task(model.sequence.tasks[0], handle)
    learner = model.strategy.learner
    model.optimizer = pretraining_optimizer(learner, strategy)
    lr, lr_min = float(strategy["pretrain_lr"]), float(strategy["pretrain_lr_min"])
    warmup = int(strategy["pretrain_warmup_steps"])
    losses, chunk_loss, first = [], 0.0, 0
    partial = partial_file(path)
    if partial.exists():  # an interrupted pre-training of this very backbone: continue it
        state = checkpoints.load(partial, required=PARTIAL_KEYS)
        model.load_state_dict(state["method"])
        set_global_rng_state(state["rng"])
        first, losses = int(state["step"]), list(state["losses"])
        chunk_loss = float(state["chunk_loss"])
        if log is not None:
            log.line(f"pre-train {method} resumes at step {first}/{steps}", always=True)
    bar = tqdm(total=steps, initial=first, desc="pre-train", unit="step", disable=not progress)
    for step in range(first, steps):
        for group in model.optimizer.param_groups:
            group["lr"] = warmup_cosine(step, steps, warmup, lr, lr_min)
        chunk_loss += model.train_steps(1)["loss"]
        if (step + 1) % 500 == 0 or step + 1 == steps:
            losses.append(chunk_loss / ((step % 500) + 1))
            chunk_loss = 0.0
            bar.update((step % 500) + 1)
            if log is not None:
                elapsed = time.perf_counter() - started
                log.line(
                    f"pre-train {method} step {step + 1}/{steps} loss={losses[-1]:.4f} "
                    f"elapsed {format_duration(elapsed)} "
                    f"eta {format_duration(elapsed / (step + 1 - first) * (steps - step - 1))}"
                )
        if (step + 1) % CHECKPOINT_EVERY == 0 and step + 1 < steps:
            checkpoints.save(
                partial,
                {
                    "step": step + 1,
                    "method": model.state_dict(),
                    "rng": global_rng_state(),
                    "losses": losses,
                    "chunk_loss": chunk_loss,
                },
            )
    bar.close()
    handle.revoke()
    buffer = io.BytesIO()
    torch.save(learner.backbone_state_dict(), buffer)
    atomic_write_bytes(path, buffer.getvalue())
    partial.unlink(missing_ok=True)
    write_json(
        path.with_suffix(".json"),
        {
            "method": method,
            "source": source,
            "preset": config.get("provenance", {}).get("preset", preset),
            "sequence_widths": [sequence.max_obs_dim, sequence.max_act_dim],
            "tasks": [t.name for t in pretraining.tasks],
            "steps": steps,
            "loss_first_chunk": losses[0] if losses else None,
            "loss_last_chunk": losses[-1] if losses else None,
            "seconds": round(time.perf_counter() - started, 1),
            "transitions": int(sum(d.size for d in datasets)),
            "key": path.stem.rsplit("-", 1)[-1],
            "sha256": file_sha256(path),
            "settings": settings,
        },
    )
    if log is not None:
        log.line(
            f"pre-train {method} end: {path.name} after "
            f"{format_duration(time.perf_counter() - begun)}",
            always=True,
        )
    return path


def _padded(pretraining: SequenceSpec, target: SequenceSpec) -> SequenceSpec:
    """The pre-training tasks, widened to the target's padded action width when needed."""
    if pretraining.max_act_dim == target.max_act_dim:
        return pretraining
    raise UsageError(
        f"pre-training tasks have {pretraining.max_act_dim}-d actions, the sequence "
        f"{target.max_act_dim}-d; pick a source with the same action width"
    )


def resolve_backbone(
    method: str,
    config: dict,
    sequence: SequenceSpec,
    preset: str,
    progress: bool = True,
    log=None,
    workers: int = 1,
) -> None:
    """Point a ``backbone: pretrained`` config at its backbone (:func:`find_backbone`: cached
    or shipped), pre-training it from this very config (the run's ``--set`` assignments
    included) if absent (``log`` and ``workers``: as :func:`pretrain`)."""
    strategy = config.get("strategy", {})
    if strategy.get("backbone") != "pretrained":
        return
    if strategy.get("backbone_path"):
        check_backbone_path(config, sequence)
        return
    source = strategy.get("pretrain_source") or default_source(sequence)
    path = find_backbone(method, source, config, sequence)
    if path is None:
        path = pretrain(
            method,
            source,
            sequence,
            preset,
            progress=progress,
            config=config,
            log=log,
            workers=workers,
        )
    strategy["backbone_path"] = str(path)
    config.setdefault("provenance", {})["backbone"] = json.loads(
        path.with_suffix(".json").read_text()
    )


def check_backbone_path(config: dict, sequence: SequenceSpec) -> None:
    """A backbone file the user names (``strategy.backbone_path``), checked before any job
    starts: it exists, loads as tensors (``weights_only``), and holds every backbone tensor
    of this config's learner at its shape (a run's checkpoint, ``{"learners": [...]}``, too)."""
    from corl_bench.methods.catalog import create_method

    path = Path(str(config["strategy"]["backbone_path"])).expanduser()
    if not path.is_file():
        raise UsageError(f"strategy.backbone_path {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many kinds for a file that is not its own
        raise UsageError(
            f"strategy.backbone_path {path} is not a torch state dict of tensors "
            f"({error.__class__.__name__})"
        ) from None
    if isinstance(state, dict) and isinstance(state.get("learners"), list) and state["learners"]:
        state = state["learners"][0]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UsageError(f"strategy.backbone_path {path} is not a state dict of tensors")
    probe = copy.deepcopy(config)
    probe["strategy"] = {**probe["strategy"], "backbone": "first-task", "backbone_path": None}
    wanted = create_method(probe, sequence, seed=0).strategy.learner.backbone_state_dict()
    missing = [k for k in wanted if k not in state]
    if missing:
        raise UsageError(
            f"strategy.backbone_path {path} lacks {len(missing)} of this learner's "
            f"{len(wanted)} backbone tensors, e.g. {missing[0]}: a backbone of another learner?"
        )
    for key, tensor in wanted.items():
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise UsageError(
                f"strategy.backbone_path {path}: {key} is {tuple(state[key].shape)}, this "
                f"config's learner needs {tuple(tensor.shape)} (another width or preset?)"
            )
