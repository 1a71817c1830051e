"""SWA masks: disjoint, frozen outside the active task, and read only where they own."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn
from torch.nn.utils import parametrize

from corl_bench.methods.diffusion.ema import copy_to_ema, ema_step
from corl_bench.methods.masking import MaskParametrization
from corl_bench.methods.strategies.masks import TaskMasks, masked_convs, restore_needed


def _toy():
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv1d(3, 8, 5, padding=2), nn.Mish(), nn.Conv1d(8, 3, 5, padding=2))


def test_masks_are_disjoint_and_share_the_capacity():
    net = _toy()
    masks = TaskMasks([net], num_tasks=3, seed=0)
    for task in range(3):
        masks.assign(task)
    for owner in masks.owner:
        counts = torch.bincount(owner.view(-1).long() + 1, minlength=4)
        assert counts[0] <= 3  # rounding leaves at most a few positions free
        assert (
            abs(int(counts[1]) - int(counts[2])) <= 1 and abs(int(counts[2]) - int(counts[3])) <= 1
        )
    assert masks.free_fraction() < 0.01


def _step(net, masks, optimizer, x):
    """One update as SWA runs it: the gradient masked after the backward."""
    optimizer.zero_grad()
    net(x).pow(2).mean().backward()
    masks.mask_gradients()
    optimizer.step()


def test_training_a_later_task_leaves_earlier_kernel_weights_bit_identical():
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=2, seed=0)
    x = torch.randn(4, 3, 8)
    finals = []
    for task in range(2):
        masks.assign(task)
        masks.activate(task)
        optimizer = torch.optim.Adam(
            net.parameters(), lr=1e-2, weight_decay=1e-2
        )  # decay touches all
        assert restore_needed(optimizer)
        for _ in range(5):
            _step(net, masks, optimizer, x)
            with torch.no_grad():  # an EMA that pulls every position toward the online net
                for e, o in zip(masks.live(1), masks.live(0)):
                    e.mul_(0.5).add_(0.5 * o)
            masks.rezero()
        finals.append(
            [o.detach().clone() for o in masks.assembled(0)]
            + [e.detach().clone() for e in masks.assembled(1)]
        )
    owners = masks.owner + masks.owner
    for before, after, owner in zip(finals[0], finals[1], owners):
        mine = owner == 0
        assert torch.equal(before[mine], after[mine])  # task 0's positions untouched by task 1
        assert not torch.equal(before[owner == 1], after[owner == 1])  # task 1 did learn


def test_the_live_weights_compute_what_the_parametrized_multiply_computes():
    """P = W * M forward and a gradient masked once give the values and the gradient on the
    task's positions that the ``W * M`` parametrization (SWA's earlier mechanics) gives."""
    net = _toy()
    reference = copy.deepcopy(net)
    masks = TaskMasks([net], num_tasks=2, seed=0)
    masks.assign(0)
    masks.assign(1)
    masks.activate(1)
    for conv, keep in zip(masked_convs(reference), masks.mask(1, 0)):
        parametrize.register_parametrization(conv, "weight", MaskParametrization(keep.shape))
        conv.parametrizations.weight[0].mask.copy_(keep)
    x = torch.randn(4, 3, 8)
    for accumulate in range(2):  # gradients summed over two backwards, as accumulation does
        net(x * (accumulate + 1)).pow(2).mean().backward()
        reference(x * (accumulate + 1)).pow(2).mean().backward()
    masks.mask_gradients()
    assert torch.equal(net(x), reference(x))
    originals = [c.parametrizations.weight.original for c in masked_convs(reference)]
    for live, original, keep in zip(masks.live(0), originals, masks.mask(1, 0)):
        assert torch.equal(live.grad, original.grad)
        assert torch.equal(live, original.detach() * keep)
        assert bool((live[keep == 0] == 0).all()) and bool((live[keep == 1] != 0).all())


def test_a_task_reads_only_its_own_positions():
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=1)
    masks.assign(0)
    masks.assign(1)
    masks.activate(0)
    x = torch.randn(2, 3, 8)
    reference = net(x).detach()
    with torch.no_grad():
        for original, owner in zip(masks.assembled(0), masks.owner):
            original[owner != 0] = torch.randn_like(original[owner != 0]) * 100
    masks.activate(0, refresh=True)
    assert torch.equal(reference, net(x).detach())
    masks.activate(1)
    assert not torch.allclose(reference, net(x).detach())


def test_a_task_that_acted_before_it_was_assigned_trains_on_its_positions():
    """An evaluation acts for every task, trained or not: a task activated before its
    positions were drawn (no positions: P all zero) gets them live once it is assigned."""
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(1)  # task 1 acts before it trains
    assert all(bool((live == 0).all()) for live in masks.live(0))
    masks.assign(1)
    masks.activate(1)
    for live, weight, owner in zip(masks.live(0), masks.assembled(0), masks.owner):
        assert torch.equal(live[owner == 1], weight[owner == 1]) and bool((owner == 1).any())
        assert bool((live[owner == 1] != 0).all())


def test_release_frees_low_magnitude_positions_when_capacity_runs_out():
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=0)  # planned for 2 tasks ...
    masks.assign(0)
    masks.assign(1)
    before = [owner.clone() for owner in masks.owner]
    masks.assign(2, release_fraction=0.5)  # ... a third one arrives
    for old, owner, original in zip(before, masks.owner, masks.assembled(0)):
        magnitude = original.detach().abs()
        assert (owner == 2).sum() > 0
        for task in (0, 1):
            released = (old == task) & (owner != task)
            kept = owner == task
            assert released.sum() > 0 and kept.sum() > 0
            assert magnitude[kept].min() >= magnitude[released].max()  # the smallest went first


@pytest.mark.parametrize(
    "start", [3, 20]
)  # the EMA's copy phase ends within the first task / lasts
def test_adam_without_weight_decay_keeps_the_live_weights_zero_outside_the_mask(start):
    """What SWA's skipped re-zeroing relies on: zero gradients outside the mask and a fresh
    Adam without weight decay move nothing there (restore_needed), and the EMA's plain lerp
    toward the online net keeps the EMA at 0 there too: both networks' live weights stay 0
    outside the mask, and the assembled kernels change only at the task's positions."""
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=3, seed=0)
    x = torch.randn(4, 3, 8)
    updates = 0
    for task in range(3):
        masks.assign(task)
        masks.activate(task)
        before = [[w.detach().clone() for w in masks.assembled(n)] for n in range(2)]
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
        assert not restore_needed(optimizer)
        for _ in range(6):
            _step(net, masks, optimizer, x)
            updates += 1
            ema_step(net, ema, updates, start=start, every=2, decay=0.5)  # copies, then lerps
        for n in range(2):
            for live, keep in zip(masks.live(n), masks.mask(task, n)):
                assert bool((live[keep == 0] == 0).all())
            for old, new, owner in zip(before[n], masks.assembled(n), masks.owner):
                outside = owner != task
                assert torch.equal(old[outside], new[outside])
                assert not torch.equal(old[~outside], new[~outside])


def test_the_restore_is_kept_for_optimizers_that_move_zero_gradient_weights():
    params = [nn.Parameter(torch.zeros(3))]
    assert not restore_needed(torch.optim.Adam(params, lr=1e-3))
    assert restore_needed(torch.optim.Adam(params, lr=1e-3, weight_decay=1e-2))
    assert restore_needed(torch.optim.AdamW(params, lr=1e-3))  # AdamW's default decay 0.01
    assert restore_needed(torch.optim.SGD(params, lr=1e-3))
    assert restore_needed(None)


def test_switching_tasks_writes_the_live_values_back_and_materializes_the_next():
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(0)
    optimizer = torch.optim.SGD(net.parameters(), lr=0.1)
    _step(net, masks, optimizer, torch.randn(4, 3, 8))
    trained = [w.detach().clone() for w in masks.live(0)]
    masks.assign(1)
    masks.activate(1)
    masks.activate(None)  # the union of the trained positions
    for live, weight, owner in zip(masks.live(0), masks.assembled(0), masks.owner):
        assert torch.equal(live, weight * (owner >= 0))
    masks.activate(0)
    assert all(torch.equal(live, t) for live, t in zip(masks.live(0), trained))
    state = masks.state_dict()
    other = TaskMasks([copy.deepcopy(net)], num_tasks=2, seed=5)
    other.load_state_dict(state)
    for mine, theirs in zip(masks.assembled(0), other.assembled(0)):
        assert torch.equal(mine, theirs)
    assert other.active == 0 and all(torch.equal(o, m) for o, m in zip(other.owner, masks.owner))


def test_the_ema_pairs_follow_a_parametrization_registered_after_a_first_update():
    net = _toy()
    ema = copy.deepcopy(net)
    copy_to_ema(net, ema)  # pairs of the plain networks, cached
    for module in (net, ema):  # a mask parametrization (PackNet's) registered on both
        parametrize.register_parametrization(
            module[0], "weight", MaskParametrization(module[0].weight.shape)
        )
    with torch.no_grad():
        net[0].parametrizations.weight[0].mask.zero_()
    copy_to_ema(net, ema)  # copies the masks buffers too, as ema_step always did
    assert torch.equal(ema[0].parametrizations.weight[0].mask, torch.zeros_like(ema[0].weight))


def test_masks_live_on_their_weights_device():
    net = _toy().to("meta")
    masks = TaskMasks([net], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(0)
    assert all(keep.device.type == "meta" for keep in masks.mask(0, 0))
    assert all(w.device.type == "meta" for w in masks.assembled(0))
    net(torch.empty(4, 3, 8, device="meta"))
    masks.rezero()
