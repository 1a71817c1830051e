"""Uniform action tokenizer of L2M (ml-jku/L2M, ``tokenizers_custom/minmax_tokenizer.py``).

Each action dimension in ``[low, high]`` becomes one of ``bins`` tokens:
``token = clamp(floor((a - low) / width), 0, bins - 1)`` with ``width = (high - low) / bins``.
L2M decodes a token to its bin's lower edge (``token * width + low``); ``decode="center"``
gives the bin centre instead. Dimensions that do not exist (padding, masked steps) get the
extra pad token ``bins``, so the vocabulary has ``bins + 1`` entries; the pad token decodes
to 0.
"""

from __future__ import annotations

import torch

DECODINGS = ("lower", "center")


class ActionTokenizer:
    def __init__(self, bins: int = 64, low: float = -1.0, high: float = 1.0, decode: str = "lower"):
        if int(bins) < 1:
            raise ValueError(f"the action tokenizer needs at least one bin, not {bins}")
        if not float(high) > float(low):
            raise ValueError(f"the action range needs high > low, not [{low}, {high}]")
        if decode not in DECODINGS:
            raise ValueError(f"decode must be one of {DECODINGS}, not {decode!r}")
        self.bins = int(bins)
        self.low, self.high = float(low), float(high)
        self.width = (self.high - self.low) / self.bins
        self.decoding = decode

    @property
    def pad_token(self) -> int:
        return self.bins

    @property
    def vocab_size(self) -> int:
        return self.bins + 1

    def encode(self, actions, mask=None) -> torch.Tensor:
        """Tokens (int64, same shape as ``actions``); the pad token where ``mask`` is 0.

        Computed in float64 with a 1e-9-bin tolerance so that a decoded value (lower edge
        or centre) always encodes back to its own token, whatever the range."""
        actions = torch.as_tensor(actions)
        scaled = (actions.to(torch.float64) - self.low) / self.width
        tokens = torch.floor(scaled + 1e-9).clamp_(0, self.bins - 1).to(torch.long)
        if mask is not None:
            mask = torch.as_tensor(mask, device=tokens.device)
            tokens = torch.where(mask > 0, tokens, torch.full_like(tokens, self.pad_token))
        return tokens

    def decode(self, tokens) -> torch.Tensor:
        """Float32 actions; the pad token (and anything out of range) decodes to 0."""
        tokens = torch.as_tensor(tokens)
        valid = (tokens >= 0) & (tokens < self.bins)
        values = tokens.clamp(0, self.bins - 1).to(torch.float32) * self.width + self.low
        if self.decoding == "center":
            values = values + 0.5 * self.width
        return torch.where(valid, values, torch.zeros_like(values))

    def centres(self) -> torch.Tensor:
        """(bins,) float32: the centre of each bin (what a token stands for on average)."""
        return (
            torch.arange(self.bins, dtype=torch.float32) * self.width + self.low + 0.5 * self.width
        )

    def __repr__(self) -> str:
        return (
            f"ActionTokenizer(bins={self.bins}, low={self.low}, high={self.high}, "
            f"decode={self.decoding!r})"
        )
