"""The Minari-format store: metadata, reading back, verification of damaged files."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from corl_bench.cli import main
from corl_bench.data import store
from corl_bench.data.builders import build_metaworld_dataset, episode_noise


def test_dataset_metadata_and_contents(cw3_smoke_data):
    dataset = cw3_smoke_data["hammer-v3"]
    meta = store.info(dataset)
    assert meta["episodes"] == 4 and meta["transitions"] == 800
    assert meta["quality"] == "expert" and meta["noise_std"] == 0.1
    assert len(meta["episode_seeds"]) == 4 and 0.0 <= meta["success_rate"] <= 1.0
    data = store.load(dataset)
    assert data.size == 800 and data.num_episodes == 4
    assert data.observations.shape == (800, 39) and data.actions.shape == (800, 4)
    assert np.all(np.abs(data.actions) <= 1.0)
    # next_observations continue the episode: the next row's observation inside an episode
    assert np.allclose(data.next_observations[:199], data.observations[1:200])
    assert data.timeouts[199] and not data.terminals.any()


def test_minari_itself_reads_our_datasets(cw3_smoke_data):
    import minari

    loaded = minari.load_dataset(cw3_smoke_data["hammer-v3"])
    assert loaded.total_episodes == 4 and loaded.total_steps == 800


def test_mixed_quality_alternates_noise_levels():
    assert [episode_noise("mixed", e) for e in range(4)] == [0.1, 1.0, 0.1, 1.0]


@pytest.fixture()
def copy_of_dataset(cw3, cw3_smoke_data):
    dataset = build_metaworld_dataset(cw3.tasks[2], "medium", 2, progress=False)
    yield dataset
    shutil.rmtree(store.dataset_path(dataset))


def test_verify_detects_a_flipped_byte(copy_of_dataset, capsys):
    assert store.verify(copy_of_dataset) == []
    path = store.dataset_path(copy_of_dataset) / "data" / "main_data.hdf5"
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    problems = store.verify(copy_of_dataset)
    assert problems and "SHA-256" in problems[0]
    assert main(["data", "verify", copy_of_dataset]) == 1
    assert "FAILED" in capsys.readouterr().out


def test_verify_detects_a_truncated_file(copy_of_dataset):
    path = store.dataset_path(copy_of_dataset) / "data" / "main_data.hdf5"
    path.write_bytes(path.read_bytes()[:1000])
    assert any("SHA-256" in p for p in store.verify(copy_of_dataset))


def test_data_commands(cw3_smoke_data, capsys):
    assert main(["data", "list"]) == 0
    assert cw3_smoke_data["hammer-v3"] in capsys.readouterr().out
    assert main(["data", "info", cw3_smoke_data["hammer-v3"]]) == 0
    assert '"builder": "metaworld-scripted-expert"' in capsys.readouterr().out
    assert main(["data", "info", "corl_bench/nothing/here-v0"]) == 2
