"""A method composed of an alignment, a learner and a strategy.

Named methods (the cards in methods/) pick the three parts and their defaults; this class
runs the shared training loop so that the strategy is the only thing that differs.
"""

from __future__ import annotations

import numpy as np
import torch

from corl_bench.errors import NonFiniteLoss
from corl_bench.methods.accel import FastPath
from corl_bench.methods.base import Footprint, Method
from corl_bench.methods.optim import adam, reset_moments
from corl_bench.methods.registry import alignment_class, learner_class, strategy_class
from corl_bench.protocol.guard import TaskData
from corl_bench.sequences import SequenceSpec, TaskSpec

# how a learner's Adam starts a new task: a fresh optimizer, or the same with its moments zeroed
OPTIMIZER_RESETS = ("rebuild", "moments")


class ComposedMethod(Method):
    def __init__(self, sequence: SequenceSpec, config: dict, seed: int, device: str = "cpu"):
        super().__init__(sequence, config, seed, device)
        parts = config["method"]
        self.name = parts["name"]
        alignment_config = {
            **config.get("alignment", {}),
            "seed": seed,
            "_steps_per_task": int(config["run"]["steps_per_task"]),
        }
        self.alignment = alignment_class(parts["alignment"])(sequence, alignment_config)
        self.learner_cls = learner_class(parts["learner"])
        self.learner_config = self.learner_cls.resolve_config(config.get("learner", {}))
        self.strategy = strategy_class(parts["strategy"])(self, config.get("strategy", {}))
        self.needs_all_data = self.strategy.needs_all_data
        self.reference = self.strategy.reference
        self.rng = np.random.default_rng(seed)
        self._history = None  # the histories a "segments" learner acts on, during an evaluation
        self._generators: dict = {}  # task id -> the noise stream of the evaluation under way
        self.optimizer: torch.optim.Optimizer | None = None
        self._task: TaskSpec | None = None
        self._data: TaskData | None = None
        self._steps_per_task = int(config["run"]["steps_per_task"])
        # precision, compilation and pinned copies (off by default: plain fp32 eager)
        self.fast = FastPath(
            device, config["run"].get("precision", "fp32"), config["run"].get("compile", "off")
        )
        self.strategy.setup()
        self.needs_task_id = (
            self.strategy.needs_task_id
            or self.strategy.learner_for(0).needs_task_id
            or self.alignment.needs_task_id
        )

    # building blocks the strategies use ---------------------------------------------
    def new_learner(self, key: int) -> torch.nn.Module:
        """A learner whose initial weights depend only on (seed, key)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed * 1_000_003 + key)
            learner = self.learner_cls(
                self.alignment.obs_dim,
                self.alignment.act_dim,
                len(self.sequence.tasks),
                self.learner_config,
            )
        masks = np.stack(
            [self.alignment.observation_mask(t) for t in range(len(self.sequence.tasks))]
        )
        learner.set_observation_masks(torch.as_tensor(masks, dtype=torch.float32))
        return learner.to(self.device)

    @property
    def batch_size(self) -> int:
        """Rows per learner update (the card's ``learner.batch_size``)."""
        return int(self.learner_config.get("batch_size", 256))

    def reset_optimizer(self, learner: torch.nn.Module) -> None:
        """A fresh Adam for ``learner`` (``learner.optimizer_reset: rebuild``), or, with
        ``moments`` and an optimizer over the same parameters, Adam's moments zeroed and its
        step count kept (Continual World's reset)."""
        mode = self.learner_config.get("optimizer_reset", "rebuild")
        if mode not in OPTIMIZER_RESETS:
            raise ValueError(f"learner.optimizer_reset must be rebuild or moments, not {mode}")
        if mode == "moments" and self.optimizer is not None:
            current = [p for group in self.optimizer.param_groups for p in group["params"]]
            if sorted(id(p) for p in current) == sorted(id(p) for p in learner.parameters()):
                reset_moments(self.optimizer)
                return
        lr = float(self.learner_config.get("lr", 1e-3))
        eps = self.learner_config.get("adam_eps")
        extra = {} if eps is None else {"eps": float(eps)}
        self.optimizer = adam(learner.parameter_groups(lr), lr=lr, **extra)

    def aligned_batch(
        self, data: TaskData, rng: np.random.Generator, batch_size: int, position: int
    ):
        """A training batch in the aligned space: transitions, or state windows for
        sequence learners (``batch_kind = "windows"``)."""
        align = self.alignment
        kind = self.learner_cls.batch_kind
        discount = float(self.learner_config.get("discount", 1.0))
        if kind == "windows":
            raw = data.sample_windows(
                batch_size,
                int(self.learner_config.get("horizon", 8)),
                rng,
                position,
                discount,
                float(self.learner_config.get("termination_penalty", 0.0)),
            )
        elif kind == "segments":
            raw = data.sample_segments(
                batch_size, int(self.learner_config.get("context", 5)), rng, position, discount
            )
        else:
            raw = data.sample(batch_size, rng, position=position)
        task_id = int(raw["task"][0])
        actions, mask = align.actions(raw["actions"], task_id)
        batch = {
            "observations": align.observations(raw["observations"], task_id),
            "actions": actions,
            "action_mask": mask,
            "task": raw["task"],
        }
        if kind == "segments":
            batch["action_mask"] = batch["action_mask"] * raw["mask"][..., None]
            batch.update(
                rewards=raw["rewards"],
                returns_to_go=raw["returns_to_go"],
                timesteps=raw["timesteps"],
                mask=raw["mask"],
            )
        if "window" in raw:
            batch["window"] = align.observations(raw["window"], task_id)
            batch["obs"] = batch["observations"]
            batch["next_obs"] = align.observations(raw["next_observations"], task_id)
            batch["returns"] = raw["returns"]
            # the window's H-1 consecutive pairs for the inverse dynamics: their aligned actions,
            # masked to the task's action dims and to the pairs inside the episode
            pair_actions, pair_mask = align.actions(raw["window_actions"], task_id)
            batch["window_actions"] = pair_actions
            batch["pair_mask"] = pair_mask * raw["valid"][:, :-1, None]
        return {key: self.fast.tensor(value) for key, value in batch.items()}

    # the Method contract -----------------------------------------------------------------
    def begin_task(self, task: TaskSpec, data: TaskData) -> int:
        self._task, self._data = task, data
        # a continual method fits the alignment of its task in the task's phase; a reference
        # that sees all data at once (multitask) fits every task's in its first phase
        if not self.needs_all_data:
            self.alignment.fit(task, data)
        elif task.index == 0:
            for each in data.tasks:
                self.alignment.fit(each, data)
        self.strategy.on_task_start(task, data)
        return self._steps_per_task

    @property
    def gradient_accumulate_every(self) -> int:
        """Batches whose gradients are summed into one optimizer update (the card's
        ``learner.gradient_accumulate_every``; Decision Diffuser and CoD use 2)."""
        value = int(self.learner_config.get("gradient_accumulate_every", 1))
        if value < 1:
            raise ValueError(f"learner.gradient_accumulate_every must be >= 1, not {value}")
        return value

    def train_steps(self, steps: int) -> dict[str, float]:
        """``steps`` optimizer updates, each on ``gradient_accumulate_every`` batches (each
        batch's loss divided by that count before its backward, as DD's trainer does; the
        strategy's penalty once per update). The mean loss stays on the device until the
        end of the call: one host sync per call, where the non-finite check happens (the
        first diverging update is tracked on the device, so its step is still reported)."""
        learner = self.strategy.learner_for(self._task.index)
        learner.train()
        self.fast.compile(learner)
        grad_clip = self.learner_config.get("grad_clip")
        accumulate = self.gradient_accumulate_every
        total = torch.zeros((), device=self.device)
        first_bad = torch.full((), steps + 1, device=self.device, dtype=torch.long)
        for step in range(steps):
            self.optimizer.zero_grad(set_to_none=True)
            update_loss = torch.zeros((), device=self.device)
            for part in range(accumulate):
                batch = self.strategy.batch(self._data, self.rng, self.batch_size)
                with self.fast.autocast():
                    loss = learner.loss(batch)
                loss = loss.float() / accumulate
                if part == 0:
                    loss = loss + self.strategy.penalty(learner)
                loss.backward()
                update_loss = update_loss + loss.detach()
            self.strategy.after_backward(learner)
            learner.clip_gradients(grad_clip)
            self.optimizer.step()
            learner.after_step()  # the diffuser's EMA
            self.strategy.after_step(learner)
            total = total + update_loss
            first_bad = torch.where(
                torch.isfinite(update_loss) | (first_bad <= steps),
                first_bad,
                torch.full_like(first_bad, step + 1),
            )
        total = float(total)
        if not np.isfinite(total):
            raise NonFiniteLoss(
                f"loss became {total} while training {self._task.name}", step=int(first_bad)
            )
        return {"loss": total / max(steps, 1)}

    def end_task(self) -> None:
        for learner in self.strategy.learners():
            learner.end_phase()  # the diffuser freezes the clip ranges trained so far
        self.strategy.on_task_end(self._task, self._data)
        self._data = None  # the handle is revoked by the driver; drop our reference too

    # evaluation-time context for learners that act on histories (batch_kind "segments")
    def begin_episodes(self, count: int, task_id: int | None) -> None:
        # sampling learners (diffusion planners) draw from one generator per evaluation, seeded
        # by (seed, task): fresh noise at every env step, the same stream every time this task
        # is evaluated, whatever was evaluated before
        self._generators[task_id] = self._noise_stream(task_id)
        if self.learner_cls.batch_kind == "segments":
            from corl_bench.methods.history import EpisodeHistory

            target = self.learner_config.get("target_return", 1.0)
            if isinstance(target, dict):  # per task; without the task id the learner supplies it
                target = (
                    target.get(self.sequence.tasks[task_id].name, 1.0)
                    if task_id is not None
                    else None
                )
            self._history = EpisodeHistory(
                count,
                int(self.learner_config.get("context", 5)),
                self.alignment.obs_dim,
                self.alignment.act_dim,
                None if target is None else float(target),
            )

    def end_episodes(self) -> None:
        self._generators.clear()  # acting outside an evaluation starts from the seeded stream again

    def _noise_stream(self, task_id: int | None) -> torch.Generator:
        return torch.Generator(device=self.device).manual_seed(self.seed * 1009 + (task_id or 0))

    def observe(self, rewards: np.ndarray, restarted: np.ndarray) -> None:
        if self._history is not None:
            self._history.observe(rewards, restarted)

    @torch.no_grad()
    def act(self, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        learner = self.strategy.learner_for(task_id)
        if learner.training:  # once per evaluation, not per step (eval() walks every module)
            learner.eval()
        if self._history is not None:
            return self._act_on_history(learner, observations, task_id)
        self.fast.compile(learner)
        aligned = self.fast.tensor(self.alignment.observations(observations, task_id))
        task = None
        if (
            task_id is not None
        ):  # task-aware: a learner may use it (conditioning, a diffuser's per-task clip range)
            task = torch.full(
                (aligned.shape[0],), int(task_id), dtype=torch.long, device=self.device
            )
        with self.fast.autocast():
            actions = learner.predict(aligned, task, generator=self._stream(task_id))
        actions = actions.float().cpu().numpy()
        return self.alignment.decode_actions(actions, task_id)

    def _stream(self, task_id: int | None) -> torch.Generator:
        """The task's stream of the evaluation under way; acting outside an evaluation: the
        stream an evaluation starts with."""
        generator = self._generators.get(task_id)
        return generator if generator is not None else self._noise_stream(task_id)

    @property
    def acts_on_tasks(self) -> bool:
        """Whether ``act_tasks`` may serve several tasks in one learner call: one network for
        every task (``Strategy.shared_network``) and no per-episode history."""
        return bool(self.strategy.shared_network) and self.learner_cls.batch_kind != "segments"

    @property
    def acts_per_row(self) -> bool:
        """No per-episode history: each row is acted on from its own observation. Not with a
        compiled network (``run.compile``): it is compiled per batch shape (``dynamic=False``),
        and the running rows' count changes through an evaluation."""
        return self.learner_cls.batch_kind != "segments" and self.fast.compile_mode == "off"

    @torch.no_grad()
    def act_tasks(self, groups: list[tuple[np.ndarray, int]]) -> list[np.ndarray]:
        """``act`` for several tasks at once: ``groups`` of (raw observations, task id), each
        aligned and decoded in its task's space, one learner call for all rows. A sampling
        learner draws each group's noise from that task's own stream (``RowStreams``), as
        ``act`` would, so each task's actions are those of its own call up to float rounding."""
        from corl_bench.seeding import RowStreams

        if not self.acts_on_tasks:
            raise ValueError(f"{self.name} cannot act on several tasks in one call")
        learner = self.strategy.learner_for(groups[0][1])
        if learner.training:
            learner.eval()
        self.fast.compile(learner)
        aligned = torch.cat(
            [self.fast.tensor(self.alignment.observations(obs, task_id)) for obs, task_id in groups]
        )
        task = torch.cat(
            [torch.full((len(obs),), int(task_id), dtype=torch.long) for obs, task_id in groups]
        )
        streams = RowStreams([(self._stream(task_id), len(obs)) for obs, task_id in groups])
        with self.fast.autocast():
            actions = learner.predict(aligned, task.to(self.device), generator=streams)
        actions = actions.float().cpu().numpy()
        out, start = [], 0
        for obs, task_id in groups:
            out.append(self.alignment.decode_actions(actions[start : start + len(obs)], task_id))
            start += len(obs)
        return out

    def _act_on_history(self, learner, observations: np.ndarray, task_id: int | None) -> np.ndarray:
        history = self._history
        history.push_observation(self.alignment.observations(observations, task_id))
        tensor = self.fast.tensor
        segment = {
            "observations": tensor(history.observations),
            "actions": tensor(history.actions),
            "returns_received": tensor(history.returns_received),
            "rewards": tensor(history.rewards),
            "timesteps": tensor(history.timesteps),
            "mask": tensor(history.mask()),
            "task": torch.full(
                (len(observations),), int(task_id or 0), dtype=torch.long, device=self.device
            ),
        }
        if history.target_return is not None:  # else the learner supplies the target
            segment["returns_to_go"] = tensor(history.returns_to_go)
        self.fast.compile(learner)
        with self.fast.autocast():
            aligned = learner.predict_segment(segment, generator=self._stream(task_id))
        aligned = aligned.float().cpu().numpy()
        history.set_last_action(aligned)
        return self.alignment.decode_actions(aligned, task_id)

    def state_dict(self) -> dict:
        return {
            "strategy": self.strategy.state_dict(),
            "alignment": self.alignment.state_dict(),
            "optimizer": self.optimizer.state_dict() if self.optimizer is not None else None,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        self.strategy.load_state_dict(state["strategy"])
        self.alignment.load_state_dict(state["alignment"])
        self.rng.bit_generator.state = state["rng"]
        if state["optimizer"] is not None:
            if self.optimizer is None:
                self.reset_optimizer(self.strategy.learner_for(0))
            self.optimizer.load_state_dict(state["optimizer"])

    def footprint(self) -> Footprint:
        learners = self.strategy.learners()
        # an EMA copy is the same model again: count the model once
        parameters = sum(
            p.numel()
            for learner in learners
            for name, p in learner.named_parameters()
            if not name.startswith("ema_")
        )
        kept = self.strategy.parameters_kept()
        samples, sample_bytes = self.strategy.retained()
        generators = self.strategy.generators()
        generator_parameters = sum(g.parameter_count() for g in generators)
        return Footprint(
            parameters=parameters + self.alignment.parameters() + kept + generator_parameters,
            trainable_parameters=parameters + self.alignment.parameters() + generator_parameters,
            retained_samples=samples,
            retained_bytes=sample_bytes + sum(g.nbytes() for g in generators),
            models=len(learners) + len(generators),
        )
