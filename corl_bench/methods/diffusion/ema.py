"""The exponential moving average of a network (the planner's U-Net and the generative-replay
generators share it)."""

from __future__ import annotations

import weakref

import torch
from torch import nn

# ema module -> (weakref to its online module, the two structures' fingerprint, the pairs):
# walking named_parameters of a parametrized U-Net costs more than the EMA update itself
_PAIRS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _fingerprint(module: nn.Module) -> tuple:
    """The module tree's classes: changes when a parametrization is registered or removed."""
    return tuple(type(m) for m in module.modules())


def ema_pairs(online: nn.Module, ema: nn.Module):
    """Matching (ema, online) parameter and buffer lists of two copies of one network
    (cached per pair while neither network's structure changes)."""
    fingerprint = (_fingerprint(online), _fingerprint(ema))
    cached = _PAIRS.get(ema)
    if cached is not None and cached[0]() is online and cached[1] == fingerprint:
        return cached[2]
    pairs = _ema_pairs(online, ema)
    _PAIRS[ema] = (weakref.ref(online), fingerprint, pairs)
    return pairs


def _ema_pairs(online: nn.Module, ema: nn.Module):
    online_parameters, ema_parameters = (
        dict(online.named_parameters()),
        dict(ema.named_parameters()),
    )
    online_buffers, ema_buffers = dict(online.named_buffers()), dict(ema.named_buffers())
    if (
        online_parameters.keys() != ema_parameters.keys()
        or online_buffers.keys() != ema_buffers.keys()
    ):
        raise RuntimeError(
            "the online and EMA networks no longer have the same structure "
            "(parametrize both or neither)"
        )
    names, buffer_names = list(online_parameters), list(online_buffers)
    return (
        [ema_parameters[n] for n in names],
        [online_parameters[n] for n in names],
        [ema_buffers[n] for n in buffer_names],
        [online_buffers[n] for n in buffer_names],
    )


@torch.no_grad()
def copy_to_ema(online: nn.Module, ema: nn.Module) -> None:
    ema_parameters, online_parameters, ema_buffers, online_buffers = ema_pairs(online, ema)
    torch._foreach_copy_(ema_parameters + ema_buffers, online_parameters + online_buffers)


@torch.no_grad()
def ema_step(
    online: nn.Module,
    ema: nn.Module,
    num_updates: int,
    start: int,
    every: int,
    decay: float,
) -> str | None:
    """After update ``num_updates`` (counted from 1): EMA = online before ``start`` updates,
    then EMA <- decay EMA + (1 - decay) online every ``every`` updates (buffers copied).

    Returns what changed the EMA: ``"copy"``, ``"lerp"``, or None (this update left it as it
    was)."""
    if num_updates < start:
        copy_to_ema(online, ema)
        return "copy"
    if num_updates % every:
        return None
    ema_parameters, online_parameters, ema_buffers, online_buffers = ema_pairs(online, ema)
    torch._foreach_lerp_(ema_parameters, online_parameters, 1.0 - decay)
    if ema_buffers:
        torch._foreach_copy_(ema_buffers, online_buffers)
    return "lerp"
