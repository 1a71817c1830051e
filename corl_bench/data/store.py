"""The Minari-format store: our datasets live under Minari's root so Minari's own tools see them.

Each dataset is a normal Minari dataset (``data/metadata.json`` + ``data/main_data.hdf5``)
under the local namespace ``corl_bench/``, plus a sidecar ``data/corl_bench.json`` with how
it was built (builder, quality, noise, seeds, statistics) and the SHA-256 of its files.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

from corl_bench.atomic import file_sha256
from corl_bench.data import validate
from corl_bench.data.dataset import OfflineDataset
from corl_bench.errors import UsageError, unknown_choice
from corl_bench.paths import MINARI_NAMESPACE, minari_root
from corl_bench.results import write_json

SIDECAR = "corl_bench.json"
CHECKSUMMED = ("main_data.hdf5", "metadata.json")


def dataset_id(kind: str, task_name: str, quality: str, size: str, version: int = 0) -> str:
    """``size`` says how big: ``50ep`` (episodes) or ``200000tr`` (transitions)."""
    return f"{MINARI_NAMESPACE}/{kind}/{task_name}/{quality}-{size}-v{version}"


def dataset_path(dataset: str) -> Path:
    return minari_root() / dataset


def exists(dataset: str) -> bool:
    return (dataset_path(dataset) / "data" / SIDECAR).exists()


def write_dataset(
    dataset: str,
    episodes: list[dict],
    observation_space: gym.spaces.Box,
    action_space: gym.spaces.Box,
    metadata: dict,
) -> Path:
    """Write episodes (dicts of whole arrays) as a Minari dataset, then the sidecar last:
    a dataset without its sidecar counts as absent, so an interrupted build is rebuilt."""
    import minari
    from minari.data_collector import EpisodeBuffer

    target = dataset_path(dataset)
    if target.exists():
        shutil.rmtree(target)
    buffers = [
        EpisodeBuffer(
            id=i,
            seed=int(ep["seed"]),
            observations=np.asarray(ep["observations"], dtype=np.float64),
            actions=np.asarray(ep["actions"], dtype=np.float32),
            rewards=list(map(float, ep["rewards"])),
            terminations=list(map(bool, ep["terminations"])),
            truncations=list(map(bool, ep["truncations"])),
            infos={
                "success": np.asarray(
                    ep.get("success_steps", np.zeros(len(ep["actions"]) + 1)), bool
                )
            },
        )
        for i, ep in enumerate(episodes)
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # minari asks for author/email/permalink fields
        minari.create_dataset_from_buffers(
            dataset_id=dataset,
            buffer=buffers,
            observation_space=observation_space,
            action_space=action_space,
            algorithm_name=metadata.get("builder", "corl-bench"),
            author="corl-bench",
            code_permalink="corl_bench/data/builders.py",
            description=metadata.get("description", ""),
        )
    data_dir = target / "data"
    sidecar = dict(metadata)
    sidecar["dataset_id"] = dataset
    sidecar["sha256"] = {name: file_sha256(data_dir / name) for name in CHECKSUMMED}
    write_json(data_dir / SIDECAR, sidecar)
    return target


def info(dataset: str) -> dict:
    path = dataset_path(dataset) / "data" / SIDECAR
    if not path.exists():
        raise UsageError(f"no dataset '{dataset}' under {minari_root()}")
    try:
        sidecar = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(
            f"{path}: cannot be read ({type(err).__name__}); rebuild the dataset with "
            "`corl-bench data build --force`"
        ) from err
    if not isinstance(sidecar, dict):
        raise UsageError(
            f"{path}: holds no metadata object; "
            "rebuild the dataset with `corl-bench data build --force`"
        )
    return sidecar


def digest(dataset: str) -> str | None:
    """The SHA-256 of the dataset's ``main_data.hdf5`` as its sidecar recorded it at build
    time (no rehashing), or None for a dataset without a readable sidecar (a file brought
    from elsewhere). Each machine builds its own data, and MuJoCo's last-bit differences
    between CPUs give other episodes: the digest says which build a run trained on."""
    try:
        digests = info(dataset).get("sha256")
    except UsageError:
        return None
    value = digests.get("main_data.hdf5") if isinstance(digests, dict) else None
    return str(value) if value else None


def verify(dataset: str) -> list[str]:
    """Problems found (empty when the dataset is intact): checksums, then a full Minari read."""
    data_dir = dataset_path(dataset) / "data"
    try:
        sidecar = info(dataset)
    except UsageError as err:
        return [str(err)]
    if not isinstance(sidecar.get("sha256"), dict):
        return [f"{SIDECAR} records no SHA-256 of its files"]
    problems = []
    for name in CHECKSUMMED:
        path = data_dir / name
        if not path.exists():
            problems.append(f"{name} is missing")
        elif file_sha256(path) != sidecar["sha256"][name]:
            problems.append(f"{name} does not match its recorded SHA-256 (corrupted or truncated)")
    if problems:
        return problems
    try:
        loaded = read_minari(dataset)  # checksums are checked above
    except Exception as err:  # a damaged HDF5 file raises many kinds of error
        return [f"cannot be read: {type(err).__name__}: {err}"]
    if loaded.size != sidecar["transitions"] or loaded.num_episodes != sidecar["episodes"]:
        problems.append(
            f"holds {loaded.num_episodes} episodes / {loaded.size} transitions, "
            f"metadata says {sidecar['episodes']} / {sidecar['transitions']}"
        )
    return problems


def load(dataset: str, drop_nonfinite: bool = False) -> OfflineDataset:
    """One of our datasets (it must carry the sidecar written by a corl-bench builder),
    checksummed, then read and validated as any Minari dataset (:func:`read_minari`)."""
    from corl_bench.protocol.guard import check_dataset_read

    check_dataset_read(dataset)
    if not exists(dataset):
        raise UsageError(
            f"no dataset '{dataset}' under {minari_root()}; build it with `corl-bench data build`"
        )
    rebuild = (
        "check it with `corl-bench data verify`, rebuild it with `corl-bench data build --force`"
    )
    sidecar = info(dataset)
    data_dir = dataset_path(dataset) / "data"
    for name in CHECKSUMMED:  # a flipped byte reads fine and trains on garbage: check first
        path = data_dir / name
        if not path.exists() or file_sha256(path) != sidecar.get("sha256", {}).get(name):
            raise UsageError(
                f"dataset '{dataset}' is corrupted ({name} is missing or does not match its "
                f"recorded SHA-256); {rebuild}"
            )
    try:
        data = read_minari(dataset, drop_nonfinite)
    except UsageError as err:
        raise UsageError(f"{err}; {rebuild}") from err
    except Exception as err:  # a damaged HDF5 file raises many kinds of error
        raise UsageError(
            f"dataset '{dataset}' cannot be read ({type(err).__name__}); {rebuild}"
        ) from err
    if data.size != sidecar.get("transitions") or data.num_episodes != sidecar.get("episodes"):
        raise UsageError(
            f"dataset '{dataset}' holds {data.num_episodes} episodes / {data.size} transitions "
            f"but its metadata says {sidecar.get('episodes')} / {sidecar.get('transitions')}; "
            f"{rebuild}"
        )
    return data


def read_minari(dataset: str, drop_nonfinite: bool = False) -> OfflineDataset:
    """Any local Minari dataset (ours or, e.g., a downloaded ``mujoco/hopper/medium-v0``),
    each episode and then the whole validated (:mod:`corl_bench.data.validate`)."""
    import minari

    if not (dataset_path(dataset) / "data" / "metadata.json").exists():
        raise UsageError(f"no Minari dataset '{dataset}' under {minari_root()}")
    source = str(dataset_path(dataset) / "data" / "main_data.hdf5")
    episodes = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            minari_dataset = minari.load_dataset(dataset)
            for episode in minari_dataset.iterate_episodes():
                success = episode.infos.get("success") if isinstance(episode.infos, dict) else None
                episodes.append(
                    validate.check_episode(
                        {
                            "observations": episode.observations,
                            "actions": episode.actions,
                            "rewards": episode.rewards,
                            "terminations": episode.terminations,
                            "truncations": episode.truncations,
                            "success": bool(np.any(success)) if success is not None else None,
                        },
                        source,
                        f"episode_{episode.id}",
                    )
                )
    except UsageError:
        raise
    except Exception as err:  # damaged metadata or HDF5: many kinds of error
        raise UsageError(
            f"{source}: cannot be read as Minari dataset '{dataset}' ({type(err).__name__}: "
            f"{' '.join(str(err).split())})"
        ) from err
    if not episodes:
        raise UsageError(f"{source}: episodes: none: a dataset needs at least one episode")
    return validate.validate(OfflineDataset.from_episodes(episodes), source, drop_nonfinite)


def list_local() -> list[dict]:
    """The sidecar of every dataset corl-bench built under Minari's root; an unreadable sidecar
    is listed by its path's id with ``problem`` saying what is wrong (``data verify`` reports
    it)."""
    root = minari_root() / MINARI_NAMESPACE
    found = []
    for sidecar in sorted(root.glob(f"**/data/{SIDECAR}")):
        try:
            meta = json.loads(sidecar.read_text())
            if not isinstance(meta, dict) or not isinstance(meta.get("dataset_id"), str):
                raise ValueError("no dataset_id")
        except (OSError, ValueError) as err:
            meta = {
                "dataset_id": str(sidecar.parent.parent.relative_to(minari_root())),
                "transitions": "?",
                "problem": f"{SIDECAR} cannot be read ({type(err).__name__})",
            }
        found.append(meta)
    return found


def verify_targets(dataset: str | None) -> list[str]:
    """The datasets ``data verify`` checks: the one named (a usage error when there is no such
    dataset under Minari's root), or every dataset corl-bench built."""
    known = [meta["dataset_id"] for meta in list_local()]
    if dataset is None:
        return known
    if not (dataset_path(dataset) / "data").is_dir():
        if not known:
            raise UsageError(f"no dataset '{dataset}' under {minari_root()} (it holds none)")
        raise unknown_choice("dataset", dataset, known)
    return [dataset]
