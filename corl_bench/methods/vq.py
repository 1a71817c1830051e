"""QSA (quantized spaces alignment) of VQ-CD (arXiv 2410.15698) as a reusable torch module.

Every task gets its own :class:`TaskVQ`: an MLP vector-quantized encoder/decoder pair for
states and another for actions, each with its own codebook. Nothing is shared between tasks,
so fitting task ``k`` can never change what tasks ``< k`` learned (their modules are frozen
after their fit). The aligned spaces have the same width for every task, whatever the task's
own observation/action widths: ``state_latents * latent_dim`` (10 * 2 = 20) for states and
``action_latents * latent_dim`` (5 * 2 = 10) for actions.

Vector quantization of a vector ``z_e`` of width ``q * p``: split it into ``q`` chunks of width
``p``, snap each chunk to its nearest codebook row (Euclidean), concatenate. The loss is the
standard VQ-VAE one (van den Oord et al., 2017)::

    recon MSE + ||sg(z_e) - z_q||^2 + beta * ||z_e - sg(z_q)||^2      (beta = 0.25)

with every squared norm written as a mean over elements (``F.mse_loss``), and a
straight-through estimator carrying the decoder's gradient to the encoder. The
straight-through output is *exactly* the selected codebook rows in the forward pass (a custom
autograd function, not ``z_e + (z_q - z_e).detach()``, which differs from ``z_q`` by rounding),
so quantized vectors are bit-equal to codebook entries.

After every optimizer step every codebook row is clipped (rescaled) to norm ``<= rho``
(``rho = 3.0``): a hard projection, not a penalty.

Codebook init: uniform ``U(-1/num_codes, 1/num_codes)`` per entry (the default, as in the
common VQ-VAE reference implementations), or, with ``codebook_init="data"``, rows drawn from
the untrained encoder's outputs on the task's first batch (then clipped to ``rho``). The
tiny uniform codebook only moves by about ``lr`` per Adam step, so in the first few hundred
steps the encoder outputs run away from it and the VQ loss spikes before it settles (over a
full per-task budget it does settle). The data init shortens that transient and uses more of
the codebook, which matters for short QSA budgets.

Inputs to the state encoder are expected to be normalized by the caller; this module does not
normalize. Actions are expected in ``[-1, 1]``; the action decoder ends in ``tanh``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from corl_bench.errors import UsageError
from corl_bench.methods.optim import adam

DEFAULT_CONFIG: dict[str, Any] = {
    "num_codes": 512,  # codebook entries per task (states and actions each)
    "state_latents": 10,  # q for states
    "action_latents": 5,  # q for actions
    "latent_dim": 2,  # p
    "hidden": 256,  # MLP hidden width (2 hidden layers, ReLU)
    "commitment": 0.25,  # beta
    "rho": 3.0,  # codebook-norm clip
    # Fit defaults (fit_task arguments when not given explicitly). ``steps`` is not from the
    # paper: it is this harness's per-task QSA budget.
    "steps": 10_000,
    "batch_size": 256,
    "lr_start": 1e-3,
    "lr_end": 1e-4,
    "codebook_init": "uniform",  # or "data"
}
CODEBOOK_INITS = ("uniform", "data")

SampleFn = Callable[[int], tuple[np.ndarray, np.ndarray]]


class _StraightThrough(torch.autograd.Function):
    """Forward: the quantized values exactly; backward: the gradient goes to ``z_e`` unchanged."""

    @staticmethod
    def forward(ctx, z_e: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        return z_q.clone()

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return grad, None


def _uniform_(tensor: torch.Tensor, bound: float, generator: torch.Generator | None) -> None:
    with torch.no_grad():
        tensor.uniform_(-bound, bound, generator=generator)


NEAREST_ROWS = 1 << 15  # chunks per distance block in ``nearest`` (64 MB at 512 codes)


class VectorQuantizer(nn.Module):
    """Quantizes ``(..., latent_count * latent_dim)`` vectors chunk-wise against one codebook."""

    def __init__(
        self,
        num_codes: int = 512,
        latent_count: int = 10,
        latent_dim: int = 2,
        commitment: float = 0.25,
        rho: float = 3.0,
    ):
        super().__init__()
        if num_codes < 1 or latent_count < 1 or latent_dim < 1:
            raise ValueError("num_codes, latent_count and latent_dim must be positive")
        if rho <= 0:
            raise ValueError(f"rho must be positive, got {rho}")
        self.num_codes = int(num_codes)
        self.latent_count = int(latent_count)
        self.latent_dim = int(latent_dim)
        self.commitment = float(commitment)
        self.rho = float(rho)
        self.codebook = nn.Parameter(torch.empty(self.num_codes, self.latent_dim))
        self.reset_parameters()

    @property
    def width(self) -> int:
        return self.latent_count * self.latent_dim

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        _uniform_(self.codebook, 1.0 / self.num_codes, generator)

    def _chunks(self, z: torch.Tensor) -> torch.Tensor:
        if z.shape[-1] != self.width:
            raise ValueError(
                f"expected last dim {self.width} "
                f"(= {self.latent_count} x {self.latent_dim}), got {z.shape[-1]}"
            )
        return z.reshape(-1, self.latent_dim)

    def nearest(self, z_e: torch.Tensor) -> torch.Tensor:
        """Codes ``(..., latent_count)`` of the nearest codebook row for every chunk of ``z_e``.

        argmin_c ||x - c||^2 = argmin_c (||c||^2 - 2 x.c): the chunk's own norm is the same for
        every code, so it is left out, and the rest is one fused product (``addmm``). The
        (chunks x codes) matrix is built ``NEAREST_ROWS`` chunks at a time: a whole task's
        states at once (QSA's latent statistics, 200k states x 10 chunks x 512 codes) would
        otherwise hold several GB. A training batch is one block."""
        flat = self._chunks(z_e).detach()
        codebook = self.codebook.detach()
        squared = codebook.pow(2).sum(1)[None, :]
        blocks = [
            torch.addmm(squared, block, codebook.t(), alpha=-2.0).argmin(1)
            for block in flat.split(NEAREST_ROWS)
        ]
        codes = torch.cat(blocks) if blocks else flat.new_zeros(0, dtype=torch.long)
        return codes.reshape(*z_e.shape[:-1], self.latent_count)

    def lookup(self, codes: torch.Tensor) -> torch.Tensor:
        """Codebook rows for ``codes`` ``(..., latent_count)``, concatenated to ``(..., width)``."""
        rows = self.codebook[codes.reshape(-1)]
        return rows.reshape(*codes.shape[:-1], self.width)

    def forward(self, z_e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(z_q straight-through, vq_loss, codes)``.

        ``vq_loss = ||sg(z_e) - z_q||^2 + commitment * ||z_e - sg(z_q)||^2`` (means). The first
        output equals the codebook rows exactly and sends its gradient to ``z_e`` unchanged.
        """
        codes = self.nearest(z_e)
        z_q = self.lookup(codes)
        codebook_loss = F.mse_loss(z_q, z_e.detach())
        commitment_loss = F.mse_loss(z_e, z_q.detach())
        vq_loss = codebook_loss + self.commitment * commitment_loss
        return _StraightThrough.apply(z_e, z_q.detach()), vq_loss, codes

    @torch.no_grad()
    def quantize(self, z: torch.Tensor) -> torch.Tensor:
        """Snap ``z`` to the codebook (no gradient)."""
        return self.lookup(self.nearest(z))

    @torch.no_grad()
    def init_from_data_(self, z_e: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """Set the codebook to chunks of ``z_e`` drawn at random (without replacement when there
        are enough), then clip to ``rho``."""
        chunks = self._chunks(z_e.detach())
        if chunks.shape[0] >= self.num_codes:
            index = torch.randperm(chunks.shape[0], generator=generator)[: self.num_codes]
        else:
            index = torch.randint(chunks.shape[0], (self.num_codes,), generator=generator)
        self.codebook.copy_(chunks[index.to(chunks.device)])
        self.clip_codebook_()

    @torch.no_grad()
    def clip_codebook_(self) -> None:
        """Rescale every codebook row with norm above ``rho`` back to norm ``rho`` (in place)."""
        norms = self.codebook.norm(dim=1, keepdim=True)
        scale = (self.rho / norms.clamp_min(1e-12)).clamp(max=1.0)
        self.codebook.mul_(scale)

    def extra_repr(self) -> str:
        return (
            f"num_codes={self.num_codes}, latent_count={self.latent_count}, "
            f"latent_dim={self.latent_dim}, commitment={self.commitment}, rho={self.rho}"
        )


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, out_dim),
    )


class TaskVQ(nn.Module):
    """One task's state VQE/VQD, action VQE/VQD and their two quantizers."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        num_codes: int = 512,
        state_latents: int = 10,
        action_latents: int = 5,
        latent_dim: int = 2,
        hidden: int = 256,
        commitment: float = 0.25,
        rho: float = 3.0,
    ):
        super().__init__()
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.state_vq = VectorQuantizer(num_codes, state_latents, latent_dim, commitment, rho)
        self.action_vq = VectorQuantizer(num_codes, action_latents, latent_dim, commitment, rho)
        self.state_encoder = _mlp(self.obs_dim, hidden, self.state_vq.width)
        self.state_decoder = _mlp(self.state_vq.width, hidden, self.obs_dim)
        self.action_encoder = _mlp(self.act_dim, hidden, self.action_vq.width)
        self.action_decoder = _mlp(self.action_vq.width, hidden, self.act_dim)

    @property
    def aligned_obs_dim(self) -> int:
        return self.state_vq.width

    @property
    def aligned_act_dim(self) -> int:
        return self.action_vq.width

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Re-draw every weight (PyTorch's default Linear init; uniform codebooks) from
        ``generator``."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                bound = 1.0 / math.sqrt(module.in_features)
                _uniform_(module.weight, bound, generator)
                if module.bias is not None:
                    _uniform_(module.bias, bound, generator)
        self.state_vq.reset_parameters(generator)
        self.action_vq.reset_parameters(generator)

    def clip_codebooks_(self) -> None:
        self.state_vq.clip_codebook_()
        self.action_vq.clip_codebook_()

    def encode_state(self, s: torch.Tensor) -> torch.Tensor:
        """Aligned (quantized, straight-through) state ``(..., state_latents * latent_dim)``."""
        return self.state_vq(self.state_encoder(s))[0]

    def decode_state(self, z: torch.Tensor) -> torch.Tensor:
        return self.state_decoder(z)

    def encode_action(self, a: torch.Tensor) -> torch.Tensor:
        """Aligned (quantized, straight-through) action ``(..., action_latents * latent_dim)``."""
        return self.action_vq(self.action_encoder(a))[0]

    def decode_action(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.action_decoder(z))

    def loss(
        self, states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Reconstruction MSE of states and actions through quantization plus both VQ losses."""
        z_s, vq_s, _ = self.state_vq(self.state_encoder(states))
        z_a, vq_a, _ = self.action_vq(self.action_encoder(actions))
        state_recon = F.mse_loss(self.decode_state(z_s), states)
        action_recon = F.mse_loss(self.decode_action(z_a), actions)
        total = state_recon + action_recon + vq_s + vq_a
        parts = {
            "total": float(total.detach()),
            "state_recon": float(state_recon.detach()),
            "action_recon": float(action_recon.detach()),
            "state_vq": float(vq_s.detach()),
            "action_vq": float(vq_a.detach()),
        }
        return total, parts


def _check_init(codebook_init: str) -> str:
    if codebook_init not in CODEBOOK_INITS:
        raise UsageError(
            f"unknown codebook_init '{codebook_init}'; valid: {', '.join(CODEBOOK_INITS)}"
        )
    return codebook_init


def cosine_lr(step: int, steps: int, lr_start: float, lr_end: float) -> float:
    """``lr_start`` at the first step, ``lr_end`` at the last, cosine in between."""
    if steps <= 1:
        return lr_start
    progress = step / (steps - 1)
    return lr_end + 0.5 * (lr_start - lr_end) * (1.0 + math.cos(math.pi * progress))


class QSA(nn.Module):
    """Per-task quantized spaces alignment: one :class:`TaskVQ` per task index, nothing shared.

    Tasks are added in order (``add_task(k, ...)`` needs tasks ``0..k-1`` present);
    :meth:`fit_task` adds a missing task itself, reading its widths off the first batch.
    ``state_dict``/``load_state_dict`` carry the per-task widths and fitted flags, so a fresh
    ``QSA`` with the same quantizer settings can load a saved one directly.
    """

    def __init__(
        self,
        num_codes: int = 512,
        state_latents: int = 10,
        action_latents: int = 5,
        latent_dim: int = 2,
        hidden: int = 256,
        commitment: float = 0.25,
        rho: float = 3.0,
        steps: int = DEFAULT_CONFIG["steps"],
        batch_size: int = DEFAULT_CONFIG["batch_size"],
        lr_start: float = DEFAULT_CONFIG["lr_start"],
        lr_end: float = DEFAULT_CONFIG["lr_end"],
        codebook_init: str = DEFAULT_CONFIG["codebook_init"],
    ):
        super().__init__()
        self.module_config = {
            "num_codes": int(num_codes),
            "state_latents": int(state_latents),
            "action_latents": int(action_latents),
            "latent_dim": int(latent_dim),
            "hidden": int(hidden),
            "commitment": float(commitment),
            "rho": float(rho),
        }
        self.fit_defaults = {
            "steps": int(steps),
            "batch_size": int(batch_size),
            "lr_start": float(lr_start),
            "lr_end": float(lr_end),
            "codebook_init": _check_init(codebook_init),
        }
        self.tasks = nn.ModuleList()
        self.fitted: list[bool] = []

    @classmethod
    def from_config(cls, config: dict | None = None) -> QSA:
        """Build from a dict with (a subset of) the keys of :data:`DEFAULT_CONFIG`."""
        config = dict(config or {})
        unknown = sorted(set(config) - set(DEFAULT_CONFIG))
        if unknown:
            raise UsageError(
                f"unknown QSA config key(s) {', '.join(unknown)}; "
                f"valid: {', '.join(DEFAULT_CONFIG)}"
            )
        return cls(**{**DEFAULT_CONFIG, **config})

    # ----------------------------------------------------------------------------- tasks
    @property
    def aligned_obs_dim(self) -> int:
        return self.module_config["state_latents"] * self.module_config["latent_dim"]

    @property
    def aligned_act_dim(self) -> int:
        return self.module_config["action_latents"] * self.module_config["latent_dim"]

    @property
    def num_tasks(self) -> int:
        return len(self.tasks)

    def has_task(self, task_index: int) -> bool:
        return 0 <= task_index < len(self.tasks)

    def task(self, task_index: int) -> TaskVQ:
        if not self.has_task(task_index):
            raise KeyError(f"QSA has no task {task_index} (it holds {len(self.tasks)})")
        return self.tasks[task_index]

    def add_task(
        self,
        task_index: int,
        obs_dim: int,
        act_dim: int,
        generator: torch.Generator | None = None,
    ) -> TaskVQ:
        """Create task ``task_index``'s TaskVQ (idempotent for the same widths).

        ``generator`` (a ``torch.Generator``) draws the initial weights; without it the global
        torch RNG does.
        """
        if self.has_task(task_index):
            existing = self.tasks[task_index]
            if (existing.obs_dim, existing.act_dim) != (obs_dim, act_dim):
                raise ValueError(
                    f"task {task_index} already exists with obs/act dims "
                    f"{existing.obs_dim}/{existing.act_dim}, not {obs_dim}/{act_dim}"
                )
            return existing
        if task_index != len(self.tasks):
            raise ValueError(
                f"tasks are added in order: next is {len(self.tasks)}, got {task_index}"
            )
        module = TaskVQ(int(obs_dim), int(act_dim), **self.module_config)
        if generator is not None:
            module.reset_parameters(generator)
        if len(self.tasks):  # keep every task on the device/dtype of the others
            reference = next(self.tasks[0].parameters())
            module = module.to(device=reference.device, dtype=reference.dtype)
        self.tasks.append(module)
        self.fitted.append(False)
        return module

    def freeze_task(self, task_index: int) -> None:
        module = self.task(task_index)
        module.requires_grad_(False)
        module.eval()
        self.fitted[task_index] = True

    # ------------------------------------------------------------------------------- fit
    def _as_tensor(self, module: TaskVQ, x) -> torch.Tensor:
        reference = next(module.parameters())
        return torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x).to(
            device=reference.device, dtype=reference.dtype
        )

    def _batch(self, module: TaskVQ, sample_fn: SampleFn, batch_size: int):
        return self._check_batch(module, *sample_fn(batch_size))

    def _check_batch(self, module: TaskVQ, states, actions):
        states = self._as_tensor(module, states)
        actions = self._as_tensor(module, actions)
        if states.ndim != 2 or states.shape[1] != module.obs_dim:
            raise ValueError(f"states must be (B, {module.obs_dim}), got {tuple(states.shape)}")
        if actions.ndim != 2 or actions.shape[1] != module.act_dim:
            raise ValueError(f"actions must be (B, {module.act_dim}), got {tuple(actions.shape)}")
        if states.shape[0] != actions.shape[0]:
            raise ValueError("states and actions must have the same batch size")
        return states, actions

    def fit_task(
        self,
        task_index: int,
        sample_fn: SampleFn,
        steps: int | None = None,
        batch_size: int | None = None,
        lr_start: float | None = None,
        lr_end: float | None = None,
        generator: torch.Generator | None = None,
        codebook_init: str | None = None,
    ) -> dict[str, float]:
        """Train task ``task_index``'s TaskVQ alone on ``sample_fn``'s data, then freeze it.

        ``sample_fn(batch_size) -> (states, actions)`` must give the current task's data only.
        Adam (fresh, this task's parameters only) with a cosine learning rate from ``lr_start``
        at the first step to ``lr_end`` at the last; the codebooks are clipped to norm ``rho``
        after every step. With ``generator`` the task's weights are (re)drawn from it first, so
        a fit depends only on ``generator`` and ``sample_fn``. ``codebook_init="data"`` sets
        both codebooks from the encoders' outputs on the first batch before the first step.
        Arguments left ``None`` take the config's fit defaults. A fitted (frozen) task cannot be
        fitted again.

        Returns ``loss_first`` (total loss of the first batch before any update), and
        ``loss_last``, ``state_recon``, ``action_recon``, ``state_vq``, ``action_vq`` and the
        codebook usage fractions measured on one fresh batch after training.
        """
        steps = self.fit_defaults["steps"] if steps is None else int(steps)
        batch_size = self.fit_defaults["batch_size"] if batch_size is None else int(batch_size)
        lr_start = self.fit_defaults["lr_start"] if lr_start is None else float(lr_start)
        lr_end = self.fit_defaults["lr_end"] if lr_end is None else float(lr_end)
        codebook_init = _check_init(codebook_init or self.fit_defaults["codebook_init"])
        if steps < 0 or batch_size < 1:
            raise ValueError(f"need steps >= 0 and batch_size >= 1, got {steps}, {batch_size}")

        first = None
        if not self.has_task(task_index):
            states, actions = sample_fn(batch_size)
            states, actions = np.asarray(states), np.asarray(actions)
            if states.ndim != 2 or actions.ndim != 2:
                raise ValueError("sample_fn must return 2-d (B, dim) states and actions")
            self.add_task(task_index, states.shape[-1], actions.shape[-1], generator)
            first = (states, actions)
        elif generator is not None and not self.fitted[task_index]:
            self.tasks[task_index].reset_parameters(generator)
        if self.fitted[task_index]:
            raise RuntimeError(f"QSA task {task_index} is already fitted and frozen")

        module = self.tasks[task_index]
        module.train()
        optimizer = adam(module.parameters(), lr=lr_start)
        loss_first = None
        for step in range(steps):
            if first is not None:
                states, actions = self._check_batch(module, *first)
                first = None
            else:
                states, actions = self._batch(module, sample_fn, batch_size)
            if step == 0 and codebook_init == "data":
                with torch.no_grad():
                    module.state_vq.init_from_data_(module.state_encoder(states), generator)
                    module.action_vq.init_from_data_(module.action_encoder(actions), generator)
            for group in optimizer.param_groups:
                group["lr"] = cosine_lr(step, steps, lr_start, lr_end)
            total, parts = module.loss(states, actions)
            if loss_first is None:
                loss_first = parts["total"]
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            module.clip_codebooks_()

        self.freeze_task(task_index)
        states, actions = self._batch(module, sample_fn, batch_size)
        with torch.no_grad():
            _, parts = module.loss(states, actions)
            state_codes = module.state_vq.nearest(module.state_encoder(states))
            action_codes = module.action_vq.nearest(module.action_encoder(actions))
        num_codes = self.module_config["num_codes"]
        return {
            "loss_first": parts["total"] if loss_first is None else loss_first,
            "loss_last": parts["total"],
            "state_recon": parts["state_recon"],
            "action_recon": parts["action_recon"],
            "state_vq": parts["state_vq"],
            "action_vq": parts["action_vq"],
            "state_code_usage": int(state_codes.unique().numel()) / num_codes,
            "action_code_usage": int(action_codes.unique().numel()) / num_codes,
            "steps": steps,
        }

    # --------------------------------------------------------------------------- helpers
    def _apply(self, task_index: int, x, fn: Callable[[TaskVQ, torch.Tensor], torch.Tensor]):
        """Run ``fn`` without grad; numpy in -> float32 numpy out, tensor in -> tensor out."""
        module = self.task(task_index)
        was_numpy = not torch.is_tensor(x)
        with torch.no_grad():
            out = fn(module, self._as_tensor(module, x))
        if was_numpy:
            return out.detach().cpu().numpy().astype(np.float32, copy=False)
        return out

    def encode_state(self, task_index: int, states, quantize: bool = True):
        """Aligned states: exact codebook rows, ``(..., aligned_obs_dim)``; with
        ``quantize=False`` the encoder's output before snapping (z_e)."""
        if not quantize:
            return self._apply(task_index, states, lambda m, s: m.state_encoder(s))
        return self._apply(task_index, states, lambda m, s: m.state_vq.quantize(m.state_encoder(s)))

    def encode_action(self, task_index: int, actions):
        """Aligned actions: exact codebook rows, ``(..., aligned_act_dim)``."""
        return self._apply(
            task_index, actions, lambda m, a: m.action_vq.quantize(m.action_encoder(a))
        )

    def decode_state(self, task_index: int, z, quantize: bool = False):
        """Task-space states from aligned ``z`` (snapped to the codebook first if ``quantize``)."""

        def fn(m: TaskVQ, z: torch.Tensor) -> torch.Tensor:
            return m.decode_state(m.state_vq.quantize(z) if quantize else z)

        return self._apply(task_index, z, fn)

    def decode_action(self, task_index: int, z, quantize: bool = False):
        """Task-space actions in ``[-1, 1]`` from aligned ``z`` (snapped first if ``quantize``)."""

        def fn(m: TaskVQ, z: torch.Tensor) -> torch.Tensor:
            return m.decode_action(m.action_vq.quantize(z) if quantize else z)

        return self._apply(task_index, z, fn)

    def parameter_count(self, task_index: int | None = None) -> int:
        """Number of parameters (codebooks included) of one task, or of all tasks."""
        modules = self.tasks if task_index is None else [self.task(task_index)]
        return sum(p.numel() for m in modules for p in m.parameters())

    # ------------------------------------------------------------------------ state dict
    def get_extra_state(self) -> dict:
        return {
            "module_config": dict(self.module_config),
            "dims": [(m.obs_dim, m.act_dim) for m in self.tasks],
            "fitted": list(self.fitted),
        }

    def set_extra_state(self, state: dict) -> None:
        # Runs before the children load, so tasks created here receive their saved weights.
        if state["module_config"] != self.module_config:
            raise ValueError(
                f"QSA settings differ: saved {state['module_config']}, here {self.module_config}"
            )
        for index, (obs_dim, act_dim) in enumerate(state["dims"]):
            self.add_task(index, obs_dim, act_dim)
        for index, fitted in enumerate(state["fitted"]):
            if fitted:
                self.freeze_task(index)
