"""SWA, selective weights activation (VQ-CD): disjoint per-task masks over conv kernels.

Each task i owns a random set M_i of kernel positions, drawn from the positions no
earlier task owns (mask rate 1/I for I tasks, drawn per layer so every layer keeps
capacity for every task). The paper's network computes with W * M_i while task i trains
or acts; this implementation computes the same values without a multiply in every
forward and backward:

- Each masked conv keeps the assembled tensor W = sum_k M_k * W_k (every task's positions,
  the initial values at the free ones; "weights assembling", done progressively: no
  per-task checkpoint of the kernels is kept), in ``TaskMasks.weights`` and in its state
  dict, not in the network (the EMA step copies the networks' buffers).
- The conv's own weight, a plain parameter P, holds W * M_active: the active task's values
  and zeros elsewhere, so the forward computes exactly what W * M_active computes.
  ``activate`` first writes P's positions back into W for the task being left, then
  materializes P = W * M_new (None: the union of the trained positions).
- While task i trains, P's gradient is masked once per update (``mask_gradients``, the
  strategy's ``after_backward``, before clipping and the optimizer): the gradient W * M_i
  gives the kernel. With Adam without weight decay (``restore_needed`` False) a position
  whose gradient is always zero keeps its value, so P stays 0 outside M_i; otherwise P is
  re-zeroed outside M_i after each step (``rezero``), in the EMA too when the step changed
  it. Earlier tasks' positions live only in W, where only the active task's positions are
  written back (``sync``): they stay bit-identical whatever the optimizer or the EMA does.
- The EMA network gets the same treatment (its own P and W). Its lerp toward the online P
  needs no per-position weights: both are 0 outside M_i, and only M_i is written back. In
  the EMA's copy phase (EMA = online), the EMA's W takes the online W once per task, as a
  copy of the whole parametrized network did.

What the paper's masks do not cover (conv biases, GroupNorm affines, the time and return
MLPs, and optionally the inverse dynamics) is kept per task: a copy is saved at the end of
each task and swapped in to act on that task (``unmasked: per_task``, a documented
corl-bench choice), or shared and trained by every task (``unmasked: shared``).

Capacity release: when a new task finds fewer free positions than its share (a sequence
longer than planned), each earlier task gives up its ``release_fraction`` lowest-|w|
positions of the assembled kernels (magnitude pruning). The paper keeps each task above
90% of its score while doing so; checking that needs the task's data or its evaluation,
which the protocol does not give a method, so this implementation prunes by magnitude only
(noted in the card).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils import parametrize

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


# TaskMasks.active while P holds no task's live values (before the first activate: all of W;
# after an ownership change): nothing to write back, and the next activate materializes P
DETACHED = "detached"


class TaskMasks:
    """Ownership of every kernel position (-1 = free, k = owned by task k), the assembled
    kernels W of every network and the live weights P = W * M_active."""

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
                if parametrize.is_parametrized(conv, "weight"):
                    raise ValueError("SWA's masks need plain conv weights (not parametrized)")
        self.weights = [[conv.weight.detach().clone() for conv in layers] for layers in self.layers]
        self.owner = [
            torch.full(conv.weight.shape, -1, dtype=torch.int16) for conv in self.layers[0]
        ]
        self.active: int | None | str = DETACHED
        self._masks: dict = {}  # (task, network) -> 0/1 kernels on the weights' device

    def live(self, network_index: int) -> list[torch.Tensor]:
        """The conv weights the network computes with (P = W * M_active)."""
        return [conv.weight for conv in self.layers[network_index]]

    def assembled(self, network_index: int) -> list[torch.Tensor]:
        """The assembled kernels W of a network, the active task's live values written in."""
        self.sync()
        return self.weights[network_index]

    def mask(self, task: int | None, network_index: int) -> list[torch.Tensor]:
        """task's positions (None: every owned one) as 0/1 kernels of the network's dtype."""
        key = (task, network_index)
        if key not in self._masks:
            self._masks[key] = [
                ((owner == task) if task is not None else (owner >= 0)).to(
                    device=weight.device, dtype=weight.dtype
                )
                for owner, weight in zip(self.owner, self.weights[network_index])
            ]
        return self._masks[key]

    @property
    def total_positions(self) -> int:
        return int(sum(o.numel() for o in self.owner))

    def free_fraction(self) -> float:
        return float(sum(int((o == -1).sum()) for o in self.owner)) / self.total_positions

    def assign(self, task: int, release_fraction: float = 0.5) -> None:
        """Draw task's positions among the free ones, ``rate`` of each layer."""
        self.sync()  # the active task's values into W before any position changes hands
        if any(bool((o == task).any()) for o in self.owner):
            return  # already owns positions (resumed run)
        self._masks.clear()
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
        # an activated task's positions changed (a task acted before it trained, or gave some
        # up): P no longer matches them
        self.active = DETACHED

    def _release(self, layer: int, fraction: float) -> None:
        owner = self.owner[layer]
        weight = self.weights[0][layer].detach().cpu()
        for task in sorted({int(t) for t in owner.unique().tolist() if t >= 0}):
            positions = torch.nonzero(owner.view(-1) == task).view(-1)
            count = int(fraction * positions.numel())
            if count:
                magnitudes = weight.view(-1)[positions].abs()
                owner.view(-1)[positions[torch.argsort(magnitudes)[:count]]] = -1

    @torch.no_grad()
    def sync(self) -> None:
        """Write the live values of the active task's positions back into W (a task that only
        acted writes back the values it was given)."""
        if self.active is None or self.active == DETACHED:
            return
        for n in range(len(self.networks)):
            for weight, live, keep in zip(self.weights[n], self.live(n), self.mask(self.active, n)):
                weight.copy_(torch.where(keep.bool(), live, weight))

    @torch.no_grad()
    def activate(self, task: int | None, refresh: bool = False) -> None:
        """Make task's positions live (None: every trained one): P = W * M_task, after the
        task being left wrote its values back. ``refresh`` materializes P again even when
        task is already active (after W was written from outside)."""
        if task == self.active and not refresh:
            return
        self.sync()
        for n in range(len(self.networks)):
            live = torch._foreach_mul(self.weights[n], self.mask(task, n))
            torch._foreach_copy_(self.live(n), live)
        self.active = task

    @torch.no_grad()
    def mask_gradients(self) -> None:
        """The trained network's kernel gradients times the active mask (after the backward,
        before clipping and the optimizer): the gradient a W * M_active forward gives W."""
        pairs = [
            (live.grad, keep)
            for live, keep in zip(self.live(0), self.mask(self.active, 0))
            if live.grad is not None
        ]
        if pairs:
            torch._foreach_mul_([g for g, _ in pairs], [k for _, k in pairs])

    @torch.no_grad()
    def rezero(self, networks: tuple[int, ...] | None = None) -> None:
        """Zero the live weights outside the active mask (for optimizers that may move
        zero-gradient weights: ``restore_needed``), in ``networks`` (default all)."""
        for n in networks if networks is not None else range(len(self.networks)):
            torch._foreach_mul_(self.live(n), self.mask(self.active, n))

    @torch.no_grad()
    def copy_assembled(self, source: int, target: int) -> None:
        """W of network ``target`` <- W of network ``source`` (the EMA's copy phase)."""
        torch._foreach_copy_(self.weights[target], self.weights[source])

    def state_dict(self) -> dict:
        self.sync()
        return {
            "owner": [o.clone() for o in self.owner],
            "generator": self.generator.get_state(),
            "weights": [[w.detach().clone() for w in ws] for ws in self.weights],
            "active": self.active,
        }

    @torch.no_grad()
    def load_state_dict(self, state: dict) -> None:
        """Owner, generator and assembled kernels; the live weights P travel in the networks'
        own state dicts and match the saved ``active``."""
        self.owner = [o.clone() for o in state["owner"]]
        self.generator.set_state(state["generator"])
        for weights, saved in zip(self.weights, state["weights"]):
            torch._foreach_copy_(weights, [w.to(weights[0].device) for w in saved])
        self.active = state["active"]
        self._masks.clear()


# the inverse dynamics: one model trained by every task (VQ-CD), a copy per task swapped in
# with its masks, or trained on the first task and frozen after it
INVERSE_DYNAMICS = ("shared", "per_task", "frozen_after_first")
UNMASKED = ("per_task", "shared")  # the parameters the masks do not cover


@register_strategy("masks")
class SelectiveWeightsActivation(Strategy):
    """VQ-CD's selective weights activation (SWA), registered as ``masks``, on a learner with
    ``unet``/``ema_unet`` (the diffuser)."""

    choices = {"inverse_dynamics": INVERSE_DYNAMICS, "unmasked": UNMASKED}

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
        self._restore = True  # whether the optimizer can move positions outside the mask
        self._ema_copied = False  # the EMA's W took the online W in this task's copy phase
        self._masked_ids = {id(w) for n in range(len(networks)) for w in self.masks.live(n)}
        self._initial = self._unmasked_state()
        self._per_task: dict[int, dict[str, torch.Tensor]] = {}
        self._current: int | None = None  # whose masks and unmasked copy are loaded
        self._training: int | None = None  # the task being learned

    # the parameters the masks do not cover ---------------------------------------------
    def _is_per_task(self, name: str) -> bool:
        # the inverse dynamics and its EMA copy (learner.ema_inverse_dynamics) share one rule
        inverse = name.split(".", 1)[0] in ("inverse_dynamics", "ema_inverse_dynamics")
        if self.config.get("unmasked", "per_task") != "per_task":
            return inverse and self.config.get("inverse_dynamics") == "per_task"
        if inverse:
            return self.config.get("inverse_dynamics", "shared") == "per_task"
        return True

    def _unmasked_state(self) -> dict[str, torch.Tensor]:
        state = {}
        for name, tensor in list(self.learner.named_parameters()) + list(
            self.learner.named_buffers()
        ):
            if id(tensor) in self._masked_ids or not self._is_per_task(name):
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
        self._ema_copied = False
        self.method.reset_optimizer(self.learner)
        self._restore = restore_needed(self.method.optimizer)

    def after_backward(self, learner) -> None:
        self.masks.mask_gradients()

    def after_step(self, learner) -> None:
        update = getattr(learner, "last_ema_update", "lerp")
        if update == "copy" and not self._ema_copied:
            for n in range(1, len(self.masks.networks)):  # EMA = online outside M_i as well
                self.masks.copy_assembled(0, n)
            self._ema_copied = True
        if self._restore:  # the optimizer may have moved P outside M_i (and the EMA after it)
            self.masks.rezero(None if update is not None else (0,))

    def on_task_end(self, task, data) -> None:
        if self._current == task.index:
            self._per_task[task.index] = self._unmasked_state()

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
        self._ema_copied = False

    def parameters_kept(self) -> int:
        """Per-task copies of the unmasked parameters (counted in the footprint)."""
        return int(sum(t.numel() for copy in self._per_task.values() for t in copy.values()))
