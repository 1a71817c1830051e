"""Gaussian diffusion over windows (B, H, D): the schedule, the training loss, the samplers.

- A cosine schedule (Nichol & Dhariwal); the network predicts epsilon (DD, CoD, VQ-CD) or,
  with ``prediction="x0"``, the clean window (Diffuser's locomotion config); an MSE (or L1)
  loss, optionally Min-SNR-gamma weighted (Hang et al. 2023); with ``inpaint_first`` (the
  planner) the current state is imposed on x[:, 0] (on the noisy input, and on an x0
  prediction) and weighted 0 in the loss.
- x0 is clipped at every denoising step to [-c, c] for a scalar ``clip_denoised`` bound, or
  to per-dimension ``bounds`` (low, high) the caller passes at sampling time, or not at all;
  a clipped step uses the epsilon recomputed from the clipped x0, so a DDIM step is the step
  of the clipped x0's posterior (the diffusers library's ``use_clipped_model_output``).
- Sampling: DDIM over the steps 0, s, 2s, ... below K (``eta`` = 0 is deterministic given the
  initial noise, ``eta`` = 1 draws fresh noise at every step, as CoD's DDIMSampler), or the
  full ancestral chain; the initial and the per-step noise are N(0, I) times ``noise_scale``
  (CoD: 1; DD: 0.5). Classifier-free guidance out_u + w (out_c - out_u) acts on the network's
  output (epsilon or x0, as DD's sampler does) from one call on the batch stacked twice (the
  second half with the condition dropped).
- ``mask`` (B, 1, D) of 0/1, where given, marks the dimensions that exist (a padded state's
  own dims): the others are neither noised, nor in the loss, nor sampled (they stay 0), so
  zero-padding a state adds no noise channels the network must learn to ignore.

Any network with the ``TemporalUnet`` call signature drives it (the U-Net, the MLP
denoiser); the learner and the generators choose the defaults.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from corl_bench.methods.diffusion.temporal import fixed_weights


def _clip_bound(clip: bool | float | str | None) -> float:
    """``clip_denoised`` as a bound: False/None/0 = no clipping, True = 1, a number = itself.
    ``data`` (per-dimension bounds the learner tracks and passes at sampling time) is no
    scalar bound here."""
    if clip is None or clip is False or clip == "data":
        return 0.0
    if clip is True:
        return 1.0
    if isinstance(clip, str):
        raise ValueError(
            f"clip_denoised '{clip}': 'auto' is resolved by the learner "
            "(DiffuserLearner.resolve_config); "
            "a learner needs a bool, a number or 'data'"
        )
    bound = float(clip)
    if bound < 0:
        raise ValueError(f"clip_denoised must be a bool or a bound >= 0, not {clip}")
    return bound


PREDICTIONS = ("epsilon", "x0")


def cosine_beta_schedule(steps: int, s: float = 0.008) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule (float64; betas clipped to 0.999)."""
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64) / steps
    alphas_cumprod = torch.cos((t + s) / (1 + s) * math.pi * 0.5) ** 2
    alphas_cumprod = alphas_cumprod / alphas_cumprod[0]
    betas = 1 - alphas_cumprod[1:] / alphas_cumprod[:-1]
    return betas.clamp(0.0, 0.999)


class GaussianDiffusion(nn.Module):
    """Schedule, training loss and samplers for a denoising network over windows (B, H, D).

    ``model`` is the default network for ``loss`` and the samplers (each also takes a
    ``model=`` override, e.g. the EMA copy). With ``own_model=False`` the model is only
    referenced, not registered as a submodule (the learner registers it itself, so its
    parameters are not listed twice). ``inpaint_first`` (the planner) imposes the current
    state on x[:, 0] and leaves it out of the loss; without it (generators) every step of
    the window is generated from noise. ``loss_type`` is ``l2`` (Decision Diffuser) or
    ``l1`` (t-DGR). ``prediction``, ``min_snr_gamma`` and ``noise_scale`` as in the module
    docstring.
    """

    def __init__(
        self,
        horizon: int,
        observation_dim: int,
        n_timesteps: int = 200,
        clip_denoised: bool | float = True,
        model: nn.Module | None = None,
        own_model: bool = True,
        inpaint_first: bool = True,
        loss_type: str = "l2",
        prediction: str = "epsilon",
        min_snr_gamma: float | None = None,
        noise_scale: float = 1.0,
    ):
        super().__init__()
        if n_timesteps < 1:
            raise ValueError("n_timesteps must be >= 1")
        if loss_type not in ("l1", "l2"):
            raise ValueError(f"loss_type must be l1 or l2, not {loss_type}")
        if prediction not in PREDICTIONS:
            raise ValueError(
                f"prediction must be one of {', '.join(PREDICTIONS)}, not {prediction}"
            )
        self.prediction = prediction
        # Min-SNR-gamma (Hang et al. 2023): None = every step weighted 1
        self.min_snr_gamma = None if min_snr_gamma is None else float(min_snr_gamma)
        if self.min_snr_gamma is not None and self.min_snr_gamma <= 0:
            raise ValueError(f"min_snr_gamma must be > 0 (or null: off), not {min_snr_gamma}")
        self.noise_scale = float(noise_scale)
        if self.noise_scale < 0:
            raise ValueError(f"noise_scale must be >= 0, not {noise_scale}")
        self.inpaint_first = bool(inpaint_first)
        self.loss_type = loss_type
        self.horizon = int(horizon)
        self.observation_dim = int(observation_dim)
        self.n_timesteps = int(n_timesteps)
        # x0 clipped to [-c, c] at every denoising step: True = 1 (DD's [-1, 1] limits),
        # a number = c
        self.clip_bound = _clip_bound(clip_denoised)
        self.clip_denoised = bool(self.clip_bound)
        if own_model or model is None:
            self.model = model
        else:
            object.__setattr__(self, "model", model)  # a reference, not a submodule

        betas = cosine_beta_schedule(self.n_timesteps)
        alphas = 1.0 - betas
        alphas_cumprod = torch.cumprod(alphas, dim=0)
        alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), alphas_cumprod[:-1]])
        posterior_variance = betas * (1.0 - alphas_cumprod_prev) / (1.0 - alphas_cumprod)
        schedule = {
            "betas": betas,
            "alphas_cumprod": alphas_cumprod,
            "alphas_cumprod_prev": alphas_cumprod_prev,
            "sqrt_alphas_cumprod": alphas_cumprod.sqrt(),
            "sqrt_one_minus_alphas_cumprod": (1.0 - alphas_cumprod).sqrt(),
            "sqrt_recip_alphas_cumprod": (1.0 / alphas_cumprod).sqrt(),
            "sqrt_recipm1_alphas_cumprod": (1.0 / alphas_cumprod - 1.0).sqrt(),
            "posterior_variance": posterior_variance,
            "posterior_log_variance_clipped": posterior_variance.clamp_min(1e-20).log(),
            "posterior_mean_coef1": betas * alphas_cumprod_prev.sqrt() / (1.0 - alphas_cumprod),
            "posterior_mean_coef2": (1.0 - alphas_cumprod_prev)
            * alphas.sqrt()
            / (1.0 - alphas_cumprod),
        }
        for name, value in schedule.items():
            self.register_buffer(name, value.to(torch.float32))
        # Decision Diffuser's state loss weights: 0 on the inpainted first state
        weights = torch.ones(self.horizon, self.observation_dim)
        if self.inpaint_first:
            weights[0] = 0.0
        self.register_buffer("loss_weights", weights)

    # helpers -------------------------------------------------------------------------
    def _model(self, model: nn.Module | None) -> nn.Module:
        model = model if model is not None else self.model
        if model is None:
            raise ValueError("no model: pass model= or construct GaussianDiffusion with one")
        return model

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        a = self.sqrt_alphas_cumprod[t].view(-1, 1, 1)
        b = self.sqrt_one_minus_alphas_cumprod[t].view(-1, 1, 1)
        return a * x0 + b * noise

    def guided_epsilon(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        returns: torch.Tensor | None,
        guidance_scale: float,
        model: nn.Module | None = None,
    ) -> torch.Tensor:
        """out_uncond + w (out_cond - out_uncond), both halves from one batched call (out:
        the network's epsilon, or its x0 under x0 prediction)."""
        model = self._model(model)
        if not getattr(model, "returns_condition", False):
            return model(x, t, returns, use_dropout=False)
        if returns is None:
            raise ValueError("a return-conditioned model needs returns (B, 1) to sample")
        if (
            guidance_scale == 1.0
        ):  # eps_u + 1 (eps_c - eps_u) = eps_c: one call, no unconditional half
            return model(x, t, returns, use_dropout=False)
        batch = x.shape[0]
        keep = torch.cat(
            [
                torch.ones(batch, 1, device=x.device, dtype=x.dtype),
                torch.zeros(batch, 1, device=x.device, dtype=x.dtype),
            ]
        )
        out = model(
            torch.cat([x, x]), torch.cat([t, t]), torch.cat([returns, returns]), condition_mask=keep
        )
        cond, uncond = out[:batch], out[batch:]
        return uncond + guidance_scale * (cond - uncond)

    def _noise(self, shape, reference: torch.Tensor, generator) -> torch.Tensor:
        """Gaussian noise from ``generator``: a ``torch.Generator``, or a ``seeding.RowStreams``
        (one generator per group of rows: a batch of several tasks, each on its own stream)."""
        if hasattr(generator, "randn"):
            return generator.randn(shape, device=reference.device, dtype=reference.dtype)
        return torch.randn(
            shape, generator=generator, device=reference.device, dtype=reference.dtype
        )

    def _sampling_noise(
        self, shape, reference: torch.Tensor, generator: torch.Generator | None
    ) -> torch.Tensor:
        """Noise of the samplers: ``noise_scale`` N(0, I)."""
        noise = self._noise(shape, reference, generator)
        return noise if self.noise_scale == 1.0 else noise * self.noise_scale

    def _start(
        self,
        first_state: torch.Tensor | None,
        generator: torch.Generator | None,
        batch_size: int | None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Initial noise (``noise_scale`` N(0, I)); with inpainting, x[:, 0] = first_state.
        Without a first state (a generator), ``batch_size`` windows of pure noise."""
        if first_state is None:
            if self.inpaint_first:
                raise ValueError("this diffusion inpaints the first state: pass first_state")
            if batch_size is None:
                raise ValueError("pass batch_size to sample without a first state")
            x = self._sampling_noise(
                (int(batch_size), self.horizon, self.observation_dim), self.betas, generator
            )
            return x if mask is None else x * mask.to(x.dtype)
        x = self._sampling_noise(
            (first_state.shape[0], self.horizon, first_state.shape[-1]), first_state, generator
        )
        if mask is not None:
            x = x * mask.to(x.dtype)
        if self.inpaint_first:
            x[:, 0] = first_state
        return x

    def _impose(self, x: torch.Tensor, first_state: torch.Tensor | None) -> None:
        if self.inpaint_first and first_state is not None:
            x[:, 0] = first_state

    def _clips(self, bounds: tuple[torch.Tensor, torch.Tensor] | None) -> bool:
        return bounds is not None or bool(self.clip_bound)

    def _x0(
        self,
        x: torch.Tensor,
        t: int,
        out: torch.Tensor,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """The clipped x0 at step t from the network's output (epsilon, or x0 itself)."""
        if self.prediction == "x0":
            x0 = out
        else:
            x0 = self.sqrt_recip_alphas_cumprod[t] * x - self.sqrt_recipm1_alphas_cumprod[t] * out
        if bounds is not None:  # per-dimension (low, high), broadcast against x0
            return torch.maximum(torch.minimum(x0, bounds[1]), bounds[0])
        return x0.clamp(-self.clip_bound, self.clip_bound) if self.clip_bound else x0

    def _denoised(
        self,
        x: torch.Tensor,
        t: int,
        out: torch.Tensor,
        first_state: torch.Tensor | None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(x0, epsilon) of a denoising step: the clipped x0 (an x0 prediction with the current
        state imposed on it, as training does) and the epsilon that, with it, gives x back:
        (x - sqrt(a_t) x0) / sqrt(1 - a_t). Without clipping an epsilon prediction is kept as
        it is (the same value up to rounding). Masked-out dims of x0 and epsilon are 0."""
        x0 = self._x0(x, t, out, bounds)
        if mask is not None:
            mask = mask.to(x0.dtype)
            x0 = x0 * mask
            if self.prediction == "epsilon" and not self._clips(bounds):
                return x0, out * mask
        if self.prediction == "x0" and self.inpaint_first and first_state is not None:
            x0 = x0.clone()
            x0[:, 0] = first_state
        elif not self._clips(bounds):
            return x0, out
        eps = (self.sqrt_recip_alphas_cumprod[t] * x - x0) / self.sqrt_recipm1_alphas_cumprod[t]
        return x0, eps if mask is None else eps * mask

    def snr_weights(self, t: torch.Tensor) -> torch.Tensor:
        """Min-SNR-gamma's loss weight per step t (B,): min(SNR_t, gamma) / SNR_t for epsilon
        prediction, min(SNR_t, gamma) for x0 prediction, SNR_t = a_t / (1 - a_t) (Hang et al.
        2023, eq. for each target); ones when ``min_snr_gamma`` is off."""
        if self.min_snr_gamma is None:
            return torch.ones(t.shape, device=t.device, dtype=self.alphas_cumprod.dtype)
        alpha = self.alphas_cumprod[t]
        snr = alpha / (1.0 - alpha)
        clipped = snr.clamp(max=self.min_snr_gamma)
        return clipped / snr if self.prediction == "epsilon" else clipped

    # training --------------------------------------------------------------------------
    def loss(
        self,
        x0: torch.Tensor,
        returns: torch.Tensor | None,
        generator: torch.Generator | None = None,
        model: nn.Module | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Weighted MSE (or L1) at one random step per window of the network's output against
        its target: the noise under epsilon prediction, the clean window ``x0`` (B, H, D)
        under x0 prediction (the prediction's first state replaced by the true one, as
        Diffuser and DD condition x_recon). Min-SNR-gamma multiplies each window's error by
        its step's weight. With ``mask`` (B, 1, D) the masked-out dims get no noise and no
        loss: the mean is over the entries the mask keeps (the plain mean when it keeps all)."""
        model = self._model(model)
        batch = x0.shape[0]
        t = torch.randint(0, self.n_timesteps, (batch,), generator=generator, device=x0.device)
        noise = self._noise(x0.shape, x0, generator)
        if mask is not None:
            mask = mask.to(x0.dtype)
            x0, noise = x0 * mask, noise * mask
        x_noisy = self.q_sample(x0, t, noise)
        if self.inpaint_first:
            x_noisy = torch.cat([x0[:, :1], x_noisy[:, 1:]], dim=1)  # inpaint the current state
        if getattr(model, "returns_condition", False):
            p = float(getattr(model, "condition_dropout", 0.0))
            keep = (torch.rand((batch, 1), generator=generator, device=x0.device) >= p).to(x0.dtype)
            out = model(x_noisy, t, returns, condition_mask=keep)
        else:
            out = model(x_noisy, t, returns)
        if self.prediction == "x0":
            if self.inpaint_first:
                out = torch.cat([x0[:, :1], out[:, 1:]], dim=1)
            target = x0
        else:
            target = noise
        error = (out - target).abs() if self.loss_type == "l1" else (out - target) ** 2
        error = error * self.loss_weights
        if self.min_snr_gamma is not None:
            error = error * self.snr_weights(t).to(error.dtype).view(-1, 1, 1)
        if mask is not None:
            return (error * mask).sum() / mask.expand_as(error).sum().clamp_min(1.0)
        return error.mean()

    # sampling --------------------------------------------------------------------------
    @torch.no_grad()
    @fixed_weights()
    def ddim_sample(
        self,
        first_state: torch.Tensor,
        returns: torch.Tensor | None,
        stride: int,
        guidance_scale: float,
        generator: torch.Generator | None = None,
        model: nn.Module | None = None,
        eta: float = 0.0,
        batch_size: int | None = None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """DDIM over the steps s * floor((K - 1) / s), ..., 2s, s, 0 (s = ``stride``; the first
        step is t = K - s when s divides K, as CoD's ``alphas_cumprod[::stride]``), inpainting
        x[:, 0] = first_state on the noise and after every step; eta = 0 is deterministic
        given the initial noise, eta = 1 adds the posterior's noise (DDPM's variance). Each
        update uses the clipped x0 and the epsilon recomputed from it. Returns (B, H, D). A
        generator passes ``first_state=None`` and ``batch_size``. ``bounds`` (low, high)
        clips x0 per dimension instead of the scalar ``clip_denoised`` bound; ``mask`` (B, 1,
        D) keeps the masked-out dims at 0 (no initial or per-step noise there)."""
        model = self._model(model)
        stride = int(stride)
        if stride < 1:
            raise ValueError("stride must be >= 1")
        steps = list(range(0, self.n_timesteps, stride))
        x = self._start(first_state, generator, batch_size, mask)
        one = torch.ones((), device=x.device, dtype=x.dtype)
        t_batch = torch.empty(x.shape[0], device=x.device, dtype=torch.long)
        for index in reversed(range(len(steps))):
            t = steps[index]
            alpha = self.alphas_cumprod[t]
            alpha_prev = self.alphas_cumprod[steps[index - 1]] if index > 0 else one
            out = self.guided_epsilon(x, t_batch.fill_(t), returns, guidance_scale, model)
            x0, eps = self._denoised(x, t, out, first_state, bounds, mask)
            if eta > 0:
                sigma = eta * ((1 - alpha_prev) / (1 - alpha) * (1 - alpha / alpha_prev)).sqrt()
            else:
                sigma = torch.zeros((), device=x.device, dtype=x.dtype)
            x = alpha_prev.sqrt() * x0 + (1 - alpha_prev - sigma**2).clamp_min(0).sqrt() * eps
            if eta > 0 and index > 0:
                noise = self._sampling_noise(x.shape, x, generator)
                x = x + sigma * (noise if mask is None else noise * mask.to(x.dtype))
            self._impose(x, first_state)
        return x

    @torch.no_grad()
    @fixed_weights()
    def p_sample_loop(
        self,
        first_state: torch.Tensor,
        returns: torch.Tensor | None,
        guidance_scale: float,
        generator: torch.Generator | None = None,
        model: nn.Module | None = None,
        batch_size: int | None = None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The full ancestral reverse process (all K steps from t = K - 1, the clipped x0's
        posterior mean and variance, noise times ``noise_scale``), inpainting x[:, 0] =
        first_state on the noise and after every step; ``bounds`` and ``mask`` as in
        ``ddim_sample``."""
        model = self._model(model)
        x = self._start(first_state, generator, batch_size, mask)
        t_batch = torch.empty(x.shape[0], device=x.device, dtype=torch.long)
        for t in reversed(range(self.n_timesteps)):
            out = self.guided_epsilon(x, t_batch.fill_(t), returns, guidance_scale, model)
            x0, _ = self._denoised(x, t, out, first_state, bounds, mask)
            x = self.posterior_mean_coef1[t] * x0 + self.posterior_mean_coef2[t] * x
            if t > 0:
                std = (0.5 * self.posterior_log_variance_clipped[t]).exp()
                noise = self._sampling_noise(x.shape, x, generator)
                x = x + std * (noise if mask is None else noise * mask.to(x.dtype))
            self._impose(x, first_state)
        return x
