"""PackNet (Mallya & Lazebnik 2018) as Continual World schedules it
(awarelab/continual_world, methods/packnet.py).

Every weight matrix and kernel (Linear, Conv1d, ConvTranspose1d) outside the learner's
per-task heads has an owner per position: free (-1) or the task that froze it. Training task
t updates only the free positions (the other positions' gradients are zeroed before
clipping and the step, as CW's ``adjust_gradients``; earlier tasks' positions are also
restored after every update). After each task but the last, of the free positions it used,
the lowest-|w| fraction ``left / (left + 1)`` (left = tasks still to come, CW's schedule) is
pruned (zeroed and freed); the learner retrains for ``retrain_steps`` on the kept ones,
which then belong to t. The last task keeps every free position without pruning or
retraining (CW: ``on_task_end`` does nothing for it). Acting on task j uses only the
positions of tasks <= j. Biases and normalization parameters are trained with the first
task and frozen from its pruning on (CW). Per-task heads (``head_parameter_names``) are
never pruned, masked or frozen: CW's PackNet "does not touch" heads.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils import parametrize

from corl_bench.methods.masking import MaskParametrization
from corl_bench.methods.registry import register_strategy
from corl_bench.methods.strategies.base import Strategy, head_parameter_names

PRUNABLE = (nn.Linear, nn.Conv1d, nn.ConvTranspose1d)


@register_strategy("packnet")
class PackNet(Strategy):
    shared_network = False  # learner_for loads the task's masks

    @classmethod
    def config_error(cls, config: dict) -> str | None:
        if config.get("learner", {}).get("ema_inverse_dynamics"):
            return (
                "packnet prunes the online inverse dynamics, which an EMA copy would not "
                "follow: learner.ema_inverse_dynamics needs another strategy"
            )
        return None

    def setup(self) -> None:
        super().setup()
        networks = (
            [self.learner.unet, self.learner.ema_unet] if hasattr(self.learner, "ema_unet") else []
        )
        modules = [self.learner] if not networks else networks + [self.learner.inverse_dynamics]
        heads = head_parameter_names(self.learner)
        self.layers = [
            [
                m
                for name, m in net.named_modules()
                if isinstance(m, PRUNABLE)
                and not (net is self.learner and f"{name}.weight" in heads)
            ]
            for net in modules
        ]
        if networks:  # the EMA copy mirrors the online U-Net: one ownership for both
            self.groups = [self.layers[0], self.layers[1]]
            self.owned = self.layers[0] + self.layers[2]
            self.mirrors = self.layers[1]
        else:
            self.groups = [self.layers[0]]
            self.owned, self.mirrors = self.layers[0], []
        for layer in self.owned + self.mirrors:
            if not parametrize.is_parametrized(layer, "weight"):
                parametrize.register_parametrization(
                    layer, "weight", MaskParametrization(layer.weight.shape, layer.weight.device)
                )
        self.owner = [
            torch.full(layer.parametrizations.weight.original.shape, -1, dtype=torch.int16)
            for layer in self.owned
        ]
        self._training: int | None = None
        self._active: int | None = None
        self._snapshot = None

    def _weights(self, layers) -> list[torch.Tensor]:
        return [layer.parametrizations.weight.original for layer in layers]

    def _owners_for_mirrors(self) -> list[torch.Tensor]:
        return self.owner[: len(self.mirrors)]

    def _set_masks(self, task: int, training: bool) -> None:
        """Positions of tasks <= task, plus the free ones while ``task`` trains."""
        for layers, owners in (
            (self.owned, self.owner),
            (self.mirrors, self._owners_for_mirrors()),
        ):
            for layer, owner in zip(layers, owners):
                mask = (owner >= 0) & (owner <= task)
                if training:
                    mask |= owner == -1
                layer.parametrizations.weight[0].mask.copy_(mask.to(torch.float32))

    def learner_for(self, task_id: int | None):
        if task_id is None:
            raise ValueError("PackNet needs the task id to pick its weights")
        training = task_id == self._training
        if self._active != (task_id, training):
            self._set_masks(task_id, training)
            self._active = (task_id, training)
        return self.learner

    def _freeze_biases_and_normalization(self) -> None:
        """Everything but the managed weights and the per-task heads stops training (CW
        freezes biases and normalization once the first task has been pruned)."""
        masked = {id(w) for w in self._weights(self.owned + self.mirrors)}
        heads = head_parameter_names(self.learner)
        for name, parameter in self.learner.named_parameters():
            if id(parameter) not in masked and name not in heads:
                parameter.requires_grad_(False)

    def on_task_start(self, task, data) -> None:
        self._training = task.index
        self._active = None
        self.learner_for(task.index)
        if task.index > 0:  # biases and norms belong to the first task
            self._freeze_biases_and_normalization()
        self._snapshot = [w.detach().clone() for w in self._weights(self.owned + self.mirrors)]
        super().on_task_start(task, data)  # CW: reset_optimizer_on_task_change

    @torch.no_grad()
    def _prune(self, task: int) -> None:
        left = len(self.method.sequence.tasks) - task - 1
        fraction = float(self.config.get("prune_fraction") or (left / (left + 1)))
        weights = self._weights(self.owned)
        for weight, owner in zip(weights, self.owner):
            free = owner == -1
            count = int(fraction * int(free.sum()))
            if count:
                magnitudes = torch.where(free, weight.abs(), torch.full_like(weight, float("inf")))
                pruned = torch.argsort(magnitudes.view(-1))[:count]
                weight.view(-1)[pruned] = 0.0
            kept = free.clone()
            if count:
                kept.view(-1)[pruned] = False
            owner[kept] = task

    def on_task_end(self, task, data) -> None:
        task = task.index
        if (
            task == len(self.method.sequence.tasks) - 1
        ):  # CW: the last task is neither pruned nor retrained
            for owner in self.owner:
                owner[owner == -1] = task
            self._training, self._active = None, None
            return
        if task == 0:
            self._freeze_biases_and_normalization()
        self._prune(task)
        self._training, self._active = None, None  # from now on task acts on its own positions
        self._snapshot = [w.detach().clone() for w in self._weights(self.owned + self.mirrors)]
        steps = int(
            self.config.get("retrain_steps")
            or float(self.config.get("retrain_ratio", 0.0))
            * int(self.method.config["run"]["steps_per_task"])
        )
        if steps > 0:  # retrain only the kept positions, then they are frozen
            self._retraining = task
            self.method.reset_optimizer(self.learner)
            try:
                self.method.train_steps(steps)
            finally:
                self._retraining = None

    def _updatable(self, owner: torch.Tensor) -> torch.Tensor:
        """The positions the update under way may change: the free ones while a task trains,
        the task's own kept ones while it retrains."""
        retraining = getattr(self, "_retraining", None)
        return owner == retraining if retraining is not None else owner == -1

    @torch.no_grad()
    def after_backward(self, learner) -> None:
        """Zero the gradient of every position the update may not change, before clipping and
        the step (CW's ``adjust_gradients``), so a clip norm sees CW's gradient."""
        for weight, owner in zip(self._weights(self.owned), self.owner):
            if weight.grad is not None:
                weight.grad.mul_(self._updatable(owner).to(weight.grad.dtype))

    @torch.no_grad()
    def after_step(self, learner) -> None:
        """Restore what the update may not change: earlier tasks' positions (while training)
        or everything but the task's own kept positions (while retraining)."""
        owners = self.owner + self._owners_for_mirrors()
        for weight, owner, frozen in zip(
            self._weights(self.owned + self.mirrors), owners, self._snapshot
        ):
            weight.copy_(torch.where(self._updatable(owner), weight, frozen))

    def state_dict(self) -> dict:
        return {**super().state_dict(), "owner": [o.clone() for o in self.owner]}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.owner = [o.clone() for o in state["owner"]]
        self._active = None
