"""The data guard: a method cannot read a past task's data or another task's dataset."""

from __future__ import annotations

import numpy as np
import pytest

from corl_bench.config import resolve_config
from corl_bench.data import store
from corl_bench.errors import ProtocolViolation
from corl_bench.methods.composed import ComposedMethod
from corl_bench.protocol import driver
from corl_bench.protocol.driver import load_datasets, run_method
from corl_bench.protocol.guard import TaskData, check_dataset_read, guarded


class HandleKeeper(ComposedMethod):
    """Keeps every TaskData handle and samples from the first one during later tasks."""

    def begin_task(self, task, data):
        self.kept = getattr(self, "kept", []) + [data]
        self.kept[0].sample(4, self.rng)  # allowed during task 0, a violation afterwards
        return super().begin_task(task, data)


class FutureReader(ComposedMethod):
    """Loads the next task's dataset from the store while learning the current task."""

    dataset_ids: dict = {}

    def begin_task(self, task, data):
        following = self.sequence.tasks[(task.index + 1) % len(self.sequence.tasks)]
        store.load(self.dataset_ids[following.name])
        return super().begin_task(task, data)


def _run(monkeypatch, cls, cw3, cw3_smoke_data, tmp_path):
    config = resolve_config("finetune", cw3, "smoke")
    monkeypatch.setattr(driver, "create_method", lambda cfg, seq, seed, device: cls(seq, cfg, seed, device))
    return run_method("finetune", cw3, 0, config, load_datasets(cw3, cw3_smoke_data), cw3_smoke_data,
                      tmp_path / "run", progress=False)


def test_keeping_a_handle_and_reading_it_later_is_refused(monkeypatch, cw3, cw3_smoke_data, tmp_path):
    with pytest.raises(ProtocolViolation, match="after its phase ended"):
        _run(monkeypatch, HandleKeeper, cw3, cw3_smoke_data, tmp_path)


def test_reading_another_tasks_dataset_is_refused(monkeypatch, cw3, cw3_smoke_data, tmp_path):
    FutureReader.dataset_ids = cw3_smoke_data
    with pytest.raises(ProtocolViolation, match="refused"):
        _run(monkeypatch, FutureReader, cw3, cw3_smoke_data, tmp_path)


def test_handle_reads_work_until_revoked(cw3, cw3_smoke_data):
    data = load_datasets(cw3, cw3_smoke_data)
    handle = TaskData([cw3.tasks[0]], [data[cw3.tasks[0].name]], phase=0)
    batch = handle.sample(8, np.random.default_rng(0))
    assert batch["observations"].shape == (8, 39)
    assert (batch["task"] == 0).all()
    copy = handle.dataset()
    copy.observations[:] = 0.0  # copies: changing one cannot touch the harness's arrays
    assert np.abs(data[cw3.tasks[0].name].observations).sum() > 0
    handle.revoke()
    for read in (lambda: handle.sample(1, np.random.default_rng(0)), handle.dataset, handle.sizes):
        with pytest.raises(ProtocolViolation):
            read()


def test_store_guard_allows_only_the_current_phase(cw3_smoke_data):
    ids = list(cw3_smoke_data.values())
    check_dataset_read(ids[1])  # outside a guarded run: anything goes
    with guarded({ids[0]}):
        check_dataset_read(ids[0])
        with pytest.raises(ProtocolViolation):
            check_dataset_read(ids[1])
    check_dataset_read(ids[1])
