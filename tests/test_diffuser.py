"""The diffuser learner (VQ-CD / Decision Diffuser) at tiny sizes."""

from __future__ import annotations

import pytest
import torch

from corl_bench.methods.diffusion.gaussian import GaussianDiffusion
from corl_bench.methods.diffusion.temporal import TemporalUnet
from corl_bench.methods.learners.diffuser import DiffuserLearner

torch.set_num_threads(1)

OBS, ACT, H, K = 5, 3, 8, 20
TINY = {
    "dim": 8,
    "horizon": H,
    "n_diffusion_steps": K,
    "ddim_stride": 5,
    "inv_hidden": 32,
    "clip_denoised": True,
}


def _learner(**overrides) -> DiffuserLearner:
    torch.manual_seed(0)
    return DiffuserLearner(OBS, ACT, 2, {**TINY, **overrides})


def _batch(size: int = 16) -> dict[str, torch.Tensor]:
    """Straight-line windows s_k = s_0 + k v with returns rising with the speed, and
    actions a deterministic function of (s_t, s_{t+1})."""
    g = torch.Generator().manual_seed(1)
    start = torch.rand(size, 1, OBS, generator=g) * 0.8 - 0.4
    velocity = (torch.rand(size, 1, OBS, generator=g) - 0.5) * 0.1
    window = start + velocity * torch.arange(H).view(1, H, 1)
    actions = torch.tanh(10 * velocity[:, 0, :ACT])
    mask = torch.ones(size, ACT)
    mask[: size // 2, -1] = 0.0  # half the samples' task has one action dimension fewer
    return {
        "window": window,
        "returns": velocity.abs().mean(dim=(1, 2)).unsqueeze(1) * 20,
        "obs": window[:, 0],
        "next_obs": window[:, 1],
        "actions": actions,
        "action_mask": mask,
        # every consecutive pair of a straight line has the same action
        "window_actions": actions[:, None].expand(-1, H - 1, -1),
        "pair_mask": mask[:, None].expand(-1, H - 1, -1),
    }


def _perturb(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.1 * torch.randn_like(p))


def test_unet_shape_and_gradients_reach_every_parameter():
    torch.manual_seed(0)
    unet = TemporalUnet(H, OBS, dim=8, dim_mults=(1, 4, 8))
    x = torch.randn(3, H, OBS)
    out = unet(x, torch.tensor([0, 7, 19]), torch.rand(3, 1), use_dropout=False)
    assert out.shape == x.shape
    out.square().sum().backward()
    missing = [
        n for n, p in unet.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0
    ]
    assert not missing
    with pytest.raises(ValueError):
        TemporalUnet(6, OBS, dim=8, dim_mults=(1, 4, 8))  # 6 is not divisible by 4


def test_ddim_stride_one_matches_a_step_by_step_deterministic_reverse():
    learner = _learner()
    _perturb(learner.unet)  # a non-trivial epsilon
    diffusion, unet = learner.diffusion, learner.unet
    first = torch.rand(4, OBS) * 2 - 1
    returns = torch.rand(4, 1)
    w = 1.2
    got = diffusion.ddim_sample(
        first, returns, 1, w, generator=torch.Generator().manual_seed(3), model=unet
    )

    # the reference: same initial noise, eta = 0, the update written out:
    # x0 = (x - sqrt(1 - a_t) eps) / sqrt(a_t), x <- sqrt(a_prev) x0 + sqrt(1 - a_prev) eps.
    # eps comes from one U-Net call over [cond; uncond] rows, as the sampler batches it (the
    # same rows in one matmul round the same way; K steps would amplify any difference)
    x = torch.randn(4, H, OBS, generator=torch.Generator().manual_seed(3))
    x[:, 0] = first
    ac = diffusion.alphas_cumprod
    keep = torch.cat([torch.ones(4, 1), torch.zeros(4, 1)])
    with torch.no_grad():
        for t in reversed(range(K)):
            steps = torch.full((8,), t)
            both = unet(
                torch.cat([x, x]), steps, torch.cat([returns, returns]), condition_mask=keep
            )
            cond, uncond = both[:4], both[4:]
            if t == K - 1:  # the batched halves are the separate conditional / unconditional calls
                alone = unet(x, steps[:4], returns, use_dropout=False)
                dropped = unet(x, steps[:4], returns, force_dropout=True)
                assert torch.allclose(cond, alone, atol=1e-5) and torch.allclose(
                    uncond, dropped, atol=1e-5
                )
            eps = uncond + w * (cond - uncond)
            x0 = (
                diffusion.sqrt_recip_alphas_cumprod[t] * x
                - diffusion.sqrt_recipm1_alphas_cumprod[t] * eps
            )
            x0 = x0.clamp(-1, 1)
            # the epsilon that goes with the clipped x0 (the clipped x0's posterior step)
            eps = (
                diffusion.sqrt_recip_alphas_cumprod[t] * x - x0
            ) / diffusion.sqrt_recipm1_alphas_cumprod[t]
            a_prev = ac[t - 1] if t > 0 else torch.tensor(1.0)
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
            x[:, 0] = first
    assert torch.allclose(got, x, atol=1e-5, rtol=0)


def test_samplers_keep_the_inpainted_first_state():
    learner = _learner()
    _perturb(learner.unet)
    first = torch.rand(3, OBS) * 2 - 1
    returns = torch.full((3, 1), 0.9)
    diffusion: GaussianDiffusion = learner.diffusion
    g = torch.Generator().manual_seed(0)
    ddim = diffusion.ddim_sample(first, returns, 1, 1.2, generator=g)
    ancestral = diffusion.p_sample_loop(first, returns, 1.2, generator=g)
    for x in (ddim, ancestral):
        assert x.shape == (3, H, OBS)
        assert torch.equal(x[:, 0], first)
        assert torch.isfinite(x).all() and x[:, 1:].abs().max() <= 1.0 + 1e-6
    assert not torch.allclose(ddim, ancestral)


def test_clip_bound_and_stochastic_ddim():
    # clip_denoised: a bound c clips x0 to [-c, c] (True = 1, False = none); with x0 clipped and
    # eta = 0 the sample stays inside [-c, c] (a convex combination of x0 and the guided eps
    # would not be, so check x0 directly through _x0 on a large input)
    x, eps = torch.full((1, H, OBS), 50.0), torch.zeros(1, H, OBS)
    for clip, bound in ((False, None), (True, 1.0), (2.5, 2.5)):
        diffusion = GaussianDiffusion(H, OBS, K, clip_denoised=clip)
        x0 = diffusion._x0(x, K - 1, eps)
        assert (
            (x0.abs().max() > 100)
            if bound is None
            else torch.allclose(x0.abs().max(), torch.tensor(bound))
        )
    with pytest.raises(ValueError):
        GaussianDiffusion(H, OBS, K, clip_denoised=-1.0)
    # eta > 0 (CoD's DDIMSampler uses eta = 1) draws fresh noise at every step: reproducible
    # given the generator, different from eta = 0, first state kept
    learner = _learner()
    _perturb(learner.unet)
    first, returns = torch.rand(3, OBS) * 2 - 1, torch.full((3, 1), 0.9)
    sample = lambda eta, seed: learner.diffusion.ddim_sample(  # noqa: E731
        first, returns, 5, 1.2, generator=torch.Generator().manual_seed(seed), eta=eta
    )
    assert torch.equal(sample(1.0, 0), sample(1.0, 0))
    assert not torch.allclose(sample(1.0, 0), sample(0.0, 0))
    assert not torch.allclose(sample(1.0, 0), sample(1.0, 1))
    assert torch.equal(sample(1.0, 0)[:, 0], first)
    planned = _learner(ddim_eta=1.0).plan(first, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(planned).all() and torch.equal(planned[:, 0], first)


def test_clip_to_data_tracks_each_tasks_range_and_bounds_the_plan():
    # clip_denoised "data": each task's row is the per-dimension min / max of the windows it
    # trained on; a later task's windows do not move an earlier task's row; the plan's x0 (the
    # last DDIM step returns x0) lies inside the task's range; no task known -> the union
    learner = _learner(clip_denoised="data", ddim_eta=1.0)
    assert learner.sampling_bounds(None, 3) is None  # nothing trained: no clipping
    first_batch, second_batch = _batch(), _batch()
    second_batch["window"] = second_batch["window"] * 3 + 1  # task 1 lives elsewhere
    first_batch["task"] = torch.zeros(16, dtype=torch.long)
    second_batch["task"] = torch.ones(16, dtype=torch.long)
    learner.loss(first_batch)
    row0 = (learner.data_low[0].clone(), learner.data_high[0].clone())
    assert torch.equal(row0[0], first_batch["window"].amin(dim=(0, 1)))
    assert torch.equal(row0[1], first_batch["window"].amax(dim=(0, 1)))
    learner.loss(second_batch)
    assert torch.equal(learner.data_low[0], row0[0]) and torch.equal(learner.data_high[0], row0[1])
    assert torch.equal(learner.data_high[1], second_batch["window"].amax(dim=(0, 1)))
    _perturb(learner.unet)
    first = first_batch["window"][:3, 0]
    for task, (low, high) in (
        (torch.zeros(3, dtype=torch.long), row0),
        (None, (learner.data_low.amin(0), learner.data_high.amax(0))),
    ):
        planned = learner.plan(first, generator=torch.Generator().manual_seed(0), task=task)[:, 1:]
        assert (planned >= low - 1e-6).all() and (planned <= high + 1e-6).all()
    unclipped = _learner(clip_denoised=False, ddim_eta=1.0)
    unclipped.unet.load_state_dict(learner.unet.state_dict())
    unclipped.ema_unet.load_state_dict(learner.ema_unet.state_dict())
    loose = unclipped.plan(first, generator=torch.Generator().manual_seed(0))[:, 1:]
    assert ((loose < row0[0]) | (loose > row0[1])).any()  # the bound did something
    # the ranges travel with the state dict
    restored = _learner(clip_denoised="data")
    restored.load_state_dict(learner.state_dict())
    assert torch.equal(restored.data_low, learner.data_low) and torch.equal(
        restored.data_high, learner.data_high
    )


def test_loss_decreases_on_a_fixed_batch():
    # two U-Net levels to keep the 100 updates quick on a busy CPU (the default three
    # levels are covered above)
    learner = _learner(dim_mults=[1, 4])
    batch = _batch()
    trainable = [p for p in learner.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(trainable, lr=1e-3, foreach=True)

    def evaluate() -> dict[str, float]:
        """Both parts, averaged over the same 5 draws of (t, noise, dropout) each time."""
        parts = {"diffusion": 0.0, "inverse_dynamics": 0.0}
        with torch.no_grad():
            for seed in range(5):
                learner.loss(batch, generator=torch.Generator().manual_seed(seed))
                for key in parts:
                    parts[key] += learner.last_losses[key] / 5
        return parts

    before = evaluate()
    for _ in range(100):
        loss = learner.loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        learner.after_step()
    after = evaluate()
    assert set(learner.last_losses) == {"diffusion", "inverse_dynamics"}
    assert all(isinstance(v, float) for v in learner.last_losses.values())
    assert after["diffusion"] < 0.9 * before["diffusion"], (before, after)
    assert after["inverse_dynamics"] < 0.7 * before["inverse_dynamics"], (before, after)
    assert learner.ema_unet.state_dict().keys() == learner.unet.state_dict().keys()
    assert all(not p.requires_grad for p in learner.ema_unet.parameters())


def test_predict_shape_range_and_reproducibility():
    learner = _learner()
    _perturb(learner.ema_unet)
    _perturb(learner.inverse_dynamics)
    obs = torch.rand(6, OBS) * 2 - 1
    a = learner.predict(obs, None, generator=torch.Generator().manual_seed(11))
    b = learner.predict(obs, None, generator=torch.Generator().manual_seed(11))
    c = learner.predict(obs, None, generator=torch.Generator().manual_seed(12))
    assert a.shape == (6, ACT) and a.abs().max() <= 1.0
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not learner.needs_task_id
    assert DiffuserLearner.scale_width(TINY, 30)["dim"] == 32


def test_guidance_scale_one_is_the_conditional_epsilon():
    learner = _learner()
    _perturb(learner.unet)
    x = torch.randn(4, H, OBS)
    t = torch.full((4,), 9)
    returns = torch.rand(4, 1)
    with torch.no_grad():
        cond = learner.unet(x, t, returns, use_dropout=False)
        uncond = learner.unet(x, t, returns, force_dropout=True)
        guided_1 = learner.diffusion.guided_epsilon(x, t, returns, 1.0)
        guided_0 = learner.diffusion.guided_epsilon(x, t, returns, 0.0)
    assert torch.allclose(guided_1, cond, atol=1e-5)
    assert torch.allclose(guided_0, uncond, atol=1e-5)
    assert not torch.allclose(cond, uncond, atol=1e-4)


def test_ema_follows_online_before_start_then_lags():
    learner = _learner(ema_start=3, ema_every=1, ema_decay=0.5)
    online, ema = learner.unet, learner.ema_unet
    for _ in range(2):  # updates 1 and 2: before ema_start
        _perturb(online)
        learner.after_step()
        assert all(torch.equal(p, q) for p, q in zip(online.parameters(), ema.parameters()))
    previous = [p.detach().clone() for p in ema.parameters()]
    _perturb(online)
    learner.after_step()  # update 3: the first EMA update
    assert learner.num_updates == 3
    assert not all(torch.equal(p, q) for p, q in zip(online.parameters(), ema.parameters()))
    for e, o, before in zip(ema.parameters(), online.parameters(), previous):
        assert torch.allclose(e, 0.5 * before + 0.5 * o, atol=1e-6)


def test_ema_inverse_dynamics_follows_the_unets_schedule_and_acts():
    """``ema_inverse_dynamics``: an EMA copy of the inverse dynamics on the U-Net's schedule
    (a copy before ema_start, then the lerp), which is what acts and labels; it stays still
    while the online one is frozen. Off (the default) there is no copy and the online acts."""
    assert _learner().ema_inverse_dynamics is None
    learner = _learner(ema_start=2, ema_every=1, ema_decay=0.5, ema_inverse_dynamics=True)
    online, ema = learner.inverse_dynamics, learner.ema_inverse_dynamics
    assert learner.acting_inverse_dynamics is ema
    _perturb(online)
    learner.after_step()  # update 1: before ema_start, a copy
    assert all(torch.equal(p, q) for p, q in zip(online.parameters(), ema.parameters()))
    previous = [p.detach().clone() for p in ema.parameters()]
    _perturb(online)
    learner.after_step()  # update 2: the lerp
    for e, o, before in zip(ema.parameters(), online.parameters(), previous):
        assert torch.allclose(e, 0.5 * before + 0.5 * o, atol=1e-6)
    learner.eval()
    observations = torch.rand(4, OBS)
    acted = learner.predict(observations, generator=torch.Generator().manual_seed(0))
    labels = learner.label_actions(observations, observations)
    _perturb(online)  # the online copy no longer matters for acting or labelling
    again = learner.predict(observations, generator=torch.Generator().manual_seed(0))
    assert torch.equal(acted, again)
    assert torch.equal(labels, learner.label_actions(observations, observations))
    online.requires_grad_(False)  # frozen: the EMA copy stays as it is
    kept = [p.detach().clone() for p in ema.parameters()]
    learner.after_step()
    assert all(torch.equal(p, q) for p, q in zip(kept, ema.parameters()))


class _Mask(torch.nn.Module):
    def __init__(self, shape):
        super().__init__()
        self.register_buffer("mask", (torch.rand(shape) > 0.5).float())

    def forward(self, weight):
        return weight * self.mask


def test_parametrized_convs_mask_the_forward_and_keep_the_ema_working():
    from torch.nn.utils import parametrize

    learner = _learner(ema_start=1, ema_every=1)
    torch.manual_seed(5)
    for net in (learner.unet, learner.ema_unet):
        for module in net.modules():
            if isinstance(module, torch.nn.Conv1d | torch.nn.ConvTranspose1d):
                parametrize.register_parametrization(module, "weight", _Mask(module.weight.shape))
    x, t, r = torch.randn(2, H, OBS), torch.tensor([3, 4]), torch.rand(2, 1)
    out = learner.unet(x, t, r, use_dropout=False)
    conv = learner.unet.final_conv[1]
    with torch.no_grad():  # a masked-out kernel position must not matter
        original = conv.parametrizations.weight.original
        off = (conv.parametrizations.weight[0].mask == 0).nonzero()[0].tolist()
        original[tuple(off)] += 100.0
    assert torch.equal(out, learner.unet(x, t, r, use_dropout=False))
    learner.after_step()  # an EMA update over the parametrized tensors
    assert learner.predict(x[:, 0]).shape == (2, ACT)


def test_a_frozen_tasks_range_is_not_widened_by_its_replayed_rows():
    # after end_phase (the end of task 0's phase) replayed task-0 rows that lie outside
    # task 0's range leave its row alone, while task 1's row still tracks; the flag travels
    # with the state dict
    learner = _learner(clip_denoised="data")
    first_batch = _batch()
    first_batch["task"] = torch.zeros(16, dtype=torch.long)
    learner.loss(first_batch)
    learner.end_phase()
    row0 = (learner.data_low[0].clone(), learner.data_high[0].clone())
    mixed = _batch()
    mixed["window"] = mixed["window"] * 5 + 2  # far outside task 0's range
    mixed["task"] = torch.tensor([0] * 8 + [1] * 8)
    learner.loss(mixed)
    assert torch.equal(learner.data_low[0], row0[0]) and torch.equal(learner.data_high[0], row0[1])
    assert torch.equal(learner.data_high[1], mixed["window"][8:].amax(dim=(0, 1)))
    assert learner.data_frozen.tolist() == [True, False]
    learner.end_phase()
    restored = _learner(clip_denoised="data")
    restored.load_state_dict(learner.state_dict())
    assert restored.data_frozen.tolist() == [True, True]
    only_frozen = _batch()
    only_frozen["window"] = only_frozen["window"] * 7
    only_frozen["task"] = torch.ones(16, dtype=torch.long)
    before = restored.data_high.clone()
    restored.loss(
        only_frozen
    )  # every row frozen: nothing moves (and nothing fails on an empty set)
    assert torch.equal(restored.data_high, before)


@pytest.mark.parametrize("length", [1, 2, 4, 8])
def test_trimmed_taps_compute_the_convolution_of_the_full_kernel(length):
    """A kernel wider than a short input: the taps that only reach padding are left out
    (Conv1d.trim_taps); output and gradients equal PyTorch's full convolution."""
    from torch import nn

    from corl_bench.methods.diffusion.temporal import Conv1d

    torch.manual_seed(0)
    conv = Conv1d(16, 24, 5, padding=2)
    x = torch.randn(6, 16, length, requires_grad=True)
    out = conv(x)
    reference = nn.Conv1d.forward(conv, x)
    torch.testing.assert_close(out, reference, rtol=1e-5, atol=1e-5)
    grads = torch.autograd.grad(out.square().sum(), (x, conv.weight, conv.bias))
    expected = torch.autograd.grad(reference.square().sum(), (x, conv.weight, conv.bias))
    for got, want in zip(grads, expected):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)


def test_the_unet_with_every_speed_up_computes_what_it_computes_without_them():
    """Trimmed taps at short lengths and one batched embedding projection: the same outputs
    and gradients (to float rounding) as the plain per-block computation."""
    from corl_bench.methods.diffusion.temporal import Conv1d, TemporalUnet

    torch.manual_seed(0)
    unet = TemporalUnet(8, 17, dim=16, dim_mults=(1, 4, 8))
    x, t, returns = torch.randn(5, 8, 17), torch.randint(0, 100, (5,)), torch.rand(5, 1)
    results = []
    for fast in (False, True):
        Conv1d.trim_taps = TemporalUnet.batch_embeddings = fast
        try:
            out = unet(x, t, returns, use_dropout=False)
            grads = torch.autograd.grad(out.square().sum(), list(unet.parameters()))
        finally:
            Conv1d.trim_taps = TemporalUnet.batch_embeddings = True
        results.append((out, grads))
    torch.testing.assert_close(results[1][0], results[0][0], rtol=1e-5, atol=1e-5)
    for fast, plain in zip(results[1][1], results[0][1]):
        torch.testing.assert_close(fast, plain, rtol=1e-4, atol=1e-4)


def _sample_counting_matrices(diffusion, unet, reuse: bool, monkeypatch):
    """One DDIM and one ancestral sampling call; how many conv weight matrices they built."""
    from corl_bench.methods.diffusion.temporal import Conv1d

    built = []
    original = Conv1d._matrix
    monkeypatch.setattr(
        Conv1d, "_matrix", lambda self, taps: built.append(1) or original(self, taps)
    )
    monkeypatch.setattr(Conv1d, "reuse_weights", reuse)
    first = torch.rand(3, OBS, generator=torch.Generator().manual_seed(0)) * 2 - 1
    returns = torch.full((3, 1), 0.9)
    samples = [
        diffusion.ddim_sample(first, returns, 4, 1.2, generator=torch.Generator().manual_seed(1)),
        diffusion.p_sample_loop(first, returns, 1.2, generator=torch.Generator().manual_seed(2)),
    ]
    return samples, len(built)


def test_a_sampling_call_builds_each_conv_matrix_once_and_samples_the_same(monkeypatch):
    """Inside a sampling call (fixed_weights) each Conv1d builds its weight matrix (a strided
    copy where taps are trimmed) once, not at every U-Net call: bit-identical samples, and K/s
    + K times fewer matrices built."""
    learner = _learner()
    _perturb(learner.unet)
    convs = sum(1 for m in learner.unet.modules() if type(m).__name__ == "Conv1d")
    reused, built_once = _sample_counting_matrices(
        learner.diffusion, learner.unet, True, monkeypatch
    )
    plain, built_each = _sample_counting_matrices(
        learner.diffusion, learner.unet, False, monkeypatch
    )
    for got, want in zip(reused, plain):
        assert torch.equal(got, want)
    calls = K // 4 + K  # U-Net calls: DDIM at stride 4, the ancestral chain
    assert built_once == 2 * convs  # once per conv and sampling call
    assert built_each == calls * convs


def test_weights_changed_between_two_sampling_calls_are_read_anew(monkeypatch):
    """The matrices live for one sampling call: after a training step (here an in-place
    change), the next call samples with the new weights."""
    learner = _learner()
    _perturb(learner.unet)
    _sample_counting_matrices(learner.diffusion, learner.unet, True, monkeypatch)
    with torch.no_grad():
        for parameter in learner.unet.parameters():
            parameter.mul_(0.5)
    reused, _ = _sample_counting_matrices(learner.diffusion, learner.unet, True, monkeypatch)
    plain, _ = _sample_counting_matrices(learner.diffusion, learner.unet, False, monkeypatch)
    for got, want in zip(reused, plain):
        assert torch.equal(got, want)


class _Constant(torch.nn.Module):
    """An unconditioned 'network' whose output is the constant ``value`` everywhere (``late``
    from step ``switch`` down, when given)."""

    returns_condition = False

    def __init__(self, value: float, late: float | None = None, switch: int = 0):
        super().__init__()
        self.value, self.late, self.switch = value, late, switch

    def forward(self, x, t, returns=None, **_):
        if self.late is not None and int(t[0]) < self.switch:
            return torch.full_like(x, self.late)
        return torch.full_like(x, self.value)


def test_inverse_dynamics_trains_on_every_consecutive_pair_inside_the_episode():
    """DD / CoD: the inverse dynamics sees (s_{t+k}, s_{t+k+1}) -> a_{t+k} for all H - 1 pairs
    of a window; pairs past the episode's end (pair_mask 0) do not count."""
    learner = _learner()
    batch = dict(_batch())
    g = torch.Generator().manual_seed(5)
    batch["window_actions"] = torch.rand(16, H - 1, ACT, generator=g) * 2 - 1
    inside = torch.ones(16, H - 1)
    inside[:4, 5:] = 0.0  # four windows run past their episode's end after 5 pairs
    batch["pair_mask"] = batch["action_mask"][:, None] * inside[..., None]
    learner.loss(batch)
    window = batch["window"]
    with torch.no_grad():
        predicted = learner.inverse_dynamics(torch.cat([window[:, :-1], window[:, 1:]], dim=-1))
    squared = (predicted - batch["window_actions"]) ** 2 * batch["pair_mask"]
    assert batch["pair_mask"].sum() > 16 * ACT  # more than one pair per window is read
    assert torch.allclose(
        torch.tensor(learner.last_losses["inverse_dynamics"]),
        squared.sum() / batch["pair_mask"].sum(),
        rtol=1e-5,
    )

    def inverse_loss(actions):
        learner.loss({**batch, "window_actions": actions})
        return learner.last_losses["inverse_dynamics"]

    outside = batch["window_actions"].clone()
    outside[:4, 5:] += 10.0
    assert inverse_loss(outside) == pytest.approx(inverse_loss(batch["window_actions"]), rel=1e-6)
    last_pair = batch["window_actions"].clone()
    last_pair[4:, H - 2] += 1.0
    assert inverse_loss(last_pair) > inverse_loss(batch["window_actions"]) + 0.01


def test_a_ddim_step_from_a_clipped_x0_is_the_closed_form_posterior_step():
    """With x0 clipped, the DDIM update (eta 1, no noise) is the mean of q(x_{t'} | x_t, x0_clipped)
    for the strided step t -> t': sqrt(a_t') (1 - a_t / a_t') / (1 - a_t) x0
    + sqrt(a_t / a_t') (1 - a_t') / (1 - a_t) x_t. An epsilon of 3 drives x0 far outside
    [-1, 1], so the early steps clip; an epsilon of 0 on the last steps carries what the
    clipped steps left in x_t into the result."""
    stride = 5
    diffusion = GaussianDiffusion(H, OBS, K, clip_denoised=True, noise_scale=0.0)
    model = _Constant(3.0, late=0.0, switch=10)
    first = torch.rand(2, OBS) * 2 - 1
    got = diffusion.ddim_sample(first, None, stride, 1.0, model=model, eta=1.0)
    ac, clipped_steps = diffusion.alphas_cumprod, 0
    x = torch.zeros(2, H, OBS)
    x[:, 0] = first
    steps = list(range(0, K, stride))
    for index in reversed(range(len(steps))):
        t = steps[index]
        a, a_prev = ac[t], (ac[steps[index - 1]] if index > 0 else torch.tensor(1.0))
        x0 = (x - (1 - a).sqrt() * (3.0 if t >= 10 else 0.0)) / a.sqrt()
        clipped_steps += int(x0.abs().max() > 1)
        x0 = x0.clamp(-1, 1)
        x = (
            a_prev.sqrt() * (1 - a / a_prev) / (1 - a) * x0
            + (a / a_prev).sqrt() * (1 - a_prev) / (1 - a) * x
        )
        x[:, 0] = first
    assert clipped_steps >= 2
    assert torch.allclose(got, x, atol=1e-5, rtol=1e-4)
    # stride 1: DDIM with eta 1 is the ancestral chain, both from the clipped x0
    assert torch.allclose(
        diffusion.ddim_sample(first, None, 1, 1.0, model=model, eta=1.0),
        diffusion.p_sample_loop(first, None, 1.0, model=model),
        atol=1e-5,
        rtol=1e-4,
    )


def test_x0_prediction_regresses_the_clean_window_with_the_current_state_imposed():
    """Diffuser's locomotion config (predict_epsilon False): the loss target is x0, and the
    prediction's first state is replaced by the true one (weight 0 there), so a constant
    prediction c costs mean((c - x0)^2) over the other states whatever noise was drawn."""
    x0 = torch.rand(4, H, OBS)
    model = _Constant(0.5)
    x0_loss = GaussianDiffusion(H, OBS, K, clip_denoised=False, prediction="x0")
    eps_loss = GaussianDiffusion(H, OBS, K, clip_denoised=False)
    expected = ((0.5 - x0[:, 1:]) ** 2).sum() / x0.numel()
    for seed in (0, 1):
        assert torch.allclose(
            x0_loss.loss(x0, None, torch.Generator().manual_seed(seed), model), expected
        )
    assert not torch.allclose(
        eps_loss.loss(x0, None, torch.Generator().manual_seed(0), model),
        eps_loss.loss(x0, None, torch.Generator().manual_seed(1), model),
    )
    with pytest.raises(ValueError):
        GaussianDiffusion(H, OBS, K, prediction="v")
    # sampling from an x0 predictor keeps the inpainted state and the data range
    learner = _learner(prediction="x0")
    _perturb(learner.unet)
    first = torch.rand(3, OBS) * 2 - 1
    planned = learner.plan(first, generator=torch.Generator().manual_seed(0))
    assert torch.equal(planned[:, 0], first) and planned.abs().max() <= 1.0 + 1e-6


def test_min_snr_gamma_weights_are_hang_et_al_s_and_weight_the_loss():
    """Min-SNR-gamma (arXiv 2303.09556): epsilon loss weight min(SNR_t, gamma) / SNR_t, x0 loss
    weight min(SNR_t, gamma), SNR_t = a_t / (1 - a_t)."""
    t = torch.arange(K)
    for prediction in ("epsilon", "x0"):
        diffusion = GaussianDiffusion(H, OBS, K, min_snr_gamma=5.0, prediction=prediction)
        a = diffusion.alphas_cumprod.double()
        snr = a / (1 - a)
        expected = snr.clamp(max=5.0) / snr if prediction == "epsilon" else snr.clamp(max=5.0)
        assert torch.allclose(diffusion.snr_weights(t).double(), expected, rtol=1e-5)
    assert torch.equal(GaussianDiffusion(H, OBS, K).snr_weights(t), torch.ones(K))
    weighted = GaussianDiffusion(H, OBS, K, clip_denoised=False, min_snr_gamma=5.0)
    x0 = torch.rand(6, H, OBS)
    g = torch.Generator().manual_seed(2)
    steps = torch.randint(0, K, (6,), generator=g)  # the loss draws t, then the noise
    noise = torch.randn(x0.shape, generator=g)
    expected = (
        (0.25 - noise) ** 2 * weighted.loss_weights * weighted.snr_weights(steps).view(-1, 1, 1)
    ).mean()
    got = weighted.loss(x0, None, torch.Generator().manual_seed(2), _Constant(0.25))
    assert torch.allclose(got, expected)
    with pytest.raises(ValueError):
        GaussianDiffusion(H, OBS, K, min_snr_gamma=0.0)


def test_noise_scale_scales_the_initial_and_every_steps_noise():
    """DD samples x_T and each step's noise at 0.5 N(0, I), CoD at N(0, I)."""
    first = torch.rand(2, OBS)
    unit, half = GaussianDiffusion(H, OBS, K), GaussianDiffusion(H, OBS, K, noise_scale=0.5)
    x_unit = unit._start(first, torch.Generator().manual_seed(0), None)
    x_half = half._start(first, torch.Generator().manual_seed(0), None)
    assert torch.allclose(x_half[:, 1:], 0.5 * x_unit[:, 1:]) and torch.equal(x_half[:, 0], first)
    model = _Constant(0.0)
    quiet = GaussianDiffusion(H, OBS, K, clip_denoised=False, noise_scale=0.0)
    zero_noise = quiet.ddim_sample(
        first, None, 5, 1.0, model=model, eta=1.0, generator=torch.Generator().manual_seed(0)
    )
    assert torch.equal(
        zero_noise[:, 1:], torch.zeros_like(zero_noise[:, 1:])
    )  # eps 0 from x 0: nothing moves
    assert _learner(noise_scale=0.5).diffusion.noise_scale == 0.5


class _Recorder(torch.nn.Module):
    """Records the inputs it is called with; outputs ``scale`` x its input plus ``spike`` on
    the dims ``spiked`` (a network that leaks anything on the padded dims shows it)."""

    returns_condition = False

    def __init__(self, spiked: torch.Tensor, spike: float = 0.0):
        super().__init__()
        self.spiked, self.spike, self.inputs = spiked, spike, []
        self.scale = torch.nn.Parameter(torch.tensor(0.5))

    def forward(self, x, t, returns=None, **_):
        self.inputs.append(x.detach().clone())
        return self.scale * x + self.spike * self.spiked.to(x.dtype)


@pytest.mark.parametrize("prediction", ["epsilon", "x0"])
def test_padded_dims_are_neither_noised_nor_in_the_loss_nor_sampled(prediction):
    """A zero-padded state's padded dims (mask 0): the network's input there is 0 in training
    and at every sampling step, what it outputs there does not change the loss, and every
    sampler (DDIM eta 0 / 1, with or without a clip, the ancestral chain) returns 0 there."""
    mask = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0]).view(1, 1, OBS)
    padded = mask[0, 0] == 0
    x0 = torch.randn(6, H, OBS) * mask
    spiked = torch.zeros(OBS)
    spiked[padded] = 1.0
    losses = []
    for spike in (0.0, 100.0):
        net = _Recorder(spiked, spike)
        diffusion = GaussianDiffusion(
            H, OBS, n_timesteps=K, clip_denoised=False, model=net, prediction=prediction
        )
        losses.append(
            diffusion.loss(x0, None, generator=torch.Generator().manual_seed(3), mask=mask)
        )
        assert all(float(x[..., padded].abs().max()) == 0.0 for x in net.inputs)
    torch.testing.assert_close(losses[0], losses[1])
    # without the mask the same spike is in the loss: the test can tell the two apart
    net = _Recorder(spiked, 100.0)
    plain = GaussianDiffusion(
        H, OBS, n_timesteps=K, clip_denoised=False, model=net, prediction=prediction
    ).loss(x0, None, generator=torch.Generator().manual_seed(3))
    assert float(plain.detach()) > 10 * float(losses[0].detach())

    first = torch.randn(4, OBS) * mask[0]
    for clip in (False, 1.0):
        net = _Recorder(spiked, 3.0)
        diffusion = GaussianDiffusion(
            H, OBS, n_timesteps=K, clip_denoised=clip, model=net, prediction=prediction
        )
        samples = [
            diffusion.ddim_sample(
                first, None, 5, 1.0, torch.Generator().manual_seed(0), eta=eta, mask=mask
            )
            for eta in (0.0, 1.0)
        ]
        samples.append(
            diffusion.p_sample_loop(first, None, 1.0, torch.Generator().manual_seed(0), mask=mask)
        )
        for sample in samples:
            assert float(sample[..., padded].abs().max()) == 0.0
            assert float(sample[..., ~padded].abs().max()) > 0.0
        assert all(float(x[..., padded].abs().max()) == 0.0 for x in net.inputs)
        # unmasked, the same sampler leaves the padded dims noisy
        unmasked = diffusion.ddim_sample(first, None, 5, 1.0, torch.Generator().manual_seed(0))
        assert float(unmasked[..., padded].abs().max()) > 0.0


def test_the_learner_keeps_each_tasks_padded_dims_out_of_its_plans():
    """``set_observation_masks`` (ComposedMethod passes the alignment's masks): a plan for a
    task is 0 on the dims that task does not have, and the loss does not see them; the
    union of the tasks' dims without a task id."""
    learner = _learner(clip_denoised=False)
    masks = torch.ones(2, OBS)
    masks[0, 3:] = 0.0  # task 0 has 3 of the 5 dims, task 1 all
    learner.set_observation_masks(masks)
    observations = torch.randn(4, OBS) * masks[0]
    task0 = torch.zeros(4, dtype=torch.long)
    plan = learner.plan(observations, torch.Generator().manual_seed(0), task=task0)
    assert float(plan[..., 3:].abs().max()) == 0.0
    plan1 = learner.plan(observations, torch.Generator().manual_seed(0), task=task0 + 1)
    assert float(plan1[..., 3:].abs().max()) > 0.0
    union = learner.plan(observations, torch.Generator().manual_seed(0))
    assert float(union[..., 3:].abs().max()) > 0.0
    with pytest.raises(ValueError, match="observation masks of shape"):
        learner.set_observation_masks(torch.ones(3, OBS))


def test_composed_methods_give_their_learners_the_alignments_observation_masks():
    """Under padding (d4rl-m: Hopper 11 of 17 state dims) the diffuser learner of a composed
    method carries each task's dims; QSA's aligned space has none padded."""
    from corl_bench.config import resolve_config
    from corl_bench.methods.catalog import create_method
    from corl_bench.sequences import get_sequence

    sequence = get_sequence("d4rl-m")
    config = resolve_config(
        "vqcd", sequence, "smoke", ["method.alignment=pad", "method.strategy=finetune"]
    )
    learner = create_method(config, sequence, 0).strategy.learner_for(0)
    dims = [task.obs_dim for task in sequence.tasks]
    assert learner.obs_masks.sum(dim=1).tolist() == dims
    assert learner._state_mask(None, 1) is None or dims != [learner.obs_dim] * len(dims)
    qsa = create_method(resolve_config("vqcd", sequence, "smoke"), sequence, 0)
    assert bool(qsa.strategy.learner_for(0).obs_masks.all())
