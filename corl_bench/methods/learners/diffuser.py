"""The ``diffuser`` learner of VQ-CD: a Decision-Diffuser-style return-conditioned planner.

A temporal U-Net (``methods/diffusion/temporal.py``) denoises short windows of (normalized)
states x of shape (B, H, obs_dim) under a Gaussian diffusion (``methods/diffusion/gaussian.py``);
the current state is imposed on x[:, 0] by inpainting, the return by classifier-free
guidance, and an inverse-dynamics MLP, trained on every consecutive pair of a window inside
its episode (as DD's and CoD's inverse-dynamics losses use every pair), turns the first
planned transition (s_t, s_hat_{t+1}) into the action. An EMA copy of the U-Net
(``methods/diffusion/ema.py``) samples actions.
Facts taken from VQ-CD (arXiv 2410.15698) and its templates, Continual Diffuser
(JF-Hu/Continual_Diffuser) and Decision Diffuser (anuragajay/decision-diffuser); the code is
written for this harness. The defaults below are the learner's; the cards set the values a
run uses (``methods/_diffuser_learner.yaml``).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from corl_bench.methods.diffusion.ema import copy_to_ema, ema_step
from corl_bench.methods.diffusion.gaussian import PREDICTIONS, GaussianDiffusion
from corl_bench.methods.diffusion.temporal import GROUPS, TemporalUnet
from corl_bench.methods.learners.base import Learner
from corl_bench.methods.registry import register_learner

DEFAULTS: dict = {
    "horizon": 8,
    "dim": 128,
    "dim_mults": [1, 4, 8],
    "kernel_size": 5,
    "n_diffusion_steps": 200,
    "ddim_stride": 20,
    "ddim_eta": 1.0,  # as the card (CoD's DDIMSampler(eta=1)); 0 = deterministic DDIM
    "condition_dropout": 0.25,
    "guidance_scale": 1.2,
    "returns_condition": True,
    "clip_denoised": False,  # no clip; the card sets auto (= "data", see resolve_config)
    "ema_decay": 0.995,
    "ema_every": 10,
    "ema_start": 2000,
    "inv_hidden": 256,
    "target_return": 0.95,
    "prediction": "epsilon",  # DD / CoD / VQ-CD; "x0" = Diffuser's locomotion config
    "min_snr_gamma": None,  # off; Hang et al. 2023 use 5
    "noise_scale": 1.0,  # CoD's DDIMSampler; DD samples at 0.5
    # act with an EMA copy of the inverse dynamics too (DD and CoD act with their EMA model,
    # which holds it); off: the online inverse dynamics turns the EMA U-Net's plan into actions
    "ema_inverse_dynamics": False,
}


@register_learner("diffuser")
class DiffuserLearner(Learner):
    """Return-conditioned state diffusion + inverse dynamics (Decision Diffuser, VQ-CD)."""

    # the trainer samples state windows (window, returns, window_actions, pair_mask, ...)
    batch_kind = "windows"
    choices = {"prediction": PREDICTIONS}
    needs_task_id = False  # the masks strategy adds task identity

    @classmethod
    def resolve_config(cls, config: dict) -> dict:
        """``clip_denoised: auto`` is ``data``: x0 clipped to each task's trained range (no
        aligned space has a scalar bound)."""
        resolved = dict(config)
        if resolved.get("clip_denoised") == "auto":
            resolved["clip_denoised"] = "data"
        return resolved

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, config: dict):
        super().__init__()
        cfg = self.resolve_config(
            {**DEFAULTS, **config}
        )  # extra keys (lr, batch_size, ...) belong to the trainer
        self.config = cfg
        self.obs_dim, self.act_dim, self.num_tasks = int(obs_dim), int(act_dim), int(num_tasks)
        self.unet = TemporalUnet(
            horizon=int(cfg["horizon"]),
            transition_dim=self.obs_dim,
            dim=int(cfg["dim"]),
            dim_mults=tuple(cfg["dim_mults"]),
            kernel_size=int(cfg["kernel_size"]),
            returns_condition=bool(cfg["returns_condition"]),
            condition_dropout=float(cfg["condition_dropout"]),
        )
        self.diffusion = GaussianDiffusion(
            horizon=int(cfg["horizon"]),
            observation_dim=self.obs_dim,
            n_timesteps=int(cfg["n_diffusion_steps"]),
            clip_denoised=cfg["clip_denoised"],
            model=self.unet,
            own_model=False,
            prediction=str(cfg["prediction"]),
            min_snr_gamma=None if cfg["min_snr_gamma"] is None else float(cfg["min_snr_gamma"]),
            noise_scale=float(cfg["noise_scale"]),
        )
        hidden = int(cfg["inv_hidden"])
        self.inverse_dynamics = nn.Sequential(
            nn.Linear(2 * self.obs_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, self.act_dim),
        )
        self.ema_unet = copy.deepcopy(self.unet).requires_grad_(False)
        # on the U-Net's EMA schedule; it stays still while the online one is frozen (SWA's
        # frozen_after_first), so a frozen inverse dynamics acts as it was frozen
        self.ema_inverse_dynamics = (
            copy.deepcopy(self.inverse_dynamics).requires_grad_(False)
            if bool(cfg["ema_inverse_dynamics"])
            else None
        )
        # clip_denoised "data": x0 is clipped to the per-dimension range of the windows each
        # task trained on in its own phase (DD clips to [-1, 1], which is the range of its
        # CDF-normalized data); ``end_phase`` fixes the rows trained so far, so
        # replayed rows of a past task (memory, generated windows) never widen its range
        self.clip_to_data = cfg["clip_denoised"] == "data"
        if self.clip_to_data:
            self.register_buffer("data_low", torch.full((self.num_tasks, self.obs_dim), math.inf))
            self.register_buffer("data_high", torch.full((self.num_tasks, self.obs_dim), -math.inf))
            self.register_buffer("data_frozen", torch.zeros(self.num_tasks, dtype=torch.bool))
        # the aligned dims each task's states occupy (set_observation_masks; ones = all):
        # padded dims are neither noised, nor in the diffusion loss, nor sampled
        self.register_buffer("obs_masks", torch.ones(self.num_tasks, self.obs_dim))
        self._padded = False  # whether any mask leaves a dim out (known on the host: no sync)
        self.num_updates = 0
        self.last_ema_update: str | None = "copy"  # set by after_step
        self._last_losses: dict[str, torch.Tensor] = {}

    def set_observation_masks(self, masks: torch.Tensor) -> None:
        """Each task's aligned observation dims, (num_tasks, obs_dim) of 0/1 (the alignment's
        ``observation_mask``; under padding a task's own dims)."""
        masks = torch.as_tensor(masks, dtype=self.obs_masks.dtype)
        if masks.shape != self.obs_masks.shape:
            raise ValueError(
                f"observation masks of shape {tuple(masks.shape)}, "
                f"expected {tuple(self.obs_masks.shape)}"
            )
        self.obs_masks.copy_(masks.to(self.obs_masks.device))
        self._padded = not bool(masks.all())

    def _state_mask(self, task: torch.Tensor | None, batch: int) -> torch.Tensor | None:
        """(B, 1, obs_dim): each row's task's dims, the union of all tasks' without a task
        id; None when every dim of every task is in use (no padding)."""
        if not self._padded:
            return None
        if task is None:
            return self.obs_masks.amax(dim=0).expand(batch, 1, -1)
        return self.obs_masks[task.long()][:, None, :]

    @property
    def last_losses(self) -> dict[str, float]:
        """The last ``loss`` call's two parts as floats (kept on the device until read, so
        training syncs with the host once per ``train_steps`` call, not once per update)."""
        return {key: float(value) for key, value in self._last_losses.items()}

    # training --------------------------------------------------------------------------
    def loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Diffusion loss on ``window`` (B, H, obs_dim) given ``returns`` (B, 1), plus the
        inverse-dynamics MSE of a_{t+k} from (s_{t+k}, s_{t+k+1}) over the window's H - 1
        consecutive pairs (``window_actions`` (B, H-1, act_dim)), averaged over the entries
        ``pair_mask`` (B, H-1, act_dim) keeps: the task's action dims of the pairs inside the
        episode. The two parts are summed (CoD; DD halves the sum, which Adam does not see)."""
        returns = batch["returns"] if self.unet.returns_condition else None
        window = batch["window"]
        if self.clip_to_data:
            self._track_range(window, batch.get("task"))
        state_mask = self._state_mask(batch.get("task"), window.shape[0])
        diffusion = self.diffusion.loss(window, returns, generator=generator, mask=state_mask)
        pairs = torch.cat([window[:, :-1], window[:, 1:]], dim=-1)
        mask = batch["pair_mask"].to(pairs.dtype)
        squared = (self.inverse_dynamics(pairs) - batch["window_actions"]) ** 2
        inverse = (squared * mask).sum() / mask.sum().clamp_min(1.0)
        self._last_losses = {"diffusion": diffusion.detach(), "inverse_dynamics": inverse.detach()}
        return diffusion + inverse

    def importance_output(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The per-example outputs whose Fisher / MAS importance the regularization strategy
        takes, both read as unit-variance Gaussian means (what the two MSE losses fit): the
        U-Net's epsilon for the window noised at a random diffusion step (the loss's steps,
        the inpainted first state left out) and the inverse dynamics' action."""
        x0 = batch["window"]
        t = torch.randint(0, self.diffusion.n_timesteps, (x0.shape[0],), device=x0.device)
        state_mask = self._state_mask(batch.get("task"), x0.shape[0])
        noise = torch.randn_like(x0) if state_mask is None else torch.randn_like(x0) * state_mask
        x_noisy = self.diffusion.q_sample(x0, t, noise)
        if self.diffusion.inpaint_first:
            x_noisy = torch.cat([x0[:, :1], x_noisy[:, 1:]], dim=1)
        returns = batch["returns"] if self.unet.returns_condition else None
        keep = torch.ones((x0.shape[0], 1), dtype=x0.dtype, device=x0.device)
        eps = self.unet(x_noisy, t, returns, condition_mask=keep) * self.diffusion.loss_weights
        if state_mask is not None:
            eps = eps * state_mask
        pairs = torch.cat([batch["obs"], batch["next_obs"]], dim=-1)
        action = self.inverse_dynamics(pairs) * batch["action_mask"].to(pairs.dtype)
        return {"mean": torch.cat([eps.flatten(1), action], dim=1)}

    @torch.no_grad()
    def _track_range(self, window: torch.Tensor, task: torch.Tensor | None) -> None:
        """Widen each batch task's row of the data range by the batch's windows; rows of
        tasks whose phase has ended (``end_phase``) are left as they were."""
        if task is None:
            task = torch.zeros(window.shape[0], dtype=torch.long, device=window.device)
        task = task.long()
        frozen = self.data_frozen[task][
            :, None
        ]  # a frozen row's windows count as +-inf: no change, no host sync
        low = window.amin(dim=1).to(self.data_low.dtype).masked_fill(frozen, math.inf)
        high = window.amax(dim=1).to(self.data_high.dtype).masked_fill(frozen, -math.inf)
        index = task[:, None].expand(-1, self.obs_dim)
        self.data_low.scatter_reduce_(0, index, low, "amin")
        self.data_high.scatter_reduce_(0, index, high, "amax")

    @torch.no_grad()
    def end_phase(self) -> None:
        """The learner hook called when a task's phase ends (as ``after_step`` after an
        update): every task row of the clip range trained so far is frozen."""
        if self.clip_to_data:
            self.data_frozen |= torch.isfinite(self.data_low).all(dim=1)

    def sampling_bounds(
        self, task: torch.Tensor | None, batch: int
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Per-sample (low, high) of shape (B, 1, obs_dim) for clip_denoised "data": each row's
        task's own range when the task is known, else (and for a row whose task never trained)
        the union of the trained tasks' ranges; None when nothing was trained yet (or another
        clip mode). Per row, so a batch of several tasks' rows clips each row as its task's
        own batch would."""
        if not self.clip_to_data:
            return None
        trained = torch.isfinite(self.data_low).all(dim=1)
        if not bool(trained.any()):
            return None
        if task is None:
            low, high = self.data_low[trained].amin(dim=0), self.data_high[trained].amax(dim=0)
            return low.expand(batch, 1, -1), high.expand(batch, 1, -1)
        low, high = self.data_low[task.long()], self.data_high[task.long()]
        if not bool(
            torch.isfinite(low).all()
        ):  # rows of a task that never trained: the union instead
            union_low, union_high = self.sampling_bounds(None, batch)
            untrained = ~trained[task.long()][:, None]
            low, high = (
                torch.where(untrained, union_low[:, 0], low),
                torch.where(untrained, union_high[:, 0], high),
            )
        return low[:, None], high[:, None]

    def reset_ema(self) -> None:
        copy_to_ema(self.unet, self.ema_unet)
        if self.ema_inverse_dynamics is not None:
            copy_to_ema(self.inverse_dynamics, self.ema_inverse_dynamics)

    @property
    def acting_inverse_dynamics(self) -> nn.Module:
        """The inverse dynamics that turns plans into actions (and labels generated windows):
        the EMA copy under ``ema_inverse_dynamics``, else the online one."""
        ema = self.ema_inverse_dynamics
        return ema if ema is not None else self.inverse_dynamics

    def get_extra_state(self) -> dict:
        """The EMA schedule's counter travels with the state dict (a resumed run continues it)."""
        return {"num_updates": self.num_updates}

    def set_extra_state(self, state: dict) -> None:
        self.num_updates = int(state["num_updates"])

    @torch.no_grad()
    def after_step(self) -> None:
        """Call after every optimizer step: EMA = online before ``ema_start`` updates, then
        EMA <- decay EMA + (1 - decay) online every ``ema_every`` updates (buffers copied)."""
        self.num_updates += 1
        # what the step did to the EMA ("copy", "lerp" or None): SWA copies the assembled
        # kernels in the copy phase and re-zeroes the EMA only when it changed
        schedule = (
            self.num_updates,
            int(self.config["ema_start"]),
            int(self.config["ema_every"]),
            float(self.config["ema_decay"]),
        )
        self.last_ema_update = ema_step(self.unet, self.ema_unet, *schedule)
        if self.ema_inverse_dynamics is not None and any(
            p.requires_grad for p in self.inverse_dynamics.parameters()
        ):
            ema_step(self.inverse_dynamics, self.ema_inverse_dynamics, *schedule)

    # acting ----------------------------------------------------------------------------
    @torch.no_grad()
    def plan(
        self,
        observations: torch.Tensor,
        generator: torch.Generator | None = None,
        model: nn.Module | None = None,
        task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The sampled state window (B, H, obs_dim) from the current states (DDIM, EMA U-Net);
        ``task`` picks the data range x0 is clipped to under clip_denoised "data"."""
        cfg = self.config
        returns = torch.full(
            (observations.shape[0], 1),
            float(cfg["target_return"]),
            device=observations.device,
            dtype=observations.dtype,
        )
        return self.diffusion.ddim_sample(
            observations,
            returns,
            int(cfg["ddim_stride"]),
            float(cfg["guidance_scale"]),
            generator=generator,
            model=model if model is not None else self.ema_unet,
            eta=float(cfg["ddim_eta"]),
            bounds=self.sampling_bounds(task, observations.shape[0]),
            mask=self._state_mask(task, observations.shape[0]),
        )

    @torch.no_grad()
    def predict(
        self,
        observations: torch.Tensor,
        task: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Actions (B, act_dim) in [-1, 1] for normalized observations (B, obs_dim)."""
        window = self.plan(observations, generator=generator, task=task)
        pairs = torch.cat([observations, window[:, 1]], dim=-1)
        return self.acting_inverse_dynamics(pairs).clamp(-1.0, 1.0)

    @torch.no_grad()
    def label_actions(
        self,
        observations: torch.Tensor,
        next_observations: torch.Tensor,
        task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Actions for given transitions (generative replay labels generated windows with the
        previous learner): the inverse dynamics it acts with, on (s_t, s_t+1)."""
        pairs = torch.cat([observations, next_observations], dim=-1)
        return self.acting_inverse_dynamics(pairs).clamp(-1.0, 1.0)

    @staticmethod
    def scale_width(config: dict, width: int) -> dict:
        """Presets and --param-budget scale the U-Net base width ``dim`` (rounded to a
        multiple of 8, which GroupNorm(8) and the step embedding need)."""
        scaled = dict(config)
        scaled["dim"] = max(GROUPS, int(round(int(width) / GROUPS)) * GROUPS)
        return scaled
