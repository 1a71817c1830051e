"""CuGRO's agent: a state-conditioned diffusion behavior model and a multi-head critic that
picks among the behavior model's sampled actions (Liu et al., ICML 2024; github NJU-RL/CuGRO).

- Behavior model p(a | s): an MLP diffusion generator (``methods/generators.py``, CuGRO's
  ScoreNet layout), trained by denoising on every (s, a) row of the batch: the task's real
  pairs and the pairs the cugro strategy replays for past tasks.
- Critic Q_k(s, a) (``diffusion_SDE/model.py`` ``MultiHeadCritic``): a shared MLP of three
  SiLU layers over [s, a] and one linear head per task; task k's head regresses the
  discounted Monte-Carlo return of task k's real data, standardized per task
  (``critic.py`` ``train_critic``: ``mean((Q(s, a) - R)^2)``; ``dataset.py``: gamma 0.99,
  (R - mean) / max(std, 0.1)), on at most ``critic_batch_size`` real rows of the batch (CuGRO's
  critic trains on batches of 4096 real rows in its own process, while the behavior model's
  DDP step sees 8 x 4096). Rows whose ``value_mask`` is 0 (generated pairs, which have no
  return) do not enter that term; the strategy distils the old heads on them instead.
- Acting (``ScoreBase.select_actions`` / ``_select``, ``pallaral_eval_policy``): for each
  state, ``candidates`` actions (32) are sampled and clipped to [-1, 1], scored by the
  task's head, and ``select`` of them (4 on MuJoCo) are drawn without replacement with
  probability softmax(alpha * Q) (alpha 100), each logit first capped at the ``select``-th
  largest plus ``logit_cap`` (40); the action is their plain mean.

The learner reads windows of one step (``batch_kind`` windows, ``horizon`` 1) because those
carry each pair's return-to-go.
"""

from __future__ import annotations

import torch
from torch import nn

from corl_bench.methods.generators import DiffusionGenerator
from corl_bench.methods.learners.base import Learner
from corl_bench.methods.registry import register_learner
from corl_bench.seeding import RowStreams

DEFAULTS: dict = {
    "behavior": {},  # DiffusionGenerator settings (the card gives CuGRO's)
    "critic_hidden": 512,  # CuGRO MultiHeadCritic hdim (critic_type None -> 512)
    "critic_layers": 3,  # CuGRO SharedCriticNetwork: three Linear + SiLU layers
    "critic_lr": 1.0e-3,  # CuGRO critic.py: Adam(q.parameters(), lr=1e-3)
    # CuGRO critic.py: one process, --batch_size 4096 rows of real data per critic step (and
    # 4096 generated pairs of each past task for the replay); None = every real row of the batch
    "critic_batch_size": 4096,
    "candidates": 32,  # CuGRO pallaral_eval_policy: sample_per_state=32
    "select": 4,  # CuGRO utils.get_args: select_per_state 4 for cheetah / walker / swimmer, else 1
    "alpha": 100.0,  # CuGRO pallaral_eval_policy: env.alpha = 100
    "logit_cap": 40.0,  # CuGRO _select: allowed_max = sort(returns)[-num] + 40
}


class MultiHeadCritic(nn.Module):
    """Q_k(s, a): a shared SiLU MLP over [s, a], one linear head per task."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, layers: int, num_tasks: int):
        super().__init__()
        widths = [obs_dim + act_dim] + [int(hidden)] * int(layers)
        blocks: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            blocks += [nn.Linear(a, b), nn.SiLU()]
        self.shared = nn.Sequential(*blocks)
        self.heads = nn.Linear(int(hidden), int(num_tasks))  # the task heads side by side

    def forward(
        self, observations: torch.Tensor, actions: torch.Tensor, task: torch.Tensor
    ) -> torch.Tensor:
        """(B,) values of each row under its own task's head."""
        values = self.heads(self.shared(torch.cat([observations, actions], dim=-1)))
        return values.gather(1, task.long().view(-1, 1)).squeeze(1)


def select_among(
    values: torch.Tensor,
    candidates: torch.Tensor,
    alpha: float,
    select: int,
    logit_cap: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """CuGRO's ``_select`` batched: values (N, C), candidates (N, C, A) -> (N, A).

    Logits alpha * Q, capped at the ``select``-th largest + ``logit_cap``; ``select`` rows
    drawn without replacement with probability softmax(logits); their plain mean."""
    logits = alpha * values.float()
    kth = logits.topk(select, dim=1).values[:, -1:]
    logits = torch.minimum(logits, kth + logit_cap)
    probabilities = torch.softmax(logits, dim=1)
    if isinstance(generator, RowStreams):
        index = generator.multinomial(probabilities, select)
    else:
        index = torch.multinomial(probabilities, select, replacement=False, generator=generator)
    chosen = candidates.gather(1, index[..., None].expand(-1, -1, candidates.shape[-1]))
    return chosen.mean(dim=1)


@register_learner("cugro")
class CuGROAgent(Learner):
    batch_kind = "windows"  # one-step windows: (s, a) with its return-to-go
    generates_actions = True  # the cugro strategy labels replayed states with ``behavior``
    needs_task_id = True  # the critic's head is the task's

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, config: dict):
        super().__init__()
        cfg = {**DEFAULTS, **config}
        if int(cfg.get("horizon", 1)) != 1:
            raise ValueError(
                "the cugro learner learns single (state, action) pairs: learner.horizon must be 1"
            )
        self.config = cfg
        self.obs_dim, self.act_dim, self.num_tasks = int(obs_dim), int(act_dim), int(num_tasks)
        self.behavior = DiffusionGenerator(
            self.act_dim, self.obs_dim, cfg["behavior"], network="mlp"
        )
        self.critic = MultiHeadCritic(
            self.obs_dim, self.act_dim, cfg["critic_hidden"], cfg["critic_layers"], self.num_tasks
        )
        self.candidates, self.select = int(cfg["candidates"]), int(cfg["select"])
        if not 1 <= self.select <= self.candidates:
            raise ValueError("cugro learner: select must be between 1 and candidates")
        self.last_losses: dict[str, float] = {}

    # training --------------------------------------------------------------------------
    def parameter_groups(self, lr: float) -> list[dict]:
        """The behavior model at the learner's lr, the critic at ``critic_lr`` (CuGRO: two
        Adams)."""
        return [
            {"params": list(self.behavior.net.parameters()), "lr": float(lr)},
            {"params": list(self.critic.parameters()), "lr": float(self.config["critic_lr"])},
        ]

    def clip_gradients(self, max_norm: float | None) -> None:
        """CuGRO clips the behavior model's gradient norm (main-gene.py, 1.0), not the critic's:
        ``learner.behavior.grad_clip`` (the learner-wide ``grad_clip`` is not used)."""
        clip = self.behavior.config.get("grad_clip")
        if clip:
            torch.nn.utils.clip_grad_norm_(self.behavior.net.parameters(), float(clip))

    def critic_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """mean over the first ``critic_batch_size`` rows with a return ((Q_task(s, a) - R)^2)."""
        values = self.critic(batch["observations"], batch["actions"], batch["task"])
        returns = batch["returns"].reshape(-1).to(values.dtype)
        weight = batch.get("value_mask")
        weight = torch.ones_like(values) if weight is None else weight.reshape(-1).to(values.dtype)
        limit = self.config.get("critic_batch_size")
        if limit is not None:  # the rows with a return come first in a replay-mixed batch
            weight = weight * (torch.cumsum(weight, dim=0) <= int(limit)).to(weight.dtype)
        return (weight * (values - returns) ** 2).sum() / weight.sum().clamp_min(1.0)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Behavior denoising loss on every row plus the critic's regression on real rows."""
        actions = batch["actions"][:, None]
        self.behavior.track_range(actions)
        behavior = self.behavior.loss(actions, batch["observations"])
        critic = self.critic_loss(batch)
        self.last_losses = {"behavior": float(behavior.detach()), "critic": float(critic.detach())}
        return behavior + critic

    # acting ----------------------------------------------------------------------------
    @torch.no_grad()
    def sample_actions(
        self, observations: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """One behavior sample per state, clipped to [-1, 1] (CuGRO ``action_sample``)."""
        return self.behavior.sample(observations, generator=generator)[:, 0].clamp(-1.0, 1.0)

    @torch.no_grad()
    def predict(
        self, observations: torch.Tensor, task: torch.Tensor | None, generator=None
    ) -> torch.Tensor:
        if task is None:
            raise ValueError(
                "the cugro learner scores candidates with the task's critic head: "
                "it needs the task id"
            )
        count = observations.shape[0]
        states = observations.repeat_interleave(self.candidates, dim=0)
        per_candidate = (  # several tasks in one call: each row on its task's stream
            generator.expanded(self.candidates) if isinstance(generator, RowStreams) else generator
        )
        actions = self.sample_actions(states, per_candidate)
        values = self.critic(states, actions, task.repeat_interleave(self.candidates)).view(
            count, self.candidates
        )
        return select_among(
            values,
            actions.view(count, self.candidates, -1),
            float(self.config["alpha"]),
            self.select,
            float(self.config["logit_cap"]),
            generator,
        )

    @torch.no_grad()
    def label_actions(
        self,
        observations: torch.Tensor,
        next_observations: torch.Tensor | None,
        task: torch.Tensor | None,
    ) -> torch.Tensor:
        """Generated states' actions: one behavior sample each (CuGRO's replay labels)."""
        return self.sample_actions(observations)

    @staticmethod
    def scale_width(config: dict, width: int) -> dict:
        """Presets and --param-budget scale the critic's width (the behavior model's widths
        are the card's ``learner.behavior.hidden``, set per preset)."""
        scaled = dict(config)
        scaled["critic_hidden"] = int(width)
        return scaled
