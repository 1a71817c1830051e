"""Before/after ratios of the diffuser's speed changes, each pair timed interleaved in one run.

A busy machine's load falls on both sides of a pair alike when their calls alternate, and
each call is timed in CPU time of the calling thread (``time.thread_time``; torch runs on
one thread here), which leaves out the time the thread waits for a core: on a shared
machine the ratio of the medians means something where wall times do not. Pairs:

- ``unet``: the quick learner's update (batch 32) and action generation (``--envs``, 5 by
  default; 10 DDIM steps) with the U-Net's short-input taps trimmed, the weight matrices
  built once per sampling call and the blocks' embedding projections batched, against all
  off (``Conv1d.trim_taps``, ``Conv1d.reuse_weights``, ``TemporalUnet.batch_embeddings``); with
  the roofline fraction of each (the dense convolution's FLOPs over this core's 512 x 512
  fp32 matmul rate, as ``benchmarks/roofline.py``).
- ``masks``: the quick update unmasked, under SWA's masks as vqcd runs them, and with the
  parametrized ``W * M`` multiply SWA used before (``test_bench_diffuser.masked_update``);
  in the EMA's copy phase (``ema_start`` 2000), or with ``--ema-every-update`` after it
  with an EMA step at every update (``ema_start: 0, ema_every: 1``).
- ``eval``: an evaluation of a diffusion policy (ewc at quick, d4rl-m, 5 envs per task,
  episodes cut to 40 steps), one task after the other against all tasks in one batched call
  per env step; CPU seconds per env step (the simulator's included).
- ``dt``: l2m's quick Decision Transformer acting (one ``predict_segment`` for ``--envs``
  envs, d4rl-m's 6 padded action dimensions) with each action dimension decoded from the
  cached keys and values of the context, against the whole context through the blocks
  again for every dimension (``DecisionTransformerLearner.cache_keys``), with the roofline
  fraction of each (the full recomputation's FLOPs over the matmul rate); and its update
  (batch 64) with the exact GELU (``learner.activation: gelu``, L2M's) against GPT-2's
  tanh form (``gelu_new``).

    python benchmarks/scripts/speed_ab.py unet|masks|eval|dt [--rounds 8] [--ema-every-update]
        [--envs N]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import roofline  # noqa: E402


def _interleaved(calls: dict, rounds: int) -> dict[str, float]:
    """Median CPU seconds of each call, the calls alternating round by round."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, (call, context) in calls.items():
            with context():
                started = time.thread_time()
                call()
                times[name].append(time.thread_time() - started)
    return {name: statistics.median(values) for name, values in times.items()}


@contextlib.contextmanager
def _unet_speedups(on: bool):
    from corl_bench.methods.diffusion.temporal import Conv1d, TemporalUnet

    saved = Conv1d.trim_taps, Conv1d.reuse_weights, TemporalUnet.batch_embeddings
    Conv1d.trim_taps = Conv1d.reuse_weights = TemporalUnet.batch_embeddings = on
    try:
        yield
    finally:
        Conv1d.trim_taps, Conv1d.reuse_weights, TemporalUnet.batch_embeddings = saved


def unet(rounds: int, envs: int = 5) -> None:
    calls, work = {}, {}
    for part in ("update", "act"):
        with _unet_speedups(False):  # the FLOPs of the dense computation, the same for both
            call = roofline.diffuser_call(roofline.diffuser_learner("quick"), part, envs=envs)
            call()
            work[part] = roofline.flops(call)
        for on in (False, True):
            calls[f"{part} {'after' if on else 'before'}"] = (
                call,
                lambda on=on: _unet_speedups(on),
            )
    mm, mm_work = roofline.matmul_call()
    calls["matmul 512"] = (mm, contextlib.nullcontext)
    medians = _interleaved(calls, rounds)
    rate = mm_work / medians.pop("matmul 512")
    print(f"fp32 512x512 matmul: {rate / 1e9:.1f} GFLOP/s")
    for part in ("update", "act"):
        before, after = medians[f"{part} before"], medians[f"{part} after"]
        print(
            f"{part:>6}: before {before * 1e3:8.1f} ms "
            f"({work[part] / before / rate:4.0%} of matmul), "
            f"after {after * 1e3:8.1f} ms ({work[part] / after / rate:4.0%}), "
            f"x{before / after:.2f} "
            f"({work[part] / 1e6:.0f} MFLOP dense)"
        )


@contextlib.contextmanager
def _dt_cache(on: bool):
    from corl_bench.methods.learners.dt import DecisionTransformerLearner

    saved = DecisionTransformerLearner.cache_keys
    DecisionTransformerLearner.cache_keys = on
    try:
        yield
    finally:
        DecisionTransformerLearner.cache_keys = saved


def dt(rounds: int, envs: int = 5) -> None:
    call = roofline._dt("act", envs=envs)
    with _dt_cache(False):
        call()
        work = roofline.flops(call)
    calls = {
        f"act {'after' if on else 'before'}": (call, lambda on=on: _dt_cache(on))
        for on in (False, True)
    }
    for activation in ("gelu_new", "gelu"):
        update = roofline._dt("update", activation=activation)
        update()
        calls[f"update {activation}"] = (update, contextlib.nullcontext)
    mm, mm_work = roofline.matmul_call()
    calls["matmul 512"] = (mm, contextlib.nullcontext)
    medians = _interleaved(calls, rounds)
    rate = mm_work / medians.pop("matmul 512")
    before, after = medians["act before"], medians["act after"]
    print(f"fp32 512x512 matmul: {rate / 1e9:.1f} GFLOP/s")
    print(
        f"   act: before {before * 1e3:8.1f} ms ({work / before / rate:4.0%} of matmul), "
        f"after {after * 1e3:8.1f} ms, x{before / after:.2f} "
        f"({work / 1e6:.0f} MFLOP recomputed, {envs} envs)"
    )
    tanh, exact = medians["update gelu_new"], medians["update gelu"]
    print(f"update: gelu_new {tanh * 1e3:8.1f} ms, gelu {exact * 1e3:8.1f} ms, x{tanh / exact:.2f}")


def masks(rounds: int, ema_every_update: bool = False) -> None:
    from calls import DIFFUSER_SIZES, diffuser_batch, diffuser_learner, diffuser_update
    from test_bench_diffuser import masked_update

    calls = {}
    for variant in ("unmasked", "masked", "parametrized"):
        schedule = {"ema_start": 0, "ema_every": 1} if ema_every_update else {}
        learner = diffuser_learner("quick", **schedule)
        batch = diffuser_batch(DIFFUSER_SIZES["quick"]["horizon"])
        after_backward, after = masked_update(learner, variant)
        update = diffuser_update(learner, batch, after, after_backward=after_backward)
        update()
        calls[variant] = (update, contextlib.nullcontext)
    medians = _interleaved(calls, rounds)
    base = medians["unmasked"]
    for variant, seconds in medians.items():
        print(f"{variant:>14}: {seconds * 1e3:8.1f} ms  x{seconds / base:.3f} of unmasked")


def evaluation(rounds: int) -> None:
    import dataclasses

    from corl_bench.config import resolve_config
    from corl_bench.methods.catalog import create_method
    from corl_bench.protocol.evaluator import Evaluator
    from corl_bench.sequences import get_sequence

    full = get_sequence("d4rl-m")
    sequence = dataclasses.replace(
        full, tasks=tuple(dataclasses.replace(t, episode_length=40) for t in full.tasks)
    )
    config = resolve_config("ewc", sequence, "quick")
    method = create_method(config, sequence, 0, "cpu")
    evaluators, calls = {}, {}
    for together in (False, True):
        evaluator = Evaluator(
            sequence, config["run"]["eval_episodes"], config["run"]["num_envs"], 0
        )
        evaluator.together = together
        evaluator.evaluate(method)
        evaluator.env_steps, evaluator.seconds = 0, 0.0
        name = "together" if together else "by_task"
        evaluators[name] = evaluator
        calls[name] = (lambda e=evaluator: e.evaluate(method), contextlib.nullcontext)
    medians = _interleaved(calls, rounds)
    per_step = {name: medians[name] / (e.env_steps / rounds) for name, e in evaluators.items()}
    for name, seconds in per_step.items():
        print(f"{name:>9}: {seconds * 1e3:7.1f} ms per env step ({1 / seconds:.1f} env steps/s)")
    print(f"together: x{per_step['by_task'] / per_step['together']:.2f} per env step")
    for evaluator in evaluators.values():
        evaluator.close()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pair", choices=["unet", "masks", "eval", "dt"])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument(
        "--ema-every-update", action="store_true", help="masks: ema_start 0, ema_every 1"
    )
    parser.add_argument(
        "--envs", type=int, default=5, help="unet, dt: envs of the action generation"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.pair == "masks":
        masks(args.rounds, args.ema_every_update)
    elif args.pair == "unet":
        unet(args.rounds, args.envs)
    elif args.pair == "dt":
        dt(args.rounds, args.envs)
    else:
        evaluation(args.rounds)


if __name__ == "__main__":
    main()
