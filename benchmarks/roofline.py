"""The roofline cases: every learner's update and action generation, with its FLOPs.

Each case builds one call as the harness runs it (an update: loss, backward, optimizer
step and EMA bookkeeping; an action generation: one batched ``predict`` / ``sample``) at
the size the quick preset trains (and the paper size for the diffuser), with d4rl-m's
padded shapes (17 state, 6 action dims, 3 tasks).

``flops(call)``: the matrix FLOPs of one call by ``torch.utils.flop_counter.FlopCounterMode``
(matrix products, convolutions, attention; elementwise work is not counted, so the
achieved rate is that of the matrix work, the part a core's matmul rate bounds).
``matmul_rate()``: the same core's fp32 rate on 512 x 512 matrix products, the ceiling the
ratio is taken against. Used by ``test_bench_roofline.py`` and ``scripts/roofline_table.py``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch
from calls import ACT, OBS, TASKS, diffuser_batch, diffuser_learner, diffuser_update, update_call
from torch.utils.flop_counter import FlopCounterMode

ENVS = 10
MATMUL_SIZE = 512


def _config(name: str) -> dict:
    from corl_bench.config import resolve_config
    from corl_bench.sequences import get_sequence

    return resolve_config(name, get_sequence("d4rl-m"), "quick")


def _optimizer_step(parameters, loss_fn: Callable[[], torch.Tensor], lr: float = 1e-3, after=None):
    from corl_bench.methods.optim import adam

    params = [p for p in parameters if p.requires_grad]
    return update_call(adam(params, lr=lr), loss_fn, after)


# --------------------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------------------
def _bc(part: str):
    from corl_bench.methods.learners.bc import BCLearner

    config = _config("finetune")["learner"]
    torch.manual_seed(0)
    learner = BCLearner(OBS, ACT, TASKS, config)
    if part == "act":
        learner.eval()
        observations = torch.randn(ENVS, OBS)
        task = torch.zeros(ENVS, dtype=torch.long)
        return lambda: learner.predict(observations, task)
    rows = int(config["batch_size"])
    batch = {
        "observations": torch.randn(rows, OBS),
        "actions": torch.rand(rows, ACT) * 2 - 1,
        "action_mask": torch.ones(rows, ACT),
        "task": torch.zeros(rows, dtype=torch.long),
    }
    return _optimizer_step(learner.parameters(), lambda: learner.loss(batch), float(config["lr"]))


def diffuser_call(learner, part: str, envs: int = ENVS):
    """One diffuser update (batch 32) or one action generation for ``envs`` envs."""
    if part == "act":
        learner.eval()
        observations = torch.rand(envs, OBS) * 2 - 1
        generator = torch.Generator().manual_seed(0)
        return lambda: learner.predict(observations, generator=generator)
    learner.train()
    return diffuser_update(learner, diffuser_batch(int(learner.config["horizon"])))


def _diffuser(size: str):
    return lambda part: diffuser_call(diffuser_learner(size), part)


def _dt(part: str, envs: int = ENVS, **learner):
    """l2m's Decision Transformer as the quick preset trains it on d4rl-m (its card's quick
    learner settings and batch, the sequence's padded widths, ``learner`` keys on top);
    acting for ``envs`` envs."""
    from corl_bench.methods.learners.dt import DecisionTransformerLearner

    config = {**_config("l2m")["learner"], **learner}
    context = int(config["context"])
    torch.manual_seed(0)
    learner = DecisionTransformerLearner(OBS, ACT, TASKS, config)
    rows = envs if part == "act" else int(config["batch_size"])
    g = torch.Generator().manual_seed(0)
    segment = {
        "observations": torch.randn(rows, context, OBS, generator=g),
        "actions": torch.rand(rows, context, ACT, generator=g) * 2 - 1,
        "action_mask": torch.ones(rows, context, ACT),
        "rewards": torch.rand(rows, context, generator=g),
        "returns_to_go": torch.rand(rows, context, generator=g) * 1000,
        "timesteps": torch.arange(context).repeat(rows, 1),
        "mask": torch.ones(rows, context, dtype=torch.bool),
        "task": torch.zeros(rows, dtype=torch.long),
    }
    if part == "act":
        learner.eval()
        return lambda: learner.predict_segment(segment)
    return _optimizer_step(learner.parameters(), lambda: learner.loss(segment), float(config["lr"]))


def _generator(which: str):
    def build(part: str):
        from corl_bench.methods.generators import DiffusionGenerator

        if which == "dgr":
            config = _config("dgr")
            settings, horizon = config["strategy"]["generator"], int(config["learner"]["horizon"])
            args, kwargs, shape = (
                (OBS + 1, TASKS, settings),
                {"horizon": horizon, "network": "unet"},
                (horizon, OBS + 1),
            )
        elif which == "cugro-state":
            settings = _config("cugro")["strategy"]["state_generator"]
        else:  # the agent's behavior model: the learner's behavior settings, lr and batch
            learner = _config("cugro")["learner"]
            settings = {
                **learner["behavior"],
                "lr": learner["lr"],
                "batch_size": learner["batch_size"],
            }
        if which != "dgr":
            dim, cond = (OBS, TASKS) if which == "cugro-state" else (ACT, OBS)
            args, kwargs, shape = (dim, cond, settings), {"network": "mlp"}, (1, dim)
        torch.manual_seed(0)
        generator = DiffusionGenerator(*args, **kwargs)
        rows = int(settings["batch_size"])
        x = torch.randn(rows, *shape)
        condition = torch.randn(rows, generator.condition_dim)
        if part == "act":  # one replay batch generated
            noise = torch.Generator().manual_seed(0)
            return lambda: generator.sample(condition, generator=noise)
        optimizer = generator.make_optimizer()
        return lambda: generator.update(optimizer, x, condition)

    return build


LEARNERS: dict[str, Callable[[str], Callable[[], object]]] = {
    "bc": _bc,
    "diffuser-quick": _diffuser("quick"),
    "diffuser-paper": _diffuser("paper"),
    "dt-quick": _dt,
    "dgr-generator": _generator("dgr"),
    "cugro-state-generator": _generator("cugro-state"),
    "cugro-behavior-generator": _generator("cugro-behavior"),
}
PARTS = ("update", "act")
CASES = [(learner, part) for learner in LEARNERS for part in PARTS]


def build(learner: str, part: str) -> Callable[[], object]:
    """The case's call, after one warm-up call (allocations, optimizer state)."""
    call = LEARNERS[learner](part)
    call()
    return call


# --------------------------------------------------------------------------------------
# measuring
# --------------------------------------------------------------------------------------
def flops(call: Callable[[], object]) -> int:
    """Matrix FLOPs of one call (forward and backward for an update)."""
    counter = FlopCounterMode(display=False)
    with counter:
        call()
    return int(counter.get_total_flops())


def seconds(call: Callable[[], object], repeat: int = 1) -> float:
    """CPU seconds of the calling thread per call (torch runs on this one thread): on a shared
    machine, the time the thread waits for a core is left out."""
    started = time.thread_time()
    for _ in range(repeat):
        call()
    return (time.thread_time() - started) / repeat


def matmul_call(size: int = MATMUL_SIZE) -> tuple[Callable[[], object], int]:
    """One fp32 ``size`` x ``size`` matrix product and its FLOPs (2 n^3)."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(size, size, generator=g), torch.randn(size, size, generator=g)
    out = torch.empty(size, size)
    return (lambda: torch.mm(a, b, out=out)), 2 * size**3


def matmul_rate(rounds: int = 20, repeat: int = 5) -> float:
    """The median fp32 512 x 512 matmul rate, FLOP/s."""
    call, work = matmul_call()
    call()
    return work / statistics.median(seconds(call, repeat) for _ in range(rounds))
