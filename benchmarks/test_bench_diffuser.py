"""Cost of the diffuser learner (run: pytest benchmarks/test_bench_diffuser.py --benchmark-only).

Two sizes: ``quick`` (dim 32, K = 100, DDIM stride 10) and ``paper`` (VQ-CD / Decision
Diffuser: dim 128, K = 200, stride 20); both horizon 8, so acting is 10 DDIM steps of one
batched U-Net call each (2N rows: conditional and unconditional halves). Measured: one
training update (batch 32, obs_dim 17, act_dim 6: loss, backward, Adam, EMA bookkeeping)
and one batched action generation for N = 1 and 10 environments. ``extra_info`` records
U-Net parameters and updates or env steps per second.
"""

from __future__ import annotations

import pytest
import torch
from calls import DIFFUSER_SIZES as CONFIGS
from calls import OBS, diffuser_batch, diffuser_learner, diffuser_update

from corl_bench.methods.learners.diffuser import DiffuserLearner
from corl_bench.methods.optim import adam

torch.set_num_threads(1)


@pytest.mark.parametrize("size", ["quick", "paper"])
def test_train_update(benchmark, size):
    learner = diffuser_learner(size)
    update = diffuser_update(learner, diffuser_batch(CONFIGS[size]["horizon"]))
    update()  # allocations and Adam state outside the timing
    benchmark.pedantic(update, rounds=3 if size == "paper" else 5, iterations=1)
    benchmark.extra_info["unet_parameters"] = sum(p.numel() for p in learner.unet.parameters())
    benchmark.extra_info["updates_per_second"] = 1.0 / benchmark.stats.stats.mean


@pytest.mark.parametrize("num_envs", [1, 10])
@pytest.mark.parametrize("size", ["quick", "paper"])
def test_act(benchmark, size, num_envs):
    learner = diffuser_learner(size).eval()
    observations = torch.rand(num_envs, OBS) * 2 - 1
    generator = torch.Generator().manual_seed(0)
    learner.predict(observations, generator=generator)
    benchmark.pedantic(
        lambda: learner.predict(observations, generator=generator), rounds=5, iterations=1
    )
    benchmark.extra_info["ddim_steps"] = len(
        range(0, CONFIGS[size]["n_diffusion_steps"], CONFIGS[size]["ddim_stride"])
    )
    benchmark.extra_info["env_steps_per_second"] = num_envs / benchmark.stats.stats.mean


def masked_update(learner, variant: str):
    """The update's hooks ``(after_backward, after_step)`` for ``variant``: ``unmasked``
    (none), ``masked`` (SWA as vqcd runs it, ``SelectiveWeightsActivation``: the conv
    weights hold W * M, the gradient masked once after the backward; the harness's Adam has
    no weight decay, so nothing is re-zeroed after the step, ``masks.restore_needed``) or
    ``parametrized`` (SWA's earlier mechanics without their restores: a ``W * M``
    parametrization of every masked conv in both networks, the multiply in every forward
    and its mirror in the backward; their EMA lerp also read per-position weights, so this
    variant is a lower bound of their cost)."""
    from torch.nn.utils import parametrize

    from corl_bench.methods.masking import MaskParametrization
    from corl_bench.methods.strategies.masks import TaskMasks, masked_convs

    if variant == "unmasked":
        return None, None
    masks = TaskMasks([learner.unet, learner.ema_unet], num_tasks=3, seed=0)
    masks.assign(0)
    masks.activate(0)
    if variant == "masked":
        return masks.mask_gradients, None
    for n, network in enumerate((learner.unet, learner.ema_unet)):
        for conv, weight, keep in zip(masked_convs(network), masks.assembled(n), masks.mask(0, n)):
            with torch.no_grad():
                conv.weight.copy_(weight)
            parametrize.register_parametrization(conv, "weight", MaskParametrization(keep.shape))
            conv.parametrizations.weight[0].mask.copy_(keep)
    return None, None


@pytest.mark.parametrize("variant", ["unmasked", "masked", "parametrized"])
def test_masked_update_overhead(benchmark, variant):
    """SWA's cost: the same quick-size update with and without the task masks, and with the
    parametrized ``W * M`` multiply SWA used before (``masked_update``). The ratio of the
    means to ``unmasked`` is the masking overhead (``benchmarks/scripts/speed_ab.py masks``
    times the three interleaved)."""
    learner = diffuser_learner("quick")
    after_backward, after = masked_update(learner, variant)
    update = diffuser_update(
        learner, diffuser_batch(CONFIGS["quick"]["horizon"]), after, after_backward=after_backward
    )
    update()
    benchmark.pedantic(update, rounds=5, iterations=1)
    benchmark.extra_info["variant"] = variant


@pytest.mark.parametrize("implementation", ["default", "fused"])
@pytest.mark.parametrize("size", ["quick", "paper"])
def test_adam_step(benchmark, size, implementation):
    """One Adam step over the U-Net's parameters: the per-parameter loop against the fused
    kernel that ``corl_bench.methods.optim.adam`` picks (the ratio is the saving per update)."""
    learner = diffuser_learner(size)
    params = [p for p in learner.parameters() if p.requires_grad]
    for p in params:
        p.grad = torch.randn_like(p)
    if implementation == "fused":
        optimizer = adam(params, lr=2e-4)
        assert optimizer.defaults.get("fused")
    else:
        optimizer = torch.optim.Adam(params, lr=2e-4)
    benchmark.extra_info["parameters"] = sum(p.numel() for p in params)
    benchmark(optimizer.step)


def _quick_call(learner: DiffuserLearner, part: str):
    """The timed call of the quick A/B pairs: one update (batch 32) or one action
    generation for 5 envs (10 DDIM steps)."""
    if part == "update":
        return diffuser_update(learner, diffuser_batch(CONFIGS["quick"]["horizon"]))
    learner.eval()
    observations = torch.rand(5, OBS) * 2 - 1
    generator = torch.Generator().manual_seed(0)
    return lambda: learner.predict(observations, generator=generator)


@pytest.mark.parametrize("compile_mode", ["off", "default"])
@pytest.mark.parametrize("part", ["update", "act"])
def test_compiled_quick(benchmark, part, compile_mode):
    """The fast path's ``run.compile`` on the quick-size learner (one CPU thread): one update
    (batch 32) or one action generation for 5 envs (10 DDIM steps), eager against
    ``torch.compile``d networks. The first call (the compilation, minutes on this CPU) is
    outside the timing and recorded as ``first_call_s``; the ratio of the two means is the
    speed-up."""
    import time

    from corl_bench.methods.accel import FastPath

    learner = diffuser_learner("quick")
    FastPath("cpu", "fp32", compile_mode).compile(learner)
    call = _quick_call(learner, part)
    started = time.perf_counter()
    call()
    benchmark.extra_info["first_call_s"] = time.perf_counter() - started
    benchmark.pedantic(call, rounds=5, iterations=2)
    benchmark.extra_info["compile"] = compile_mode


@pytest.mark.parametrize("conv", ["onednn", "im2col"])
@pytest.mark.parametrize("part", ["update", "act"])
def test_conv_implementation(benchmark, monkeypatch, part, conv):
    """The U-Net's CPU convolution: the harness's im2col + one matrix product
    (``diffusion.temporal.Conv1d``) against PyTorch's own ``nn.Conv1d.forward`` (oneDNN), same
    weights, on the quick-size learner: one update (batch 32) or one action generation for 5
    envs. The ratio of the two means is what the im2col path saves."""
    from torch import nn

    from corl_bench.methods.diffusion import temporal

    if conv == "onednn":
        monkeypatch.setattr(temporal.Conv1d, "forward", nn.Conv1d.forward)
    learner = diffuser_learner("quick")
    call = _quick_call(learner, part)
    call()
    benchmark.pedantic(call, rounds=5, iterations=1)
    benchmark.extra_info["conv"] = conv
