"""Behavior cloning: an MLP policy regressed onto the dataset's actions.

The network follows Continual World's actor trunk (Dense -> LayerNorm -> tanh, then Dense
layers with the chosen activation) with a deterministic tanh-squashed output. Task
conditioning: one output head per task on an input without the task id (``heads``, CW's
default: ``multihead_archs=True, hide_task_id=True``), a one-hot task id appended to the
input (``onehot``), or none (``none``: the learner can then act without a task id).
"""

from __future__ import annotations

import torch
from torch import nn

from corl_bench.methods.learners.base import Learner
from corl_bench.methods.registry import register_learner

ACTIVATIONS = {"relu": nn.ReLU, "leaky_relu": nn.LeakyReLU, "tanh": nn.Tanh, "mish": nn.Mish}
CONDITIONINGS = ("onehot", "heads", "none")


@register_learner("bc")
class BCLearner(Learner):
    choices = {"activation": tuple(sorted(ACTIVATIONS)), "conditioning": CONDITIONINGS}

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, config: dict):
        super().__init__()
        conditioning = config.get("conditioning", "onehot")
        if conditioning not in CONDITIONINGS:
            raise ValueError(f"bc conditioning must be one of {CONDITIONINGS}, not {conditioning}")
        self.conditioning = conditioning
        self.num_tasks = num_tasks
        self.act_dim = act_dim
        hidden = list(config.get("hidden", [256, 256]))
        name = config.get("activation", "relu")
        if name not in ACTIVATIONS:
            raise ValueError(f"bc activation must be one of {sorted(ACTIVATIONS)}, not {name}")
        activation = ACTIVATIONS[name]
        if name == "leaky_relu":  # torch's default slope 0.01; CW's tf.nn.leaky_relu: 0.2
            slope = float(config.get("negative_slope", 0.01))
            activation = lambda: nn.LeakyReLU(slope)  # noqa: E731
        in_dim = obs_dim + (num_tasks if conditioning == "onehot" else 0)
        layers: list[nn.Module] = [nn.Linear(in_dim, hidden[0])]
        if config.get("layer_norm", True):
            layers += [nn.LayerNorm(hidden[0]), nn.Tanh()]
        else:
            layers.append(activation())
        for width_in, width_out in zip(hidden[:-1], hidden[1:]):
            layers += [nn.Linear(width_in, width_out), activation()]
        self.trunk = nn.Sequential(*layers)
        heads = num_tasks if conditioning == "heads" else 1
        self.head = nn.Linear(hidden[-1], act_dim * heads)

    @property
    def needs_task_id(self) -> bool:
        return self.conditioning != "none"

    def forward(self, observations: torch.Tensor, task: torch.Tensor | None) -> torch.Tensor:
        if self.conditioning == "onehot":
            # a comparison, not F.one_hot: per-example gradients (torch.func.vmap) go through it
            onehot = (task[:, None] == torch.arange(self.num_tasks, device=task.device)).to(
                observations.dtype
            )
            observations = torch.cat([observations, onehot], dim=-1)
        out = self.head(self.trunk(observations))
        if self.conditioning == "heads":
            out = out.view(-1, self.num_tasks, self.act_dim)
            index = task.long().view(-1, 1, 1).expand(-1, 1, self.act_dim)
            out = out.gather(1, index).squeeze(1)  # each sample's own task's head
        return torch.tanh(out)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Mean squared error over the action dimensions that exist for each sample's task."""
        predicted = self(batch["observations"], batch["task"])
        mask = batch["action_mask"]
        return (((predicted - batch["actions"]) ** 2) * mask).sum() / mask.sum().clamp_min(1.0)

    def importance_output(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The per-example outputs whose Fisher / MAS importance the regularization strategy
        takes: the squashed actions, the mean of a fixed-std Gaussian policy (what the MSE loss
        fits), with the dimensions the task lacks zeroed so they carry no importance."""
        return {"mean": self(batch["observations"], batch["task"]) * batch["action_mask"]}

    def head_parameter_names(self) -> set[str]:
        """The per-task heads (``conditioning: heads``), which strategies leave alone."""
        return {"head.weight", "head.bias"} if self.conditioning == "heads" else set()

    @torch.no_grad()
    def predict(
        self, observations: torch.Tensor, task: torch.Tensor | None, generator=None
    ) -> torch.Tensor:
        return self(observations, task)

    @torch.no_grad()
    def label_actions(
        self,
        observations: torch.Tensor,
        next_observations: torch.Tensor | None,
        task: torch.Tensor | None,
    ) -> torch.Tensor:
        """Actions for given states (generative replay labels generated states with the previous
        learner, as DGR and t-DGR do)."""
        return self(observations, task)

    @staticmethod
    def scale_width(config: dict, width: int) -> dict:
        """Presets and --param-budget scale the hidden width, keeping the depth."""
        scaled = dict(config)
        scaled["hidden"] = [int(width)] * len(config.get("hidden", [256, 256]))
        return scaled
