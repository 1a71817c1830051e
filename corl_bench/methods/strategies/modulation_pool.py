"""L2M's modulation pool (Schmied et al., NeurIPS 2023; ml-jku/L2M ``prompt/l2p.py``,
``prompt/l2m.py``, ``prompt/base_prompt.py``), for the ``dt`` learner.

A pool of ``pool_size`` LoRA modulators (rank ``rank``, ``alpha`` null = 2 * rank, on every
layer's attention Q and V and MLP up-projection) with one learnable key each (U(-1, 1)).
For every segment the query (masked mean of the state-token input embeddings) is matched
to the keys by cosine similarity and the top-1 key's modulator is applied to that sample:
matching is per sample, so evaluation needs no task id. Training adds the key pull loss
``-pull_coefficient * sum_b cos(q_b, k_selected(b)) / B`` (the query detached: only the
keys move, as in L2M, whose backbone is frozen whenever the pool trains) and, for every task
after the first, L2M's count penalty: ``sim = ((sim + 1) / 2) * inv_freq`` with
``inv_freq = normalize(1 / (freq + 1e-6))`` and ``freq`` the normalized counts of how often
each key was selected during earlier tasks (accumulated at the end of each task). Matching
at evaluation uses no penalty. Each modulator keeps the return target of the task that
selected it most (the learner's per-task ``target_return``), so that an evaluation without a
task id conditions each sample on the target of its matched modulator, as L2M conditions
each environment on its own predefined target.

Only the selected modulators and keys train in the continual phase: the backbone is frozen,
and adapters/keys that no sample of a batch selected get no gradient (None), so AdamW
leaves them bit-identical (no moment update, no decay). Optimizer: AdamW (lr and
weight_decay from the learner's config; decay on Linear weights only, as L2M), rebuilt at
every task start; gradients are clipped to the learner's ``grad_clip`` in
``after_backward`` (the harness clips again, a no-op then).

Backbone:

- ``pretrained``: the backbone's weights come from ``backbone_path`` (a torch state dict of a
  ``dt`` learner; a strategy state dict ``{"learners": [...]}`` is accepted too) at setup and
  are frozen from the first task on, as in L2M (pre-trained on the multi-task data, then
  frozen while the pool learns).
- ``first-task`` (default): a documented corl-bench deviation for when no pre-training data
  is given: during task 0 the whole learner trains (backbone + the modulators that task 0's
  matching picks, with the pull loss), then the backbone is frozen for every later task.

``selection_history[task] = adapter`` records the modulator each task used most (and
``usage[task]`` the per-adapter selection counts).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from corl_bench.errors import UsageError
from corl_bench.methods.learners.dt import FF_SOURCES
from corl_bench.methods.optim import adam
from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy

DEFAULTS: dict = {
    "pool_size": 30,  # L2M l2m_lora.yaml: pool_size 30
    "rank": 8,  # L2M l2m_lora.yaml: rank 8
    "alpha": None,  # L2M: lora_alpha = 2 * rank when unset (16 at rank 8)
    "pull_coefficient": 0.5,  # L2P/L2M: loss -= 0.5 * reduce_sim
    "count_penalty": True,  # L2M l2m_lora.yaml: count_penalty True
    "key_init": "uniform",  # L2M: init_keys uniform -> U(-1, 1)
    "ff_source": "output",  # L2M: the MLP modulation reads c_fc's output (see learners/dt.py)
    "backbone": "first-task",
    "backbone_path": None,
}
BACKBONES = ("first-task", "pretrained")
KEY_INITS = {  # L2P._init_keys
    "uniform": 1.0,
    "uniform_half": 0.5,
    "uniform_double": 2.0,
    "uniform_ten": 10.0,
    "uniform_tenth": 0.1,
    "zeros": 0.0,
    "ones": None,
}


class KeyPool(nn.Module):
    """The keys and the selection statistics; attached to the learner as its selector."""

    def __init__(self, pool_size: int, dim: int, act_dim: int, key_init: str = "uniform"):
        super().__init__()
        if key_init not in KEY_INITS:
            raise ValueError(f"key_init must be one of {sorted(KEY_INITS)}, not {key_init!r}")
        bound = KEY_INITS[key_init]
        keys = []
        for _ in range(int(pool_size)):
            key = torch.ones(dim) if bound is None else torch.empty(dim).uniform_(-bound, bound)
            keys.append(nn.Parameter(key))
        # one Parameter per key: a key no sample selected has no gradient at all
        self.keys = nn.ParameterList(keys)
        self.pool_size = int(pool_size)
        self.register_buffer("counts", torch.zeros(self.pool_size))  # finished tasks
        self.register_buffer("task_counts", torch.zeros(self.pool_size))  # current task
        self.register_buffer("inverse_frequency", torch.ones(self.pool_size))
        self.register_buffer("dims_seen", torch.zeros(self.pool_size, int(act_dim)))
        # the return target of the task that selected each modulator most (NaN: never trained)
        self.register_buffer("targets", torch.full((self.pool_size,), float("nan")))
        self.register_buffer("target_votes", torch.zeros(self.pool_size))
        self.current_target: float | None = None
        self.penalize = False
        self._last: tuple[torch.Tensor, torch.Tensor] | None = None

    def key_matrix(self) -> torch.Tensor:
        return torch.stack(list(self.keys))

    def similarity(self, query: torch.Tensor, penalize: bool = False) -> torch.Tensor:
        """(B, P) cosine similarities, count-penalized when ``penalize``."""
        keys = F.normalize(self.key_matrix(), dim=-1, eps=1e-12)
        sim = F.normalize(query, dim=-1, eps=1e-12) @ keys.t()
        if penalize:
            sim = (sim + 1.0) / 2.0 * self.inverse_frequency
        return sim

    def select(
        self, query: torch.Tensor, training: bool = False, action_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        with torch.no_grad():
            index = self.similarity(query.detach(), penalize=training and self.penalize).argmax(
                dim=-1
            )
        if training:
            self.task_counts += torch.bincount(index, minlength=self.pool_size).to(
                self.task_counts.dtype
            )
            if action_mask is not None:
                dims = (
                    (action_mask > 0)
                    .reshape(index.shape[0], -1, self.dims_seen.shape[1])
                    .any(dim=1)
                )
                self.dims_seen.index_add_(0, index, dims.to(self.dims_seen.dtype))
            self._last = (query, index)
        return index

    def action_dims(self, index: torch.Tensor) -> torch.Tensor:
        """(B, act_dim) bool: the action dims each selected adapter saw in training (all, if
        it never trained)."""
        seen = self.dims_seen[index] > 0
        return torch.where(seen.any(dim=-1, keepdim=True), seen, torch.ones_like(seen))

    def pull_term(self) -> torch.Tensor | None:
        """sum_b cos(q_b, k_selected(b)) / B for the last training selection (then cleared).

        The query is detached: the pull moves the keys towards the queries, never the
        backbone's embeddings towards a key. In L2M the backbone is frozen whenever the pool
        trains, so its pull loss only ever reaches the keys; detaching keeps that true while
        ``backbone: first-task`` still trains the backbone on task 0."""
        if self._last is None:
            return None
        query, index = self._last
        query = query.detach()
        self._last = None
        ids, inverse = torch.unique(index, sorted=True, return_inverse=True)
        keys = torch.stack([self.keys[i] for i in ids.tolist()])[inverse]
        cos = (F.normalize(query, dim=-1, eps=1e-12) * F.normalize(keys, dim=-1, eps=1e-12)).sum(-1)
        return cos.sum() / query.shape[0]

    def target_return(self, index: torch.Tensor) -> torch.Tensor:
        """(B,) the return target that comes with each selected modulator (NaN if none)."""
        return self.targets[index]

    def end_task(self) -> torch.Tensor:
        """Fold the current task's counts in; return them. Each modulator this task selected
        more often than any earlier task takes this task's return target."""
        usage = self.task_counts.clone()
        if self.current_target is not None:
            wins = usage > self.target_votes
            self.targets[wins] = float(self.current_target)
            self.target_votes[wins] = usage[wins]
        self.counts += usage
        total = float(self.counts.sum())
        if total > 0:
            inverse = 1.0 / (self.counts / total + 1e-6)
            self.inverse_frequency.copy_(inverse / inverse.sum())
        self.task_counts.zero_()
        return usage


@register_strategy("modulation_pool")
class ModulationPool(Strategy):
    choices = {"backbone": BACKBONES, "key_init": tuple(sorted(KEY_INITS)), "ff_source": FF_SOURCES}
    """L2M's modulation pool, registered as ``modulation_pool`` (the module docstring says
    how it selects, trains and freezes its modulators)."""

    needs_task_id = False
    needs_all_data = False
    reference = False

    def __init__(self, method, config: dict):
        super().__init__(method, {**DEFAULTS, **(config or {})})
        if self.config["backbone"] not in BACKBONES:
            raise UsageError(
                f"modulation_pool backbone must be one of {BACKBONES}, "
                f"not {self.config['backbone']!r}"
            )
        if self.config["backbone"] == "pretrained" and not self.config.get("backbone_path"):
            raise UsageError("modulation_pool backbone 'pretrained' needs strategy.backbone_path")
        self.selection_history: dict[int, int] = {}
        self.usage: dict[int, list[float]] = {}
        self.frozen = False

    # learners -------------------------------------------------------------------------
    @property
    def pool(self) -> KeyPool:
        return self.learner.selector

    def setup(self) -> None:
        self.learner = self.method.new_learner(0)
        if not hasattr(self.learner, "add_adapters"):
            raise UsageError("modulation_pool needs a learner with LoRA hooks (learner 'dt')")
        cfg = self.config
        device = next(self.learner.parameters()).device
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(getattr(self.method, "seed", 0)) * 1_000_003 + 7_919)
            self.learner.add_adapters(
                int(cfg["pool_size"]),
                int(cfg["rank"]),
                cfg.get("alpha"),
                ff_source=str(cfg["ff_source"]),
            )
            pool = KeyPool(
                int(cfg["pool_size"]),
                self.learner.hidden,
                self.learner.act_dim,
                str(cfg["key_init"]),
            )
        self.learner.attach_selector(pool.to(device))
        if cfg["backbone"] == "pretrained":
            state = torch.load(cfg["backbone_path"], map_location=device, weights_only=True)
            if isinstance(state, dict) and "learners" in state:
                state = state["learners"][0]
            self.learner.load_backbone_state_dict(state)
            self._freeze()

    def _freeze(self) -> None:
        self.learner.freeze_backbone(True)
        self.frozen = True

    def _make_optimizer(self) -> torch.optim.Optimizer:
        config = self.learner.config
        groups = self.learner.optimizer_groups(float(config["weight_decay"]))
        return adam(groups, lr=float(config["lr"]), decoupled=True)

    # the task's phase ---------------------------------------------------------------
    def task_target(self, task) -> float | None:
        """The learner's return target for ``task`` (a per-task dict or one number)."""
        target = self.learner.config.get("target_return")
        if isinstance(target, dict):
            value = target.get(task.name)
            return None if value is None else float(value)
        return None if target is None else float(target)

    def on_task_start(self, task, data) -> None:
        pool = self.pool
        pool.task_counts.zero_()
        pool.current_target = self.task_target(task)
        pool.penalize = bool(self.config["count_penalty"]) and float(pool.counts.sum()) > 0
        self.method.optimizer = self._make_optimizer()

    def penalty(self, learner) -> torch.Tensor | float:
        term = self.pool.pull_term()
        if term is None:
            return 0.0
        return -float(self.config["pull_coefficient"]) * term

    def after_backward(self, learner) -> None:
        clip = learner.config.get("grad_clip")
        if clip:
            grads = [p for p in learner.parameters() if p.grad is not None]
            if grads:
                torch.nn.utils.clip_grad_norm_(grads, float(clip))

    def on_task_end(self, task, data) -> None:
        usage = self.pool.end_task()
        self.usage[int(task.index)] = [float(u) for u in usage.tolist()]
        if float(usage.sum()) > 0:
            self.selection_history[int(task.index)] = int(usage.argmax())
        if self.config["backbone"] == "first-task" and not self.frozen:
            self._freeze()

    # persistence ----------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "learners": [self.learner.state_dict()],
            "selection_history": dict(self.selection_history),
            "usage": {k: list(v) for k, v in self.usage.items()},
            "frozen": self.frozen,
        }

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.selection_history = {
            int(k): int(v) for k, v in state.get("selection_history", {}).items()
        }
        self.usage = {int(k): list(v) for k, v in state.get("usage", {}).items()}
        if state.get("frozen"):
            self._freeze()
        # same param groups as the optimizer that was saved (built over every parameter)
        self.method.optimizer = self._make_optimizer()
