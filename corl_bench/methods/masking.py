"""The weight mask PackNet (``packnet``) computes with (SWA's ``masks`` keep W * M as the
weight itself instead, ``strategies/masks.py``).

Registered with ``torch.nn.utils.parametrize`` on a layer's ``weight``: the layer then
computes with ``weight * mask`` while the optimizer updates the original weight; PackNet
writes the mask of the task it trains or acts for.
"""

from __future__ import annotations

import torch
from torch import nn


class MaskParametrization(nn.Module):
    """weight -> weight * mask, the mask being the active task's positions (on the weight's
    device). The gradient reaching the weight is masked too: zero outside the mask."""

    def __init__(self, shape: torch.Size, device: torch.device | str | None = None):
        super().__init__()
        self.register_buffer("mask", torch.ones(shape, device=device))

    def forward(self, weight: torch.Tensor) -> torch.Tensor:
        return weight * self.mask
