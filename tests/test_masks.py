"""SWA masks: disjoint, frozen outside the active task, and read only where they own."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from corl_bench.methods.diffusion.ema import copy_to_ema, ema_step
from corl_bench.methods.strategies.masks import TaskMasks, restore_needed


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


def test_training_a_later_task_leaves_earlier_kernel_weights_bit_identical():
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=2, seed=0)
    x = torch.randn(4, 3, 8)
    finals = []
    for task in range(2):
        masks.assign(task)
        masks.activate(task)
        frozen = masks.snapshot()
        optimizer = torch.optim.Adam(
            net.parameters(), lr=1e-2, weight_decay=1e-2
        )  # decay touches all
        for _ in range(5):
            optimizer.zero_grad()
            net(x).pow(2).mean().backward()
            optimizer.step()
            with torch.no_grad():  # an EMA that pulls every position toward the online net
                for e, o in zip(masks.originals(1), masks.originals(0)):
                    e.mul_(0.5).add_(0.5 * o)
            masks.restore_outside(task, frozen)
        finals.append(
            [o.detach().clone() for o in masks.originals(0)]
            + [e.detach().clone() for e in masks.originals(1)]
        )
    owners = masks.owner + masks.owner
    for before, after, owner in zip(finals[0], finals[1], owners):
        mine = owner == 0
        assert torch.equal(before[mine], after[mine])  # task 0's positions untouched by task 1
        assert not torch.equal(before[owner == 1], after[owner == 1])  # task 1 did learn


def test_a_task_reads_only_its_own_positions():
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=1)
    masks.assign(0)
    masks.assign(1)
    masks.activate(0)
    x = torch.randn(2, 3, 8)
    reference = net(x).detach()
    with torch.no_grad():
        for original, owner in zip(masks.originals(0), masks.owner):
            original[owner != 0] = torch.randn_like(original[owner != 0]) * 100
    assert torch.equal(reference, net(x).detach())
    masks.activate(1)
    assert not torch.allclose(reference, net(x).detach())


def test_release_frees_low_magnitude_positions_when_capacity_runs_out():
    net = _toy()
    masks = TaskMasks([net], num_tasks=2, seed=0)  # planned for 2 tasks ...
    masks.assign(0)
    masks.assign(1)
    before = [owner.clone() for owner in masks.owner]
    masks.assign(2, release_fraction=0.5)  # ... a third one arrives
    for old, owner, original in zip(before, masks.owner, masks.originals(0)):
        magnitude = original.detach().abs()
        assert (owner == 2).sum() > 0
        for task in (0, 1):
            released = (old == task) & (owner != task)
            kept = owner == task
            assert released.sum() > 0 and kept.sum() > 0
            assert magnitude[kept].min() >= magnitude[released].max()  # the smallest went first


def _train(net, masks, task, steps=4, ema_update="lerp"):
    x = torch.randn(4, 3, 8, generator=torch.Generator().manual_seed(task))
    frozen = masks.snapshot()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(steps):
        optimizer.zero_grad()
        net(x).pow(2).mean().backward()
        optimizer.step()
        masks.restore_outside(task, frozen, ema_update)


@pytest.mark.parametrize(
    "start", [3, 20]
)  # the EMA's copy phase ends within the first task / lasts
def test_adam_without_weight_decay_leaves_positions_outside_the_mask_without_an_online_restore(
    start,
):
    """What SWA's skipped restores rely on: zero gradients outside the mask and a fresh Adam
    without weight decay move nothing there (restore_needed), and the EMA needs restoring
    only after its lerp steps (copies of the online net and skipped updates change nothing)."""
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=3, seed=0)
    x = torch.randn(4, 3, 8)
    updates = 0
    for task in range(3):
        masks.assign(task)
        masks.activate(task)
        before = [[w.detach().clone() for w in masks.originals(n)] for n in range(2)]
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
        assert not restore_needed(optimizer)
        for _ in range(6):
            optimizer.zero_grad()
            net(x).pow(2).mean().backward()
            optimizer.step()
            updates += 1
            done = ema_step(
                net, ema, updates, start=start, every=2, decay=0.5
            )  # copies, then lerps
            masks.restore_outside(task, before, done, online=False)
        for n in range(2):
            for old, new, owner in zip(before[n], masks.originals(n), masks.owner):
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


def test_the_ema_is_restored_only_as_the_update_changed_it():
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(0)
    with torch.no_grad():  # an EMA whose values differ from the online net's everywhere
        for e in masks.originals(1):
            e.add_(1.0)
    before = [e.detach().clone() for e in masks.originals(1)]
    _train(net, masks, 0, ema_update=None)  # no EMA update: the EMA is left as it was
    assert all(torch.equal(e, b) for e, b in zip(masks.originals(1), before))
    frozen = masks.snapshot()
    copy_to_ema(net, ema)  # an EMA copy step, then the restore the strategy runs after it
    masks.restore_outside(0, frozen, "copy")
    assert all(torch.equal(e, o) for e, o in zip(masks.originals(1), masks.originals(0)))


def test_the_ema_pairs_follow_a_parametrization_registered_after_a_first_update():
    net = _toy()
    ema = copy.deepcopy(net)
    copy_to_ema(net, ema)  # pairs of the plain networks, cached
    masks = TaskMasks([net, ema], num_tasks=2, seed=0)
    masks.owner[0].fill_(1)  # task 0 owns nothing in the first layer: its online mask is all zero
    masks.activate(0)
    with torch.no_grad():
        ema[0].parametrizations.weight[0].mask.fill_(1.0)
    copy_to_ema(net, ema)  # copies the masks buffers too, as ema_step always did
    assert torch.equal(ema[0].parametrizations.weight[0].mask, torch.zeros_like(ema[0].weight))


def test_masks_live_on_their_weights_device():
    net = _toy().to("meta")
    masks = TaskMasks([net], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(0)
    assert all(
        conv.parametrizations.weight[0].mask.device.type == "meta" for conv in masks.layers[0]
    )
    net(torch.empty(4, 3, 8, device="meta"))
    masks.restore_outside(0, masks.snapshot())


def test_a_masked_ema_step_moves_only_the_tasks_positions_and_needs_no_restore():
    """ema_step with the masks' weights: inside the task's mask a plain lerp's values, outside
    it the EMA's own (lagging) values exactly, in one pass; restore_outside then leaves the EMA
    alone ("masked_lerp")."""
    net = _toy()
    ema = copy.deepcopy(net)
    masks = TaskMasks([net, ema], num_tasks=2, seed=0)
    masks.assign(0)
    masks.activate(0)
    with torch.no_grad():  # an EMA that differs from the online net everywhere
        for e in masks.originals(1):
            e.add_(1.0)
    before = [e.detach().clone() for e in masks.originals(1)]
    plain = copy.deepcopy(ema)
    weights = {e: k * 0.1 for e, k in masks.ema_weights(0).items()}
    assert len(weights) == len(before)  # every EMA kernel, none of the online net's
    done = ema_step(net, ema, 5, start=0, every=1, decay=0.9, weights=weights)
    assert done == "masked_lerp"
    ema_step(net, plain, 5, start=0, every=1, decay=0.9)
    frozen = masks.snapshot()
    masks.restore_outside(0, frozen, done, online=False)
    plain_originals = TaskMasks([plain], num_tasks=2, seed=0).originals(0)
    for old, new, lerped, owner in zip(before, masks.originals(1), plain_originals, masks.owner):
        inside = owner == 0
        assert torch.equal(new[~inside], old[~inside])
        assert torch.allclose(new[inside], lerped[inside]) and not torch.equal(new, old)
    # the unmasked parameters (biases) took the plain lerp
    assert torch.allclose(ema[0].bias, plain[0].bias)
