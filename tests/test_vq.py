"""QSA (VQ-CD's quantized spaces alignment): clipping, training, isolation, exact codes, dims."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from corl_bench.errors import UsageError
from corl_bench.methods.vq import QSA, TaskVQ, VectorQuantizer, cosine_lr

torch.set_num_threads(1)

# Small MLPs/codebooks keep the fits fast; the quantizer shapes (10 x 2, 5 x 2) are the paper's.
SMALL = {"hidden": 32, "num_codes": 32}
# A short, faster schedule than the default 1e-3 -> 1e-4 so a few hundred steps clearly train.
FAST = {"lr_start": 3e-3, "lr_end": 1e-3}


def make_sampler(obs_dim: int, act_dim: int, seed: int):
    """A task's data: normalized states and [-1, 1] actions on a 3-d manifold."""
    rng = np.random.default_rng(seed)
    w_s = rng.normal(size=(3, obs_dim)) / np.sqrt(3)
    w_a = rng.normal(size=(3, act_dim)) / np.sqrt(3)

    def sample(n: int):
        z = rng.normal(size=(n, 3))
        return (z @ w_s).astype(np.float32), np.tanh(z @ w_a).astype(np.float32)

    return sample


def recon_mse(qsa: QSA, task: int, states: np.ndarray, actions: np.ndarray):
    s_hat = qsa.decode_state(task, qsa.encode_state(task, states))
    a_hat = qsa.decode_action(task, qsa.encode_action(task, actions))
    return float(np.mean((s_hat - states) ** 2)), float(np.mean((a_hat - actions) ** 2))


@pytest.fixture(scope="module")
def fitted():
    torch.set_num_threads(1)
    qsa = QSA.from_config(SMALL)
    sample0 = make_sampler(11, 3, seed=0)
    eval_states, eval_actions = make_sampler(11, 3, seed=0)(512)  # same task, fixed batch
    qsa.add_task(0, 11, 3, generator=torch.Generator().manual_seed(0))
    before = recon_mse(qsa, 0, eval_states, eval_actions)
    stats0 = qsa.fit_task(0, sample0, steps=300, batch_size=64, **FAST)
    after = recon_mse(qsa, 0, eval_states, eval_actions)
    task0 = {k: v.clone() for k, v in qsa.task(0).state_dict().items()}
    # Task 1 has other widths and is created lazily by fit_task from its first batch.
    stats1 = qsa.fit_task(
        1,
        make_sampler(17, 6, seed=1),
        steps=60,
        batch_size=64,
        generator=torch.Generator().manual_seed(1),
        **FAST,
    )
    return {
        "qsa": qsa,
        "stats0": stats0,
        "stats1": stats1,
        "before": before,
        "after": after,
        "task0": task0,
        "eval": (eval_states, eval_actions),
    }


def test_codebook_norms_clipped_to_rho():
    rho = 0.2  # small, so the clip really acts within a short fit
    qsa = QSA.from_config({**SMALL, "rho": rho})
    qsa.fit_task(
        0,
        make_sampler(11, 3, seed=2),
        steps=100,
        batch_size=64,
        generator=torch.Generator().manual_seed(2),
        **FAST,
    )
    for vq in (qsa.task(0).state_vq, qsa.task(0).action_vq):
        norms = vq.codebook.detach().norm(dim=1)
        assert float(norms.max()) <= rho * (1 + 1e-6)
        assert float(norms.max()) >= rho * (1 - 1e-5), "the clip never acted"
        assert int((norms >= rho * (1 - 1e-5)).sum()) >= 1

    vq = VectorQuantizer(num_codes=8, latent_count=3, latent_dim=2, rho=rho)
    with torch.no_grad():
        vq.codebook.copy_(torch.randn(8, 2) * 10)
        vq.codebook[0] = torch.tensor([0.1, 0.0])  # inside the ball: left alone
    direction = vq.codebook.detach()[1:] / vq.codebook.detach()[1:].norm(dim=1, keepdim=True)
    vq.clip_codebook_()
    assert torch.equal(vq.codebook.detach()[0], torch.tensor([0.1, 0.0]))
    assert torch.allclose(vq.codebook.detach()[1:].norm(dim=1), torch.full((7,), rho))
    assert torch.allclose(vq.codebook.detach()[1:] / rho, direction, atol=1e-6)


def test_reconstruction_falls_with_training(fitted):
    stats = fitted["stats0"]
    assert stats["loss_last"] < stats["loss_first"]
    (s_before, a_before), (s_after, a_after) = fitted["before"], fitted["after"]
    assert s_after < 0.5 * s_before
    assert a_after < 0.5 * a_before
    assert stats["state_recon"] < s_before and stats["action_recon"] < a_before


def test_fitting_task1_leaves_task0_bit_identical(fitted):
    qsa = fitted["qsa"]
    after = qsa.task(0).state_dict()
    assert set(after) == set(fitted["task0"])
    for key, value in fitted["task0"].items():
        assert torch.equal(after[key], value), key
    for index in (0, 1):
        assert all(not p.requires_grad for p in qsa.task(index).parameters())
        assert qsa.fitted[index]
    with pytest.raises(RuntimeError, match="already fitted"):
        qsa.fit_task(0, make_sampler(11, 3, seed=0), steps=1, batch_size=8)


def test_quantized_vectors_are_codebook_entries(fitted):
    qsa = fitted["qsa"]
    states, actions = fitted["eval"]

    def assert_rows_in_codebook(z: torch.Tensor, vq: VectorQuantizer):
        chunks = z.reshape(-1, vq.latent_dim)
        hits = (chunks[:, None, :] == vq.codebook.detach()[None, :, :]).all(-1)
        assert bool(hits.any(1).all())

    module = qsa.task(0)
    assert_rows_in_codebook(torch.as_tensor(qsa.encode_state(0, states)), module.state_vq)
    assert_rows_in_codebook(torch.as_tensor(qsa.encode_action(0, actions)), module.action_vq)
    # The training path (straight-through output) is exact too.
    z_st, _, codes = module.state_vq(module.state_encoder(torch.as_tensor(states)))
    assert torch.equal(z_st, module.state_vq.lookup(codes))
    assert_rows_in_codebook(z_st, module.state_vq)
    # Snapping an already quantized vector is the identity.
    z = torch.as_tensor(qsa.encode_state(0, states))
    assert torch.equal(module.state_vq.quantize(z), z)


def test_different_task_dims_share_aligned_dims(fitted):
    qsa = QSA.from_config({})  # paper settings: 512 codes, 10 x 2 states, 5 x 2 actions
    assert (qsa.aligned_obs_dim, qsa.aligned_act_dim) == (20, 10)
    for index, (obs_dim, act_dim) in enumerate([(11, 3), (17, 6)]):
        qsa.add_task(index, obs_dim, act_dim)
        states, actions = make_sampler(obs_dim, act_dim, seed=index)(7)
        z_s, z_a = qsa.encode_state(index, states), qsa.encode_action(index, actions)
        assert isinstance(z_s, np.ndarray) and z_s.shape == (7, 20) and z_a.shape == (7, 10)
        assert qsa.decode_state(index, z_s).shape == (7, obs_dim)
        decoded = qsa.decode_action(index, torch.as_tensor(z_a))
        assert torch.is_tensor(decoded) and decoded.shape == (7, act_dim)
        assert float(decoded.abs().max()) <= 1.0
    assert (
        qsa.task(0).state_vq.num_codes == 512 and qsa.task(0).state_encoder[0].out_features == 256
    )
    assert qsa.parameter_count() == qsa.parameter_count(0) + qsa.parameter_count(1)
    # The small fitted module aligns its 11/3 and 17/6 tasks to the same widths as well.
    small = fitted["qsa"]
    assert small.encode_state(1, np.zeros((2, 17), np.float32)).shape == (2, 20)
    assert small.encode_action(1, np.zeros((2, 6), np.float32)).shape == (2, 10)


def test_straight_through_passes_gradients_to_encoder():
    torch.manual_seed(0)
    vq = VectorQuantizer(num_codes=16, latent_count=4, latent_dim=2, commitment=0.25)
    z_e = torch.randn(5, 8, requires_grad=True)
    z_st, vq_loss, codes = vq(z_e)
    weights = torch.randn(5, 8)
    (z_st * weights).sum().backward()
    assert torch.equal(z_e.grad, weights)  # identity gradient through the quantizer
    assert vq.codebook.grad is None  # the decoder path does not train the codebook

    # VQ loss: codebook loss trains the codebook, commitment (beta = 0.25) trains the encoder.
    z_e.grad = None
    vq_loss.backward()
    z_q = vq.lookup(codes).detach()
    assert torch.allclose(z_e.grad, 0.25 * 2 * (z_e - z_q).detach() / z_e.numel(), atol=1e-7)
    assert vq.codebook.grad is not None and float(vq.codebook.grad.abs().sum()) > 0

    # End to end: the reconstruction loss alone reaches the first encoder layer.
    module = TaskVQ(11, 3, hidden=32, num_codes=32)
    states, actions = (torch.as_tensor(x) for x in make_sampler(11, 3, seed=3)(16))
    recon = ((module.decode_state(module.encode_state(states)) - states) ** 2).mean()
    recon = recon + ((module.decode_action(module.encode_action(actions)) - actions) ** 2).mean()
    recon.backward()
    for encoder in (module.state_encoder, module.action_encoder):
        assert encoder[0].weight.grad is not None and float(encoder[0].weight.grad.abs().sum()) > 0
    assert module.state_vq.codebook.grad is None


def test_state_dict_round_trip(fitted):
    qsa = fitted["qsa"]
    fresh = QSA.from_config(SMALL)
    fresh.load_state_dict(qsa.state_dict())
    states, actions = fitted["eval"]
    assert np.array_equal(fresh.encode_state(0, states), qsa.encode_state(0, states))
    assert np.array_equal(fresh.encode_action(0, actions), qsa.encode_action(0, actions))
    assert fresh.fitted == [True, True]
    assert (fresh.task(1).obs_dim, fresh.task(1).act_dim) == (17, 6)
    assert all(not p.requires_grad for p in fresh.parameters())
    with pytest.raises(ValueError, match="settings differ"):
        QSA.from_config({**SMALL, "rho": 1.0}).load_state_dict(qsa.state_dict())


def test_fit_is_reproducible_with_a_generator():
    outs = []
    for _ in range(2):
        qsa = QSA.from_config({"hidden": 16, "num_codes": 8})
        stats = qsa.fit_task(
            0,
            make_sampler(5, 2, seed=4),
            steps=5,
            batch_size=16,
            generator=torch.Generator().manual_seed(5),
        )
        outs.append((stats, qsa.task(0).state_dict()))
    assert outs[0][0] == outs[1][0]
    assert all(torch.equal(v, outs[1][1][k]) for k, v in outs[0][1].items())


def test_config_task_order_and_schedule():
    with pytest.raises(UsageError, match="num_code"):
        QSA.from_config({"num_code": 4})
    with pytest.raises(UsageError, match="codebook_init"):
        QSA.from_config({"codebook_init": "kmeans"})
    qsa = QSA.from_config({"hidden": 8, "num_codes": 4, "steps": 7, "batch_size": 3})
    assert qsa.fit_defaults["steps"] == 7 and qsa.fit_defaults["batch_size"] == 3
    with pytest.raises(ValueError, match="in order"):
        qsa.add_task(1, 4, 2)
    module = qsa.add_task(0, 4, 2)
    assert qsa.add_task(0, 4, 2) is module
    with pytest.raises(ValueError, match="already exists"):
        qsa.add_task(0, 5, 2)
    assert cosine_lr(0, 100, 1e-3, 1e-4) == pytest.approx(1e-3)
    assert cosine_lr(99, 100, 1e-3, 1e-4) == pytest.approx(1e-4)
    lrs = [cosine_lr(t, 100, 1e-3, 1e-4) for t in range(100)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))


def test_data_codebook_init():
    vq = VectorQuantizer(num_codes=6, latent_count=2, latent_dim=2, rho=1.0)
    z_e = torch.tensor([[0.1, 0.2, 5.0, 0.0], [0.3, -0.4, 0.0, -0.5], [0.6, 0.0, 0.0, 0.7]])
    vq.init_from_data_(z_e, torch.Generator().manual_seed(0))
    chunks = z_e.reshape(-1, 2)
    clipped = chunks / chunks.norm(dim=1, keepdim=True).clamp(min=1.0)
    hits = torch.isclose(vq.codebook.detach()[:, None, :], clipped[None]).all(-1)
    assert bool(hits.any(1).all())
    qsa = QSA.from_config({"hidden": 16, "num_codes": 8, "codebook_init": "data"})
    stats = qsa.fit_task(0, make_sampler(5, 2, seed=6), steps=3, batch_size=16)
    assert np.isfinite(stats["loss_last"])


def test_vq_loss_weights_the_codebook_term_by_one_and_the_encoder_commitment_by_beta():
    """VQ-VAE's loss (van den Oord et al. 2017, eq. 3), the form the card declares:
    ||sg(z_e) - z_q||^2 moves only the codebook, beta ||z_e - sg(z_q)||^2 (beta 0.25) only
    the encoder output; element means, so each gradient is 2 (difference) / N."""
    torch.manual_seed(0)
    vq = VectorQuantizer(num_codes=8, latent_count=3, latent_dim=2, commitment=0.25)
    z_e = torch.randn(5, 6, requires_grad=True)
    _, loss, codes = vq(z_e)
    z_q = vq.lookup(codes).detach()
    difference = (z_e - z_q).detach()
    assert torch.allclose(loss, 1.25 * difference.square().mean())
    codebook_grad, encoder_grad = torch.autograd.grad(loss, [vq.codebook, z_e])
    assert torch.allclose(encoder_grad, 0.25 * 2 * difference / difference.numel())
    expected = torch.zeros_like(vq.codebook)
    expected.index_add_(0, codes.reshape(-1), (-2 * difference / difference.numel()).reshape(-1, 2))
    assert torch.allclose(codebook_grad, expected)


def test_nearest_codes_are_the_same_in_blocks_as_in_one_product(monkeypatch):
    """``nearest`` bounds its distance matrix by working NEAREST_ROWS chunks at a time (a task's
    whole dataset encoded at once held GB of distances): the codes must not depend on it, at
    the block edges included, and each must be the brute-force nearest row."""
    import corl_bench.methods.vq as vq

    quantizer = VectorQuantizer(num_codes=16, latent_count=5, latent_dim=2)
    with torch.no_grad():
        quantizer.codebook.normal_(generator=torch.Generator().manual_seed(0))
    z = torch.randn(203, 10, generator=torch.Generator().manual_seed(1))
    whole = quantizer.nearest(z)  # 1015 chunks: one block
    monkeypatch.setattr(vq, "NEAREST_ROWS", 7)  # 145 blocks, the last one short
    blocked = quantizer.nearest(z)
    chunks = z.reshape(-1, 2)
    distances = torch.cdist(chunks, quantizer.codebook.detach())  # (1015, 16), brute force
    nearest = distances.min(1).values

    def chosen(codes):  # the distance of each chunk to the code picked for it
        return distances.gather(1, codes.reshape(-1, 1)).squeeze(1)

    # compared by distance, not by index: on another CPU's rounding a near-tie may pick the
    # other of two equidistant codes, never a farther one
    torch.testing.assert_close(chosen(whole), nearest, rtol=0, atol=1e-5)
    torch.testing.assert_close(chosen(blocked), nearest, rtol=0, atol=1e-5)
    assert (blocked == whole).float().mean() > 0.99  # the same codes but for such ties
    assert quantizer.nearest(z[:0]).shape == (0, 5)
