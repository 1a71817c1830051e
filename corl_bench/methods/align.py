"""State/action alignment: how tasks with different spaces share one learner.

``none`` needs one shared space; ``pad`` zero-pads states to the widest observation and
actions to the widest action (the task's own leading slice is used at act time, and the
padded action dimensions are masked out of every loss). QSA (``vq``) comes with VQ-CD.
"""

from __future__ import annotations

import numpy as np
import torch

from corl_bench.data.normalize import GaussianNormalizer
from corl_bench.errors import UsageError
from corl_bench.methods.registry import register_alignment
from corl_bench.methods.vq import CODEBOOK_INITS
from corl_bench.sequences import SequenceSpec, TaskSpec

# what QSA hands the planner: the quantized codes or the encoder's continuous output
STATE_CODES = ("quantized", "encoded")
NORMALIZE_MODES = {
    False: None,
    True: "per_task",
    "per_task": "per_task",
    "first_task": "first_task",
}


def _normalize_mode(value) -> str | None:
    """``alignment.normalize``: false (raw states), true / per_task (each task's own
    statistics; the method then needs the task id at evaluation) or first_task."""
    try:
        return NORMALIZE_MODES[value]
    except (KeyError, TypeError):
        raise UsageError(
            f"alignment.normalize must be one of false, true, per_task, first_task, got {value!r}"
        ) from None


def _position(task: TaskSpec, data) -> int:
    """Where ``task`` is within the handle (a multitask handle holds every task)."""
    return data.task_indices.index(task.index)


class Alignment:
    name = "alignment"  # set by @register_alignment
    # card keys of this alignment that take one of a few values (checked as Learner.choices)
    choices: dict[str, tuple] = {}

    def __init__(self, sequence: SequenceSpec, config: dict):
        self.sequence = sequence
        self.config = config
        self.normalize = _normalize_mode(config.get("normalize", False))
        self.normalizers: dict[int, GaussianNormalizer] = {}

    @property
    def needs_task_id(self) -> bool:
        """Per-task statistics are picked by the task id at evaluation."""
        return self.normalize == "per_task"

    def _fit_normalizer(self, task: TaskSpec, data) -> None:
        """Observation statistics from the task's own data, in its phase: every task's
        (``normalize: true``), or only the first task's, kept for all (``first_task``)."""
        if self.normalize is None or (self.normalize == "first_task" and self.normalizers):
            return
        self.normalizers[task.index] = GaussianNormalizer.fit(
            data.arrays(_position(task, data))["observations"]
        )

    def _normalized(self, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        observations = np.asarray(observations, dtype=np.float32)
        if self.normalize == "first_task" and self.normalizers:
            # the first task's statistics for every task, with or without its id, on the
            # leading dimensions they cover (a wider task's extra dimensions stay raw)
            first = self.normalizers[min(self.normalizers)]
            width = min(observations.shape[-1], first.mean.shape[-1])
            out = observations.copy()
            out[..., :width] = (observations[..., :width] - first.mean[:width]) / first.std[:width]
            return out
        normalizer = self.normalizers.get(task_id) if task_id is not None else None
        return normalizer.normalize(observations) if normalizer is not None else observations

    @property
    def obs_dim(self) -> int:
        raise NotImplementedError

    @property
    def act_dim(self) -> int:
        raise NotImplementedError

    def fit(self, task: TaskSpec, data) -> None:
        """Learn whatever the alignment needs for ``task`` inside that task's phase."""
        self._fit_normalizer(task, data)

    def observations(self, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        raise NotImplementedError

    def actions(self, actions: np.ndarray, task_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Aligned action targets and the mask of the dimensions that exist for this task."""
        raise NotImplementedError

    def decode_actions(self, aligned: np.ndarray, task_id: int | None) -> np.ndarray:
        raise NotImplementedError

    def observation_mask(self, task_id: int) -> np.ndarray:
        """The aligned observation dimensions that carry task ``task_id``'s state (generated
        states are projected onto them)."""
        return np.ones(self.obs_dim, dtype=np.float32)

    def state_dict(self) -> dict:
        return {"normalizers": {k: n.state_dict() for k, n in self.normalizers.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.normalizers = {
            k: GaussianNormalizer.from_state(v) for k, v in state.get("normalizers", {}).items()
        }

    def parameters(self) -> int:
        return 0


@register_alignment("none")
class NoAlignment(Alignment):
    def __init__(self, sequence: SequenceSpec, config: dict):
        super().__init__(sequence, config)
        if not sequence.shared_spaces:
            raise UsageError(
                f"alignment 'none' needs one shared space, but {sequence.name} mixes spaces; "
                "use 'pad' or 'vq'"
            )

    @property
    def obs_dim(self) -> int:
        return self.sequence.tasks[0].obs_dim

    @property
    def act_dim(self) -> int:
        return self.sequence.tasks[0].act_dim

    def observations(self, observations, task_id):
        return self._normalized(observations, task_id)

    def actions(self, actions, task_id):
        actions = np.asarray(actions, dtype=np.float32)
        return actions, np.ones_like(actions)

    def decode_actions(self, aligned, task_id):
        return aligned


@register_alignment("pad")
class PadAlignment(Alignment):
    @property
    def obs_dim(self) -> int:
        return int(self.config.get("obs_width") or self.sequence.max_obs_dim)

    @property
    def act_dim(self) -> int:
        return self.sequence.max_act_dim

    def observations(self, observations, task_id):
        observations = self._normalized(observations, task_id)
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

    def observation_mask(self, task_id: int) -> np.ndarray:
        mask = np.zeros(self.obs_dim, dtype=np.float32)
        mask[: self.sequence.tasks[task_id].obs_dim] = 1.0
        return mask

    def decode_actions(self, aligned, task_id):
        if task_id is None:  # task-agnostic: the evaluator uses the env's own leading slice
            return aligned
        return aligned[..., : self.sequence.tasks[task_id].act_dim]


@register_alignment("vq")
class QSAAlignment(Alignment):
    """VQ-CD's quantized spaces alignment (QSA), registered as ``vq``: per-task VQ encoders
    (``methods/vq.py``'s ``QSA`` model) map every task's states and actions to shared latent
    spaces; trained inside the task's phase on its data only.

    With ``standardize_states`` (the cards' default) the state latents are standardized per
    task and latent dimension with statistics of the task's own encoded states, fitted right
    after its QSA in its phase: the planner then diffuses unit-variance states, as it does
    without alignment. Without it they are divided by the codebook norm bound rho (values in
    [-1, 1]). Action latents are always divided by rho (they are regression targets in
    [-1, 1], which the learners clip to)."""

    choices = {"aligned_states": STATE_CODES, "codebook_init": CODEBOOK_INITS}

    def __init__(self, sequence: SequenceSpec, config: dict):
        super().__init__(sequence, {"normalize": True, **config})
        from corl_bench.methods.vq import DEFAULT_CONFIG, QSA

        self.qsa = QSA.from_config(
            {k: v for k, v in config.items() if k in DEFAULT_CONFIG and k != "steps"}
        )
        self.rho = float(config.get("rho", 3.0))
        self.standardize = bool(config.get("standardize_states", True))
        self.state_code = str(config.get("aligned_states", "quantized"))
        if self.state_code not in STATE_CODES:
            raise UsageError(
                f"alignment.aligned_states must be quantized or encoded, not {self.state_code}"
            )
        self.latent_normalizers: dict[int, GaussianNormalizer] = {}

    @property
    def needs_task_id(self) -> bool:
        return True  # each task has its own encoder

    @property
    def obs_dim(self) -> int:
        return self.qsa.aligned_obs_dim

    @property
    def act_dim(self) -> int:
        return self.qsa.aligned_act_dim

    def fit(self, task: TaskSpec, data) -> None:
        self._fit_normalizer(task, data)
        seed = int(self.config.get("seed", 0)) * 7919 + task.index
        rng = np.random.default_rng(seed)
        position = _position(task, data)

        def sample(batch_size):
            batch = data.sample(batch_size, rng, position)
            return self._normalized(batch["observations"], task.index), batch["actions"]

        steps = int(
            self.config.get("steps")
            or max(
                1, int(self.config["_steps_per_task"] * float(self.config.get("steps_ratio", 0.2)))
            )
        )
        self.last_fit = self.qsa.fit_task(
            task.index, sample, steps=steps, generator=torch.Generator().manual_seed(seed)
        )
        if self.standardize:
            observations = self._normalized(data.arrays(position)["observations"], task.index)
            self.latent_normalizers[task.index] = GaussianNormalizer.fit(
                _numpy(
                    self.qsa.encode_state(
                        task.index, observations, quantize=self.state_code == "quantized"
                    )
                )
            )

    def _fitted(self, task_id: int) -> bool:
        return self.qsa.has_task(task_id) and bool(self.qsa.fitted[task_id])

    def _require(self, task_id: int | None) -> int:
        if task_id is None:
            raise ValueError("QSA needs the task id: each task has its own encoder")
        return int(task_id)

    def observations(self, observations, task_id):
        task_id = self._require(task_id)
        normalized = self._normalized(observations, task_id)
        flat = normalized.reshape(-1, normalized.shape[-1])
        if not self._fitted(task_id):  # unseen task: no encoder yet
            return np.zeros((*normalized.shape[:-1], self.obs_dim), dtype=np.float32)
        latent = _numpy(
            self.qsa.encode_state(task_id, flat, quantize=self.state_code == "quantized")
        )
        latent = (
            self.latent_normalizers[task_id].normalize(latent)
            if self.standardize
            else latent / self.rho
        )
        return latent.reshape(*normalized.shape[:-1], self.obs_dim).astype(np.float32)

    def actions(self, actions, task_id):
        task_id = self._require(task_id)
        latent = _numpy(self.qsa.encode_action(task_id, np.asarray(actions, dtype=np.float32)))
        latent = (latent / self.rho).astype(np.float32)
        return latent, np.ones_like(latent)

    def decode_actions(self, aligned, task_id):
        task_id = self._require(task_id)
        if not self._fitted(task_id):
            return np.zeros((len(aligned), self.sequence.tasks[task_id].act_dim), dtype=np.float32)
        return _numpy(
            self.qsa.decode_action(task_id, np.asarray(aligned, dtype=np.float32) * self.rho)
        )

    def state_dict(self) -> dict:
        latent = {k: n.state_dict() for k, n in self.latent_normalizers.items()}
        return {**super().state_dict(), "qsa": self.qsa.state_dict(), "latent_normalizers": latent}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.qsa.load_state_dict(state["qsa"])
        self.latent_normalizers = {
            k: GaussianNormalizer.from_state(n)
            for k, n in state.get("latent_normalizers", {}).items()
        }

    def parameters(self) -> int:
        return int(self.qsa.parameter_count())


def _numpy(values) -> np.ndarray:
    return values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
