"""State/action alignment: how tasks with different spaces share one learner.

``none`` needs one shared space; ``pad`` zero-pads states to the widest observation and
actions to the widest action (the task's own leading slice is used at act time, and the
padded action dimensions are masked out of every loss). QSA (``vq``) comes with VQ-CD.
"""

from __future__ import annotations

import numpy as np

from corl_bench.errors import UsageError
from corl_bench.sequences import SequenceSpec, TaskSpec


class Alignment:
    name = "base"

    def __init__(self, sequence: SequenceSpec, config: dict):
        self.sequence = sequence
        self.config = config

    @property
    def obs_dim(self) -> int:
        raise NotImplementedError

    @property
    def act_dim(self) -> int:
        raise NotImplementedError

    def fit(self, task: TaskSpec, data) -> None:
        """Learn whatever the alignment needs for ``task`` inside that task's phase."""

    def observations(self, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        raise NotImplementedError

    def actions(self, actions: np.ndarray, task_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Aligned action targets and the mask of the dimensions that exist for this task."""
        raise NotImplementedError

    def decode_actions(self, aligned: np.ndarray, task_id: int | None) -> np.ndarray:
        raise NotImplementedError

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Stateless alignments have nothing to restore."""

    def parameters(self) -> int:
        return 0


class NoAlignment(Alignment):
    name = "none"

    def __init__(self, sequence: SequenceSpec, config: dict):
        super().__init__(sequence, config)
        if not sequence.shared_spaces:
            raise UsageError(
                f"alignment 'none' needs one shared space, but {sequence.name} mixes spaces; use 'pad' or 'vq'"
            )

    @property
    def obs_dim(self) -> int:
        return self.sequence.tasks[0].obs_dim

    @property
    def act_dim(self) -> int:
        return self.sequence.tasks[0].act_dim

    def observations(self, observations, task_id):
        return np.asarray(observations, dtype=np.float32)

    def actions(self, actions, task_id):
        actions = np.asarray(actions, dtype=np.float32)
        return actions, np.ones_like(actions)

    def decode_actions(self, aligned, task_id):
        return aligned


class PadAlignment(Alignment):
    name = "pad"

    @property
    def obs_dim(self) -> int:
        return int(self.config.get("obs_width") or self.sequence.max_obs_dim)

    @property
    def act_dim(self) -> int:
        return self.sequence.max_act_dim

    def observations(self, observations, task_id):
        observations = np.asarray(observations, dtype=np.float32)
        width = observations.shape[-1]
        if width > self.obs_dim:
            raise ValueError(f"observation width {width} exceeds the padded width {self.obs_dim}")
        padded = np.zeros((*observations.shape[:-1], self.obs_dim), dtype=np.float32)
        padded[..., :width] = observations
        return padded

    def actions(self, actions, task_id):
        actions = np.asarray(actions, dtype=np.float32)
        width = actions.shape[-1]
        padded = np.zeros((*actions.shape[:-1], self.act_dim), dtype=np.float32)
        mask = np.zeros_like(padded)
        padded[..., :width] = actions
        mask[..., :width] = 1.0
        return padded, mask

    def decode_actions(self, aligned, task_id):
        if task_id is None:  # task-agnostic: the evaluator uses the env's own leading slice
            return aligned
        return aligned[..., : self.sequence.tasks[task_id].act_dim]


ALIGNMENTS = {"none": NoAlignment, "pad": PadAlignment}
