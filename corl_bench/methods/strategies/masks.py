"""SWA, selective weights activation (VQ-CD): disjoint per-task masks over conv kernels.

Each task i owns a random set M_i of kernel positions, drawn from the positions no
earlier task owns (mask rate 1/I for I tasks, drawn per layer so every layer keeps
capacity for every task). Training task i runs masked forward passes (W * M_i) with a
dense optimizer; after every update, every position outside M_i is restored to its value
at the start of the task, in the online network and, when the update changed the EMA, in
the EMA network, so earlier tasks' kernel weights stay bit-identical whatever the optimizer
or the EMA does. Where nothing can move them the restore is skipped: in the online network
with Adam without weight decay (``restore_needed``: the masked forward gives every position
outside M_i a zero gradient, and a fresh Adam leaves a position whose gradient was always
zero exactly as it was, its moments 0 and its step 0 / eps), and in the EMA on updates that
left it unchanged or copied the online network (before ``ema_start`` the EMA is the online
network). The EMA's steps themselves move only M_i's kernel positions (the learner's
``restrict_ema``: a lerp with weight 1 - decay on M_i and 0 elsewhere, one pass), so they
need no restore either; with a learner without that hook a plain lerp would pull the EMA's
values outside M_i toward the online ones, and it is restored. The property stays tested on
the real method (tests/test_vqcd.py) and on the restore with an optimizer that does move
them. The live kernel tensor is then the assembled tensor W = sum_i M_i * W_i at every moment
("weights assembling", done progressively: no per-task checkpoint of the kernels is kept).

What the paper's masks do not cover (conv biases, GroupNorm affines, the time and return
MLPs, and optionally the inverse dynamics) is kept per task: a copy is saved at the end of
each task and swapped in to act on that task (``unmasked: per_task``, a documented
corl-bench choice), or shared and trained by every task (``unmasked: shared``).

Capacity release: when a new task finds fewer free positions than its share (a sequence
longer than planned), each earlier task gives up its ``release_fraction`` lowest-|w|
positions (magnitude pruning). The paper keeps each task above 90% of its score while
doing so; checking that needs the task's data or its evaluation, which the protocol does
not give a method, so this implementation prunes by magnitude only (noted in the card).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils import parametrize

from corl_bench.methods.masking import MaskParametrization
from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy

MASKED_TYPES = (nn.Conv1d, nn.ConvTranspose1d)


def restore_needed(optimizer: torch.optim.Optimizer | None) -> bool:
    """Whether ``optimizer`` (fresh at the task's start) may move a weight whose gradient is
    always zero: False only for Adam / AdamW without weight decay (moments 0, step 0 / eps);
    True for anything else, so the restore after each step keeps the guarantee."""
    if not isinstance(optimizer, (torch.optim.Adam, torch.optim.AdamW)):
        return True
    return any(
        float(group.get("weight_decay", 0.0)) != 0.0 or group.get("maximize", False)
        for group in optimizer.param_groups
    )


def masked_convs(module: nn.Module) -> list[nn.Module]:
    return [m for m in module.modules() if isinstance(m, MASKED_TYPES)]


class TaskMasks:
    """Ownership of every kernel position: -1 = free, k = owned by task k."""

    def __init__(
        self, networks: list[nn.Module], num_tasks: int, seed: int, rate: float | None = None
    ):
        """``networks[0]`` is the trained network, the others its EMA copies."""
        self.networks = networks
        self.rate = rate if rate is not None else 1.0 / num_tasks
        self.generator = torch.Generator().manual_seed(seed)
        self.layers = [masked_convs(net) for net in networks]
        for layers in self.layers:
            for conv in layers:
                if not parametrize.is_parametrized(conv, "weight"):
                    parametrize.register_parametrization(
                        conv, "weight", MaskParametrization(conv.weight.shape, conv.weight.device)
                    )
        self.owner = [
            torch.full(conv.parametrizations.weight.original.shape, -1, dtype=torch.int16)
            for conv in self.layers[0]
        ]
        self.active: int | None = None
        self._prepared = None  # (task, snapshot, factors and frozen parts) of restore_outside

    def originals(self, network_index: int) -> list[torch.Tensor]:
        return [conv.parametrizations.weight.original for conv in self.layers[network_index]]

    @property
    def total_positions(self) -> int:
        return int(sum(o.numel() for o in self.owner))

    def free_fraction(self) -> float:
        return float(sum(int((o == -1).sum()) for o in self.owner)) / self.total_positions

    def assign(self, task: int, release_fraction: float = 0.5) -> None:
        """Draw task's positions among the free ones, ``rate`` of each layer."""
        self._prepared = None
        if any(bool((o == task).any()) for o in self.owner):
            return  # already owns positions (resumed run)
        for index, owner in enumerate(self.owner):
            want = max(1, int(self.rate * owner.numel()))  # floor: I tasks fit without release
            free = torch.nonzero(owner.view(-1) == -1).view(-1)
            if free.numel() < want:
                self._release(index, release_fraction)
                free = torch.nonzero(owner.view(-1) == -1).view(-1)
            chosen = free[
                torch.randperm(free.numel(), generator=self.generator)[: min(want, free.numel())]
            ]
            owner.view(-1)[chosen] = task

    def _release(self, layer: int, fraction: float) -> None:
        owner = self.owner[layer]
        weight = self.originals(0)[layer].detach()
        for task in sorted({int(t) for t in owner.unique().tolist() if t >= 0}):
            positions = torch.nonzero(owner.view(-1) == task).view(-1)
            count = int(fraction * positions.numel())
            if count:
                magnitudes = weight.view(-1)[positions].abs()
                owner.view(-1)[positions[torch.argsort(magnitudes)[:count]]] = -1

    def activate(self, task: int | None) -> None:
        if task == self.active:
            return
        for layers in self.layers:
            for conv, owner in zip(layers, self.owner):
                mask = (owner == task) if task is not None else (owner >= 0)
                conv.parametrizations.weight[0].mask.copy_(
                    mask.to(conv.parametrizations.weight[0].mask.dtype)
                )
        self.active = task

    def ema_weights(self, task: int) -> dict[torch.Tensor, torch.Tensor]:
        """The EMA copies' kernels -> task's positions (0/1), for an EMA step that moves only
        them (``ema_step``'s ``weights``, through ``restrict_ema``)."""
        return {
            original: (owner == task).to(device=original.device, dtype=original.dtype)
            for n in range(1, len(self.networks))
            for original, owner in zip(self.originals(n), self.owner)
        }

    def snapshot(self) -> list[list[torch.Tensor]]:
        return [[o.detach().clone() for o in self.originals(n)] for n in range(len(self.networks))]

    @torch.no_grad()
    def restore_outside(
        self,
        task: int,
        snapshot: list[list[torch.Tensor]],
        ema_update: str | None = "lerp",
        online: bool = True,
    ) -> None:
        """Every position outside task's mask back to its snapshot value, in the trained network
        (unless ``online`` is False: the caller knows its optimizer left them) and in the EMA
        copies as the update left them (``ema_update``, what ``ema_step`` did): ``"lerp"`` (or
        unknown) restores them the same way, ``"copy"`` (EMA = online) copies the restored
        kernels again (nothing when the online network was not restored: its copy is already
        right), None (the EMA did not change) and ``"masked_lerp"`` (a lerp that moved only
        the task's positions, ``ema_weights``) leave them.

        Runs after every update, so a restore is two fused in-place ops per network,
        ``w <- w * keep + before * (1 - keep)``, with ``keep`` and the frozen part computed once
        per (task, snapshot); exact, since the kept values are multiplied by 1 and added to 0.
        (Restoring by index, ``index_copy_`` of the positions outside the mask, was tried and
        was slower: docs/performance.md, SWA's masks.)"""
        cached = self._prepared
        if cached is None or cached[0] != task or cached[1] is not snapshot:
            keep = [owner == task for owner in self.owner]
            prepared = []
            for frozen in snapshot:
                factors = [
                    k.to(device=before.device, dtype=before.dtype)
                    for k, before in zip(keep, frozen)
                ]
                fixed = [
                    torch.where(k.to(before.device), torch.zeros_like(before), before)
                    for k, before in zip(keep, frozen)
                ]
                prepared.append((factors, fixed))
            cached = self._prepared = (task, snapshot, prepared)
        for network_index, (factors, fixed) in enumerate(cached[2]):
            originals = self.originals(network_index)
            if (network_index == 0 and not online) or (
                network_index and ema_update in (None, "masked_lerp")
            ):
                continue
            if network_index and ema_update == "copy":
                if online:
                    torch._foreach_copy_(originals, self.originals(0))
                continue
            torch._foreach_mul_(originals, factors)
            torch._foreach_add_(originals, fixed)

    def state_dict(self) -> dict:
        return {"owner": [o.clone() for o in self.owner], "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.owner = [o.clone() for o in state["owner"]]
        self.generator.set_state(state["generator"])
        self.active = None
        self._prepared = None


@register_strategy("masks")
class SelectiveWeightsActivation(Strategy):
    """VQ-CD's selective weights activation (SWA), registered as ``masks``, on a learner with
    ``unet``/``ema_unet`` (the diffuser)."""

    needs_task_id = True
    shared_network = False  # learner_for loads the task's masks and unmasked copy

    def setup(self) -> None:
        self.learner = self.method.new_learner(0)
        networks = [self.learner.unet] + (
            [self.learner.ema_unet] if hasattr(self.learner, "ema_unet") else []
        )
        count = len(self.method.sequence.tasks)
        self.masks = TaskMasks(
            networks, count, seed=self.method.seed, rate=self.config.get("mask_rate")
        )
        self._restore_online = True  # whether the optimizer can move positions outside the mask
        self._masked_ids = {id(o) for n in range(len(networks)) for o in self.masks.originals(n)}
        self._initial = self._unmasked_state()
        self._per_task: dict[int, dict[str, torch.Tensor]] = {}
        self._snapshot = None
        self._current: int | None = None  # whose masks and unmasked copy are loaded
        self._training: int | None = None  # the task being learned

    # the parameters the masks do not cover ---------------------------------------------
    def _is_per_task(self, name: str) -> bool:
        if self.config.get("unmasked", "per_task") != "per_task":
            return (
                name.startswith("inverse_dynamics")
                and self.config.get("inverse_dynamics") == "per_task"
            )
        if name.startswith("inverse_dynamics"):
            return self.config.get("inverse_dynamics", "shared") == "per_task"
        return True

    def _unmasked_state(self) -> dict[str, torch.Tensor]:
        state = {}
        for name, tensor in list(self.learner.named_parameters()) + list(
            self.learner.named_buffers()
        ):
            if (
                id(tensor) in self._masked_ids
                or name.endswith(".mask")
                or not self._is_per_task(name)
            ):
                continue
            state[name] = tensor.detach().clone()
        return state

    @torch.no_grad()
    def _load_unmasked(self, state: dict[str, torch.Tensor]) -> None:
        tensors = dict(self.learner.named_parameters()) | dict(self.learner.named_buffers())
        for name, value in state.items():
            tensors[name].copy_(value)

    # the Strategy hooks ------------------------------------------------------------------
    def learner_for(self, task_id: int | None):
        if task_id is None:
            raise ValueError("VQ-CD's masks need the task id")
        self._switch(task_id)
        return self.learner

    def _switch(self, task_id: int) -> None:
        """Activate task_id's masks and unmasked copy, keeping the current task's live values."""
        if task_id == self._current:
            return
        if self._current in self._per_task:  # a started task: keep its live values
            self._per_task[self._current] = self._unmasked_state()
        self.masks.activate(task_id)
        self._load_unmasked(self._per_task.get(task_id, self._initial))
        self._current = task_id

    def learners(self) -> list:
        return [self.learner]

    def on_task_start(self, task, data) -> None:
        self.masks.assign(task.index, float(self.config.get("release_fraction", 0.5)))
        if self._current in self._per_task:
            self._per_task[self._current] = self._unmasked_state()
        if task.index not in self._per_task:
            # the new task starts from the values the previous task left (forward transfer)
            previous = self._per_task.get(task.index - 1, self._initial)
            self._per_task[task.index] = {k: v.clone() for k, v in previous.items()}
        self._current = None
        self._switch(task.index)
        inverse = self.config.get("inverse_dynamics", "shared")
        if (
            inverse == "frozen_after_first"
            and task.index > 0
            and hasattr(self.learner, "inverse_dynamics")
        ):
            self.learner.inverse_dynamics.requires_grad_(False)
        self._training = task.index
        self._snapshot = self.masks.snapshot()
        if hasattr(self.learner, "restrict_ema"):  # EMA steps move only the task's positions
            self.learner.restrict_ema(self.masks.ema_weights(task.index))
        self.method.reset_optimizer(self.learner)
        self._restore_online = restore_needed(self.method.optimizer)

    def after_step(self, learner) -> None:
        self.masks.restore_outside(
            self._training,
            self._snapshot,
            getattr(learner, "last_ema_update", "lerp"),
            online=self._restore_online,
        )

    def on_task_end(self, task, data) -> None:
        if self._current == task.index:
            self._per_task[task.index] = self._unmasked_state()
        self._snapshot = None
        if hasattr(self.learner, "restrict_ema"):
            self.learner.restrict_ema(None)

    def state_dict(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "masks": self.masks.state_dict(),
            "per_task": self._per_task,
            "initial": self._initial,
        }

    def load_state_dict(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        self.masks.load_state_dict(state["masks"])
        self._per_task, self._initial = state["per_task"], state["initial"]
        self._current = None
        if self._training is not None and hasattr(self.learner, "restrict_ema"):
            self.learner.restrict_ema(self.masks.ema_weights(self._training))

    def parameters_kept(self) -> int:
        """Per-task copies of the unmasked parameters (counted in the footprint)."""
        return int(sum(t.numel() for copy in self._per_task.values() for t in copy.values()))
