"""The temporal U-Net: an epsilon network over state windows (B, H, D).

As Janner's ``diffuser/models/temporal.py`` (and Decision Diffuser's copy of it): residual
temporal blocks (Conv1d k=5 -> GroupNorm(8) -> Mish, twice, the embedding added after the
first conv through Mish + Linear, 1x1 conv residual when the width changes); ``dim_mults``
levels with Conv1d stride-2 downsampling except at the last level; two middle blocks;
ConvTranspose1d upsampling with skip connections. The condition (a return, a task one-hot)
is embedded beside the diffusion step and dropped per row for classifier-free guidance.

Every Conv1d / ConvTranspose1d is a real module called through its ``forward``, so the
PackNet strategy can parametrize ``.weight`` (torch.nn.utils.parametrize) and the SWA masks
write it.
"""

from __future__ import annotations

import contextlib
import math
import threading

import torch
from torch import nn
from torch.nn import functional as F

GROUPS = 8  # GroupNorm groups, as in Janner's / Ajay's Conv1dBlock

_fixed = threading.local()  # the weight matrices of the innermost ``fixed_weights()``


@contextlib.contextmanager
def fixed_weights():
    """Within it, each ``Conv1d`` builds its weight matrix once and reuses it at every call.

    A sampler calls the same U-Net 10 to K times with weights that do not change; a trimmed
    kernel's matrix (``Conv1d.trim_taps``) is a strided copy of the weight, which at the
    widest level costs more than the product it feeds when few rows are sampled. Only under
    ``torch.no_grad`` (a training forward builds it afresh); the matrices are dropped on
    exit, so a weight changed between two sampling calls is always read anew.
    """
    previous = getattr(_fixed, "matrices", None)
    _fixed.matrices = {}
    try:
        yield
    finally:
        _fixed.matrices = previous


class SinusoidalPosEmb(nn.Module):
    """Transformer-style sinusoidal embedding of the (float) diffusion step."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2 or dim < 4:
            raise ValueError(f"the step embedding needs an even dim >= 4, not {dim}")
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = -math.log(10000.0) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * scale)
        args = t.to(torch.float32)[:, None] * freqs[None, :]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1d(nn.Conv1d):
    """``nn.Conv1d`` computed on the CPU as im2col plus one matrix product.

    Same parameters and state-dict keys (parametrizations such as PackNet's masks apply to
    ``weight`` as usual), same result up to float rounding. The U-Net's inputs are tiny
    (batch x channels x horizon <= 32), where oneDNN's per-call cost dominates; the
    comparison with PyTorch's own convolution is ``test_conv_implementation`` in
    ``benchmarks/test_bench_diffuser.py``. CUDA tensors and configurations other than plain
    zero-padded convolutions use PyTorch's.

    Short inputs (``trim_taps``): a stride-1 kernel wider than the input reaches padding only
    with its outer taps (k = 5 on the U-Net's 2-step widest level: taps 0 and 4 never see a
    value), so those taps are left out of the product, with the padding trimmed to match: the
    same sum without its zero terms, 3/5 of the work at length 2.

    Sampling (``reuse_weights``): inside ``fixed_weights()`` the weight matrix, a strided copy
    when taps are trimmed, is built once per sampling call instead of once per U-Net call.
    """

    trim_taps = True
    reuse_weights = True  # inside ``fixed_weights()``

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (
            x.device.type != "cpu"
            or self.groups != 1
            or self.dilation != (1,)
            or self.padding_mode != "zeros"
            or not isinstance(self.padding, tuple)
        ):
            return super().forward(x)
        kernel, stride, pad = self.kernel_size[0], self.stride[0], self.padding[0]
        taps, left, right = slice(None), pad, pad
        if self.trim_taps and stride == 1 and pad >= x.shape[2]:
            low, high = (
                max(0, pad - x.shape[2] + 1),
                min(kernel, pad + x.shape[2]),
            )  # taps [low, high) reach x
            taps, left, right = slice(low, high), pad - low, pad - (kernel - high)
            kernel = high - low
        padded = F.pad(x, (left, right)) if left or right else x
        columns = padded.unfold(2, kernel, stride)  # (B, C, L_out, k)
        batch, channels, length, _ = columns.shape
        columns = columns.permute(0, 2, 1, 3).reshape(batch * length, channels * kernel)
        matrices = getattr(_fixed, "matrices", None)
        if (
            matrices is not None
            and self.reuse_weights
            and not torch.is_grad_enabled()
            and not torch.compiler.is_compiling()
        ):
            key = (id(self), kernel, left)
            if key not in matrices:
                matrices[key] = self._matrix(taps)
            weight = matrices[key]
        else:
            weight = self._matrix(taps)
        if self.bias is not None:
            out = torch.addmm(self.bias, columns, weight.t())
        else:
            out = columns @ weight.t()
        return out.reshape(batch, length, self.out_channels).transpose(1, 2)

    def _matrix(self, taps: slice) -> torch.Tensor:
        """The kernel's ``taps`` as a (C_out, C_in * k') matrix: a view of the whole kernel,
        a strided copy of a trimmed one."""
        return self.weight[:, :, taps].reshape(self.out_channels, -1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, length preserving (odd kernel, 'same' padding)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, groups: int = GROUPS):
        super().__init__()
        self.block = nn.Sequential(
            Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, embed_dim: int, kernel_size: int):
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_channels, out_channels, kernel_size),
                Conv1dBlock(out_channels, out_channels, kernel_size),
            ]
        )
        self.time_mlp = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, out_channels))
        self.residual_conv = (
            Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )

    def forward(
        self, x: torch.Tensor, embedding: torch.Tensor, projected: torch.Tensor | None = None
    ) -> torch.Tensor:
        """x: (B, C_in, L), embedding: (B, E) -> (B, C_out, L). ``projected``: this block's
        ``time_mlp(embedding)`` when the caller computed it (``TemporalUnet`` does, for every
        block in one product)."""
        projected = self.time_mlp(embedding) if projected is None else projected
        out = self.blocks[0](x) + projected.unsqueeze(-1)
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv = Conv1d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.ConvTranspose1d(channels, channels, 4, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


def drop_condition(
    embedding: torch.Tensor,
    dropout: float,
    use_dropout: bool,
    force_dropout: bool,
    condition_mask: torch.Tensor | None,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """Classifier-free guidance's condition dropout on a condition embedding (B, E)."""
    if condition_mask is not None:
        return embedding * condition_mask.reshape(-1, 1).to(embedding.dtype)
    if force_dropout:
        return torch.zeros_like(embedding)
    if use_dropout and dropout > 0:
        draw = torch.rand((embedding.shape[0], 1), generator=generator, device=embedding.device)
        return embedding * (draw >= dropout).to(embedding.dtype)
    return embedding


class TemporalUnet(nn.Module):
    """Epsilon network over state windows: (B, H, transition_dim) -> (B, H, transition_dim)."""

    # every block's Mish + Linear of the shared embedding in one product (same parameters and
    # result; 13 small products and 13 Mish calls fewer per forward at three levels)
    batch_embeddings = True

    def __init__(
        self,
        horizon: int,
        transition_dim: int,
        dim: int = 128,
        dim_mults: tuple[int, ...] = (1, 4, 8),
        kernel_size: int = 5,
        returns_condition: bool = True,
        condition_dropout: float = 0.25,
        condition_dim: int = 1,
        trajectory_time: bool = False,
    ):
        super().__init__()
        dim_mults = tuple(int(m) for m in dim_mults)
        levels = len(dim_mults)
        if levels < 2:
            raise ValueError("dim_mults needs at least two levels")
        factor = 2 ** (levels - 1)  # H is halved at every level but the last
        if horizon % factor:
            raise ValueError(
                f"horizon {horizon} must be divisible by {factor} for dim_mults {dim_mults}"
            )
        if kernel_size % 2 == 0:
            raise ValueError("kernel_size must be odd (length-preserving convolutions)")
        widths = [dim * m for m in dim_mults]
        if any(w % GROUPS for w in widths):
            raise ValueError(
                f"dim * dim_mults must be multiples of {GROUPS} (GroupNorm), got {widths}"
            )
        if not 0.0 <= condition_dropout < 1.0:
            raise ValueError("condition_dropout must be in [0, 1)")

        self.horizon = horizon
        self.transition_dim = transition_dim
        self.returns_condition = bool(returns_condition)
        self.condition_dropout = float(condition_dropout)
        self.condition_dim = int(condition_dim)
        self.trajectory_time = bool(trajectory_time)

        self.time_mlp = nn.Sequential(
            SinusoidalPosEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
        )
        embed_dim = dim
        if self.returns_condition:
            self.returns_mlp = nn.Sequential(
                nn.Linear(self.condition_dim, dim),
                nn.Mish(),
                nn.Linear(dim, dim * 4),
                nn.Mish(),
                nn.Linear(dim * 4, dim),
            )
            embed_dim += dim
        if (
            self.trajectory_time
        ):  # t-DGR: the window's start step within its episode, embedded like the diffusion step
            self.trajectory_time_mlp = nn.Sequential(
                SinusoidalPosEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
            )
            embed_dim += dim

        dims = [transition_dim, *widths]
        in_out = list(zip(dims[:-1], dims[1:]))
        self.downs = nn.ModuleList()
        for index, (width_in, width_out) in enumerate(in_out):
            last = index == levels - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(width_in, width_out, embed_dim, kernel_size),
                        ResidualTemporalBlock(width_out, width_out, embed_dim, kernel_size),
                        nn.Identity() if last else Downsample1d(width_out),
                    ]
                )
            )
        mid = dims[-1]
        self.mid_block1 = ResidualTemporalBlock(mid, mid, embed_dim, kernel_size)
        self.mid_block2 = ResidualTemporalBlock(mid, mid, embed_dim, kernel_size)
        # (as in Janner's / Ajay's U-Net: levels - 1 up stages, each upsampling, so the
        # skip of the first level is not used and the output is back at length H)
        self.ups = nn.ModuleList()
        for width_in, width_out in reversed(in_out[1:]):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(width_out * 2, width_in, embed_dim, kernel_size),
                        ResidualTemporalBlock(width_in, width_in, embed_dim, kernel_size),
                        Upsample1d(width_in),
                    ]
                )
            )
        self.final_conv = nn.Sequential(
            Conv1dBlock(dim, dim, kernel_size), Conv1d(dim, transition_dim, 1)
        )

    def _residual_blocks(self) -> list[ResidualTemporalBlock]:
        """The residual blocks in the order ``forward`` calls them."""
        return (
            [block for level in self.downs for block in level[:2]]
            + [self.mid_block1, self.mid_block2]
            + [block for level in self.ups for block in level[:2]]
        )

    def _projections(self, embedding: torch.Tensor) -> list[torch.Tensor | None]:
        """Each block's ``time_mlp(embedding)``: Mish once, one product with the blocks'
        Linear weights stacked, split back per block (or None each: the blocks compute theirs)."""
        blocks = self._residual_blocks()
        if not self.batch_embeddings:
            return [None] * len(blocks)
        linears = [block.time_mlp[1] for block in blocks]
        weight = torch.cat([linear.weight for linear in linears])
        bias = torch.cat([linear.bias for linear in linears])
        projected = F.linear(F.mish(embedding), weight, bias)
        return list(projected.split([linear.out_features for linear in linears], dim=1))

    def forward(
        self,
        x: torch.Tensor,
        time: torch.Tensor,
        returns: torch.Tensor | None = None,
        use_dropout: bool = True,
        force_dropout: bool = False,
        condition_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """x: (B, H, D); time: (B,) diffusion steps; returns: (B, condition_dim) the condition
        (the normalized return for the planner, a task one-hot for a generator), followed by
        one column with the trajectory time when ``trajectory_time``.

        The condition embedding is multiplied by ``condition_mask`` (B, 1) when given (1 keeps,
        0 drops; this overrides the two flags), else zeroed for every row with
        ``force_dropout``, else dropped per row with probability ``condition_dropout`` when
        ``use_dropout`` (the Bernoulli draw uses ``generator``). The trajectory time is never
        dropped.
        """
        embedding = self.time_mlp(time)
        parts = [embedding]
        if self.returns_condition or self.trajectory_time:
            if returns is None:
                raise ValueError("this U-Net is conditioned: pass its condition (B, condition_dim)")
            condition = returns.reshape(x.shape[0], -1).to(embedding.dtype)
        if self.returns_condition:
            parts.append(
                drop_condition(
                    self.returns_mlp(condition[:, : self.condition_dim]),
                    self.condition_dropout,
                    use_dropout,
                    force_dropout,
                    condition_mask,
                    generator,
                )
            )
        if self.trajectory_time:
            parts.append(self.trajectory_time_mlp(condition[:, -1]))
        embedding = torch.cat(parts, dim=-1)

        projections = iter(self._projections(embedding))
        h = x.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.downs:
            h = block1(h, embedding, next(projections))
            h = block2(h, embedding, next(projections))
            skips.append(h)
            h = downsample(h)
        h = self.mid_block1(h, embedding, next(projections))
        h = self.mid_block2(h, embedding, next(projections))
        for block1, block2, upsample in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = block1(h, embedding, next(projections))
            h = upsample(block2(h, embedding, next(projections)))
        return self.final_conv(h).transpose(1, 2)
