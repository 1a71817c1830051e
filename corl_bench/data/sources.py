"""One TaskData shape from any source: our built datasets, any local Minari dataset, or a
D4RL HDF5 file. A source is a string:

- ``corl_bench/...-vN``: a dataset built by corl-bench (checked against its sidecar);
- another Minari id, e.g. ``mujoco/hopper/medium-v0`` (found under Minari's root);
- a path ending in ``.hdf5`` / ``.h5``: D4RL's schema (observations, actions, rewards,
  terminals, timeouts; next_observations optional).

Every source is checked against its task's spaces; a mismatch is one clear line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from corl_bench.data import store
from corl_bench.data.dataset import OfflineDataset
from corl_bench.errors import UsageError
from corl_bench.paths import MINARI_NAMESPACE
from corl_bench.sequences import TaskSpec

D4RL_REQUIRED = ("observations", "actions", "rewards", "terminals")


def is_file_source(source: str) -> bool:
    return source.endswith((".hdf5", ".h5"))


def load_source(source: str, task: TaskSpec) -> OfflineDataset:
    from corl_bench.protocol.guard import check_dataset_read

    check_dataset_read(source)
    if is_file_source(source):
        data = read_d4rl_hdf5(Path(source).expanduser())
    elif source.startswith(f"{MINARI_NAMESPACE}/"):
        data = store.load(source)
    else:
        data = store.read_minari(source)
    check_spaces(data, task, source)
    return data


def check_spaces(data: OfflineDataset, task: TaskSpec, source: str) -> None:
    obs_dim, act_dim = data.observations.shape[1], data.actions.shape[1]
    if (obs_dim, act_dim) != (task.obs_dim, task.act_dim):
        raise UsageError(
            f"dataset {source} has observations {obs_dim}-d / actions {act_dim}-d, but task "
            f"{task.name} needs {task.obs_dim}-d / {task.act_dim}-d"
        )


def read_d4rl_hdf5(path: Path) -> OfflineDataset:
    """D4RL's flat schema. Episodes end at ``terminals`` or ``timeouts``. Without
    ``next_observations`` the next row is the next observation, so the last transition of
    an episode cut by a timeout (whose next observation is unknown) is dropped, as D4RL's
    own ``qlearning_dataset`` does."""
    import h5py

    if not path.exists():
        raise UsageError(f"no D4RL file {path}")
    with h5py.File(path, "r") as handle:
        missing = [key for key in D4RL_REQUIRED if key not in handle]
        if missing:
            raise UsageError(f"{path} lacks the D4RL keys {', '.join(missing)}")
        observations = np.asarray(handle["observations"], dtype=np.float32)
        actions = np.asarray(handle["actions"], dtype=np.float32)
        rewards = np.asarray(handle["rewards"], dtype=np.float32).reshape(-1)
        terminals = np.asarray(handle["terminals"], dtype=bool).reshape(-1)
        timeouts = (np.asarray(handle["timeouts"], dtype=bool).reshape(-1) if "timeouts" in handle
                    else np.zeros_like(terminals))
        next_observations = (np.asarray(handle["next_observations"], dtype=np.float32)
                             if "next_observations" in handle else None)
    count = len(observations)
    timeouts = timeouts.copy()
    timeouts[-1] = timeouts[-1] or not terminals[-1]  # the file's last row ends an episode
    keep = np.ones(count, dtype=bool)
    if next_observations is None:
        next_observations = np.empty_like(observations)
        next_observations[:-1] = observations[1:]
        next_observations[terminals] = observations[terminals]  # never used: the episode ended
        keep &= ~timeouts  # a timeout row's next observation belongs to the next episode
        ends = np.flatnonzero(timeouts)
        previous = ends - 1
        valid = previous >= 0
        timeouts[previous[valid]] = True  # the row before a dropped one now ends its episode
    index = np.flatnonzero(keep)
    observations, actions, rewards = observations[index], actions[index], rewards[index]
    next_observations, terminals, timeouts = next_observations[index], terminals[index], timeouts[index]
    ends = np.flatnonzero(terminals | timeouts)
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
    lengths = (ends - starts + 1).astype(np.int64)
    return OfflineDataset(
        observations=observations,
        actions=actions,
        rewards=rewards,
        next_observations=next_observations,
        terminals=terminals,
        timeouts=timeouts & ~terminals,
        episode_starts=starts,
        episode_lengths=lengths,
        episode_success=np.full(len(starts), np.nan, dtype=np.float32),
    )
