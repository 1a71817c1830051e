"""Cost of the Decision Transformer learner (L2M): one update, one batched action.

Run: pytest benchmarks/test_bench_dt.py --benchmark-only. Sizes: ``quick`` (2 layers,
hidden 128, 4 heads: the l2m card's quick preset) and ``paper`` (6 x 768, 12 heads).
Batch 256 segments of context 5, states padded to 39, actions to 4 (Continual World).
"""

from __future__ import annotations

import pytest
import torch

from corl_bench.methods.learners.dt import DecisionTransformerLearner

torch.set_num_threads(1)
SIZES = {
    "quick": {"layers": 2, "hidden": 128, "heads": 4},
    "paper": {"layers": 6, "hidden": 768, "heads": 12},
}
OBS, ACT, CONTEXT = 39, 4, 5


def _segment(batch: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "observations": torch.randn(batch, CONTEXT, OBS, generator=g),
        "actions": torch.rand(batch, CONTEXT, ACT, generator=g) * 2 - 1,
        "action_mask": torch.ones(batch, CONTEXT, ACT),
        "rewards": torch.rand(batch, CONTEXT, generator=g),
        "returns_to_go": torch.rand(batch, CONTEXT, generator=g) * 1000,
        "timesteps": torch.arange(CONTEXT).repeat(batch, 1),
        "mask": torch.ones(batch, CONTEXT, dtype=torch.bool),
        "task": torch.zeros(batch, dtype=torch.long),
    }


@pytest.mark.parametrize("size", ["quick", "paper"])
def test_dt_update(benchmark, size):
    torch.manual_seed(0)
    learner = DecisionTransformerLearner(OBS, ACT, 10, {**SIZES[size], "context": CONTEXT})
    optimizer = torch.optim.AdamW(learner.parameters(), lr=1e-4, weight_decay=1e-2)
    batch = _segment(256)

    def update():
        loss = learner.loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(learner.parameters(), 0.25)
        optimizer.step()

    update()
    benchmark.pedantic(update, rounds=3, iterations=1)
    benchmark.extra_info["parameters"] = sum(p.numel() for p in learner.parameters())


@pytest.mark.parametrize("cache_keys", [True, False], ids=["cached", "recompute"])
@pytest.mark.parametrize("num_envs", [1, 10])
def test_dt_act(benchmark, num_envs, cache_keys, monkeypatch):
    """``recompute``: the whole context through the blocks for every action dimension, as
    L2M's code; ``cached``: each dimension from the context's cached keys and values."""
    monkeypatch.setattr(DecisionTransformerLearner, "cache_keys", cache_keys)
    torch.manual_seed(0)
    learner = DecisionTransformerLearner(
        OBS, ACT, 10, {**SIZES["quick"], "context": CONTEXT}
    ).eval()
    segment = _segment(num_envs)
    learner.predict_segment(segment)
    benchmark.pedantic(lambda: learner.predict_segment(segment), rounds=5, iterations=1)
