"""The command line: parse, call the library, print. No logic of its own."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from corl_bench.errors import ProtocolViolation, UsageError, unknown_choice


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse's signature
        raise UsageError(message)


def _count(text: str) -> int:
    """A parameter count: 250000, 2.5e5 or 250k / 1.5M."""
    scale = {"k": 1e3, "m": 1e6, "g": 1e9}.get(text[-1:].lower(), 1.0)
    try:
        value = float(text[:-1] if scale != 1.0 else text) * scale
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected a parameter count like 250000, 2.5e5 or 1.5M, got '{text}'"
        ) from err
    if value < 1 or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a positive whole parameter count, got '{text}'")
    return int(value)


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="corl-bench", description="Continual offline RL benchmark harness")
    commands = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    run = commands.add_parser("run", help="train and evaluate methods on a sequence")
    run.add_argument("--methods", required=True, help="comma-separated method names, or 'all'")
    run.add_argument("--seq", required=True, help="sequence name (corl-bench list seqs)")
    run.add_argument("--seeds", default="0", help="comma-separated seeds, e.g. 0,1,2")
    run.add_argument("--preset", default="quick", help="smoke | quick | paper")
    run.add_argument("--device", default="auto", help="auto | cpu | cuda")
    run.add_argument("--out", type=Path, default=None, help="experiment directory")
    run.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value (repeatable), e.g. learner.lr=3e-4",
    )
    run.add_argument(
        "--task-agnostic", action="store_true", help="withhold the task id at evaluation"
    )
    run.add_argument("--tuned", action="store_true", help="use the card's tuned values")
    run.add_argument(
        "--param-budget",
        type=_count,
        default=None,
        metavar="N",
        help="scale each learner's width so every method has about N parameters (e.g. 1e6)",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument(
        "--quiet",
        action="store_true",
        help="no progress lines on a stderr that is not a terminal (logs, batch jobs)",
    )
    run.add_argument(
        "--tracker",
        default=None,
        help="tensorboard | mlflow: also record the curves there "
        "(an optional extra; local files under --out)",
    )
    run.add_argument(
        "--resume",
        action="store_true",
        help="keep finished jobs, continue interrupted ones from their last finished task",
    )
    run.add_argument("--force", action="store_true", help="replace the results already in --out")
    run.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="run up to N jobs at once (local processes); the set-up builds N datasets at once",
    )
    run.add_argument("--executor", default="local", help="local | ray")
    run.add_argument(
        "--address", default=None, help="with --executor ray: the cluster (e.g. auto, HOST:6379)"
    )

    report = commands.add_parser("report", help="tables and plots for an experiment")
    report.add_argument("experiment", type=Path)
    report.add_argument("--out", type=Path, default=None)
    report.add_argument(
        "--format",
        dest="formats",
        default="md,csv",
        help="md | csv | html, comma-separated (default md,csv); figures are always written",
    )
    report.add_argument(
        "--compare",
        default=None,
        help="method whose probability of improvement over each other is shown "
        "(default: the best continual method by AP)",
    )
    report.add_argument(
        "--reps", type=int, default=None, help="bootstrap replicates (default 2000)"
    )
    report.add_argument(
        "--ci-seed", type=int, default=0, help="seed of the bootstrap (same seed, same CIs)"
    )

    page = commands.add_parser(
        "page", help="a generated results page (Markdown + PNGs) for one sequence"
    )
    page.add_argument("experiments", type=Path, nargs="+", metavar="EXPERIMENT")
    page.add_argument(
        "--out", type=Path, required=True, help="the page, e.g. results/d4rl-m-quick.md"
    )
    page.add_argument(
        "--export-runs",
        type=Path,
        default=None,
        metavar="DIR",
        help="first copy the runs' text records (no checkpoints) to DIR, then write the page from "
        "that copy, e.g. results/d4rl-m-quick/runs",
    )
    page.add_argument(
        "--max-export-mb", type=float, default=5.0, help="refuse an export larger than this (MB)"
    )
    page.add_argument("--seq", default=None, help="the sequence, when the runs hold several")
    page.add_argument(
        "--claims", type=Path, default=None, help="claims file (default results/claims.yaml)"
    )
    page.add_argument("--no-claims", action="store_true", help="no claims table")
    page.add_argument(
        "--jobs", type=int, default=2, metavar="N", help="workers of the makespan shown (default 2)"
    )
    page.add_argument("--reps", type=int, default=None, help="bootstrap replicates (default 2000)")
    page.add_argument(
        "--ci-seed", type=int, default=0, help="seed of the bootstrap (same seed, same CIs)"
    )

    listing = commands.add_parser("list", help="list methods or sequences")
    listing.add_argument("what", help="methods | seqs")

    pretrain = commands.add_parser("pretrain", help="pre-train a method's backbone (L2M)")
    pretrain.add_argument("--method", required=True)
    pretrain.add_argument(
        "--on",
        dest="source",
        required=True,
        help=(
            "mt40 | d4rl-disjoint-levels | d4rl-levels:L1,L2 "
            "(refused where it shares a behaviour policy with --seq)"
        ),
    )
    pretrain.add_argument(
        "--seq", required=True, help="the sequence the backbone is for (its widths)"
    )
    pretrain.add_argument("--preset", default="quick")
    pretrain.add_argument(
        "--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE"
    )
    pretrain.add_argument(
        "--limit", type=int, default=None, help="use only the first N pre-training tasks"
    )
    pretrain.add_argument(
        "--jobs", type=int, default=1, metavar="N", help="build up to N missing datasets at once"
    )
    pretrain.add_argument("--no-progress", action="store_true")
    pretrain.add_argument(
        "--quiet",
        action="store_true",
        help="no progress lines on a stderr that is not a terminal (logs, batch jobs)",
    )

    tune = commands.add_parser("tune", help="Optuna tuning of a method's search space")
    tune.add_argument("--method", default=None)
    tune.add_argument(
        "--all-baselines", action="store_true", help="every continual method with a search space"
    )
    tune.add_argument(
        "--methods",
        default=None,
        help="A,B,...: some of --all-baselines' methods on its one budget and record",
    )
    tune.add_argument("--seq", required=True)
    tune.add_argument("--trials", type=int, required=True)
    tune.add_argument("--preset", default="smoke")
    tune.add_argument("--seed", type=int, default=0)
    tune.add_argument(
        "--tuning-seeds", type=int, default=1, help="run seeds per trial (disjoint from evaluation)"
    )
    tune.add_argument("--forgetting-penalty", type=float, default=0.0)
    tune.add_argument(
        "--storage", default=None, help="Optuna RDB URL (default: a journal under results/tuning/)"
    )
    tune.add_argument("--study", default=None)
    tune.add_argument(
        "--workers",
        type=int,
        default=1,
        help="local worker processes on the one study (journal or PostgreSQL storage)",
    )
    tune.add_argument(
        "--param-budget",
        type=_count,
        default=None,
        metavar="N",
        help="tune at a matched parameter count (as run --param-budget)",
    )
    tune.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting every trial runs with, recorded with the budget (e.g. a per-trial "
        "run.steps_per_task); a key of the search space cannot be fixed",
    )
    tune.add_argument("--export", action="store_true", help="write the best values into the card")
    tune.add_argument("--no-progress", action="store_true")

    show = commands.add_parser("show", help="show a method's card")
    show.add_argument("what", help="method")
    show.add_argument("name")

    data = commands.add_parser("data", help="offline datasets")
    data_commands = data.add_subparsers(dest="data_command", parser_class=_Parser, metavar="ACTION")
    build = data_commands.add_parser("build", help="build a sequence's datasets")
    build.add_argument("--seq", required=True)
    build.add_argument("--quality", default=None, help="expert | medium | mixed (CW)")
    build.add_argument("--preset", default="quick", help="sets the episodes per task")
    build.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per task, Meta-World (overrides the preset)",
    )
    build.add_argument(
        "--transitions",
        type=int,
        default=None,
        help="transitions per task, MuJoCo (overrides the preset)",
    )
    build.add_argument("--force", action="store_true", help="rebuild even if present")
    build.add_argument(
        "--jobs", type=int, default=1, metavar="N", help="build up to N datasets at once"
    )
    build.add_argument("--no-progress", action="store_true", help="no progress bars")
    build.add_argument(
        "--quiet",
        action="store_true",
        help="no progress lines on a stderr that is not a terminal (logs, batch jobs)",
    )
    train = data_commands.add_parser(
        "train-behavior", help="train (or resume) a SAC behavior policy"
    )
    train.add_argument(
        "env", help="Hopper-v5 | Walker2d-v5 | HalfCheetah-v5 | AntDirGoalConditioned-v0"
    )
    train.add_argument(
        "--steps", type=int, required=True, help="total env steps (resumes if begun)"
    )
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--snapshot-every", type=int, default=10_000)
    train.add_argument(
        "--work-dir", type=Path, default=None, help="default: $CORL_BENCH_DATA/behavior/ENV"
    )
    export = data_commands.add_parser(
        "export-behavior", help="ship a run's snapshots to datasets/behavior/"
    )
    export.add_argument("env")
    export.add_argument("--work-dir", type=Path, default=None)
    measure = data_commands.add_parser(
        "measure-references", help="reference returns: random actions, and the shipped expert"
    )
    measure.add_argument(
        "env", help="Hopper-v5 | Walker2d-v5 | HalfCheetah-v5 | corl_bench/AntDir-v0 (per goal)"
    )
    measure.add_argument("--episodes", type=int, default=100, help="random-action episodes")
    replay = data_commands.add_parser(
        "replay-check", help="compare rebuilt replay levels with the SAC run's real buffer"
    )
    replay.add_argument("env", help="Hopper-v5 | Walker2d-v5 | HalfCheetah-v5")
    replay.add_argument(
        "--work-dir", type=Path, default=None, help="default: $CORL_BENCH_DATA/behavior/ENV"
    )
    replay.add_argument(
        "--transitions", type=int, default=100_000, help="size of each rebuilt level"
    )
    replay.add_argument("--out", type=Path, default=Path("datasets/figures"))
    data_commands.add_parser("list", help="datasets in the local store")
    info = data_commands.add_parser("info", help="metadata of one dataset")
    info.add_argument("dataset")
    verify = data_commands.add_parser("verify", help="check checksums and readability")
    verify.add_argument("dataset", nargs="?", default=None, help="one dataset id (default: all)")
    return parser


def _progress(args) -> bool:
    """Progress bars on an interactive terminal only (logs and CI stay readable)."""
    return not getattr(args, "no_progress", False) and sys.stderr.isatty()


def _log_lines(args) -> bool:
    """Plain progress lines where no bar shows (stderr not a terminal), unless --quiet."""
    return not getattr(args, "quiet", False) and not sys.stderr.isatty()


def _cmd_run(args) -> int:
    from corl_bench.executors import make_executor
    from corl_bench.experiment import (
        check_output,
        describe_failure,
        execute,
        parse_seeds,
        plan_experiment,
    )
    from corl_bench.flags import parse_list

    if args.resume and args.out is None:
        raise UsageError("--resume needs the --out directory of the run to continue")
    executor = make_executor(args.executor, args.jobs, args.address)
    from corl_bench.tracking import check_tracker

    check_tracker(args.tracker)
    if args.out is not None:  # before planning, which may take a while
        check_output(args.out, args.resume, args.force)
    plan = plan_experiment(
        parse_list(args.methods, "methods"),
        args.seq,
        parse_seeds(args.seeds),
        args.preset,
        args.assignments,
        args.out,
        args.device,
        args.task_agnostic,
        args.tuned,
        args.param_budget,
    )
    outcomes = execute(
        plan,
        progress=_progress(args),
        resume=args.resume,
        executor=executor,
        force=args.force,
        log_lines=_log_lines(args),
        tracker=args.tracker,
    )
    failed = [o for o in outcomes if o.status != "finished"]
    for outcome in outcomes:
        if outcome in failed:
            continue
        detail = (
            f"({outcome.reason})"
            if outcome.reason
            else f"{outcome.timings.get('wall_time_s', 0):.1f}s"
        )
        print(f"{outcome.method:>12} seed{outcome.seed}: {outcome.status} {detail}")
    print(f"results: {plan.out}")
    if failed:
        print(f"{len(failed)} of {len(outcomes)} jobs failed:")
        for outcome in failed:
            print(
                f"{outcome.method:>12} seed{outcome.seed}: failed: "
                f"{describe_failure(outcome.timings.get('failure', {'reason': outcome.reason}))}"
            )
    return 1 if failed else 0


def _cmd_report(args) -> int:
    """Exit 0: every run directory is in the tables or a listed failed job; 1: some run
    directories could not be read or are incomplete (listed above the tables, the rest
    reported); 2: a usage error (no experiment, no readable run, a bad flag)."""
    from corl_bench.experiment import describe_failure, failed_jobs
    from corl_bench.report import write_report
    from corl_bench.results import read_experiment

    if not args.experiment.is_dir():
        raise UsageError(f"no experiment directory {args.experiment}")
    failed = failed_jobs(args.experiment)
    if failed:  # first, so that they show even when no job finished
        print(f"failed jobs ({len(failed)}), not in the tables:")
        for entry in failed:
            job = f"{entry['sequence']}/{entry['method']}/seed{entry['seed']}"
            print(f"  {job}: {describe_failure(entry)}")
    damaged = read_experiment(args.experiment).damaged
    if damaged:
        print(f"skipped run directories ({len(damaged)}), not in the tables:")
        for entry in damaged:
            print(f"  {entry['where']}: {entry['reason']}")
    written = write_report(
        args.experiment,
        args.out,
        args.formats,
        compare=args.compare,
        reps=args.reps,
        seed=args.ci_seed,
    )
    print(written["text"])
    for path in written["files"]:
        print(f"wrote {path}")
    return 1 if damaged else 0


def _cmd_page(args) -> int:
    from corl_bench.report.page import DEFAULT_CLAIMS, export_runs, write_page

    if args.no_claims and args.claims is not None:
        raise UsageError("--claims and --no-claims exclude each other")
    if args.max_export_mb <= 0:
        raise UsageError(f"--max-export-mb must be positive, got {args.max_export_mb}")
    experiments = args.experiments
    if args.export_runs is not None:
        experiments = export_runs(experiments, args.export_runs, int(args.max_export_mb * 1e6))
        for path in experiments:
            print(f"exported {path}")
    claims = None if args.no_claims else (args.claims or DEFAULT_CLAIMS)
    written = write_page(
        experiments, args.out, claims, args.jobs, args.reps, args.ci_seed, args.seq
    )
    for path in written["files"]:
        print(f"wrote {path}")
    return 0


def _cmd_list(args) -> int:
    if args.what == "methods":
        from corl_bench.methods.catalog import describe, method_names

        rows = [describe(name) for name in method_names()]
        width = max(len(r["name"]) for r in rows) + 2
        print(
            f"{'method':<{width}}{'alignment':<11}{'learner':<10}{'strategy':<16}{'kind':<11}description"
        )
        for d in rows:
            kind = "reference" if d["reference"] else "continual"
            print(
                f"{d['name']:<{width}}{d['alignment']:<11}{d['learner']:<10}{d['strategy']:<16}{kind:<11}"
                f"{d['description']}"
            )
    elif args.what in ("seqs", "sequences"):
        from corl_bench.data.builders import missing_inputs
        from corl_bench.sequences import get_sequence, sequence_names

        for name in sequence_names():
            seq = get_sequence(name)
            lacking = missing_inputs(seq)
            print(f"{name:<26}{len(seq.tasks):>3} tasks  {seq.description}")
            if lacking:
                print(f"{'':<26}  pending: {lacking}")
    else:
        raise unknown_choice("list target", args.what, ["methods", "seqs"])
    return 0


def _cmd_show(args) -> int:
    if args.what != "method":
        raise unknown_choice("show target", args.what, ["method"])
    from corl_bench.config import card_text

    print(card_text(args.name), end="")
    return 0


def _cmd_data(args) -> int:
    from corl_bench.data import store

    if args.data_command == "build":
        from corl_bench.data.builders import build_sequence_data
        from corl_bench.presets import get_preset
        from corl_bench.sequences import get_sequence

        sequence = get_sequence(args.seq)
        size = dict(get_preset(args.preset)["run"])
        if args.episodes:
            size["dataset_episodes"] = args.episodes
        if args.transitions:
            size["dataset_transitions"] = args.transitions
        from corl_bench.progress import ProgressLog

        for dataset in build_sequence_data(
            sequence,
            args.quality,
            size,
            force=args.force,
            progress=_progress(args),
            workers=args.jobs,
            log=ProgressLog() if _log_lines(args) else None,
        ):
            meta = store.info(dataset)
            success = (
                "" if meta.get("success_rate") is None else f", success {meta['success_rate']:.2f}"
            )
            print(
                f"{dataset}: {meta['episodes']} episodes, "
                f"{meta['transitions']} transitions{success}, "
                f"return {meta['return_mean']:.1f}"
            )
    elif args.data_command in ("train-behavior", "export-behavior"):
        return _behavior(args)
    elif args.data_command == "measure-references":
        from corl_bench.data.references import measure_env

        if args.episodes <= 0:
            raise UsageError(f"--episodes must be positive, got {args.episodes}")
        if args.env == "corl_bench/AntDir-v0":
            from corl_bench.data.references import measure_antdir

            print(measure_antdir(args.episodes))
        else:
            print(measure_env(args.env, args.episodes))
    elif args.data_command == "replay-check":
        from corl_bench.data.replay_check import check_env
        from corl_bench.paths import cache_root

        if args.transitions <= 0:
            raise UsageError(f"--transitions must be positive, got {args.transitions}")
        work_dir = args.work_dir or cache_root() / "behavior" / args.env
        summary = check_env(
            args.env, work_dir, args.transitions, args.out, progress=_progress(args)
        )
        for level, row in summary["levels"].items():
            real, ours = row["d4rl_definition"], row["rebuilt"]
            print(
                f"{args.env} {level}: buffer {real['mean']:.0f} +- {real['std']:.0f} "
                f"({real['episodes']} ep), rebuilt {ours['mean']:.0f} +- {ours['std']:.0f} "
                f"({ours['episodes']} ep), W1 {row['wasserstein_1']:.0f}"
            )
        print(f"wrote {args.out / (args.env + '-replay.png')} and .json")
    elif args.data_command == "list":
        for meta in store.list_local():
            print(
                f"{meta['dataset_id']:<60} {meta['transitions']:>9} transitions  "
                f"{meta.get('quality', '')}"
            )
    elif args.data_command == "info":
        import json

        print(json.dumps(store.info(args.dataset), indent=2))
    elif args.data_command == "verify":
        targets = store.verify_targets(args.dataset)
        failed = 0
        for dataset in targets:
            problems = store.verify(dataset)
            failed += bool(problems)
            print(f"{dataset}: " + ("ok" if not problems else "FAILED: " + "; ".join(problems)))
        return 1 if failed else 0
    else:
        raise unknown_choice(
            "data action",
            str(args.data_command),
            ["build", "list", "info", "verify", "replay-check", "measure-references"],
        )
    return 0


def _behavior(args) -> int:
    from corl_bench.data.behavior import BEHAVIOR_RECIPES
    from corl_bench.paths import cache_root

    if args.env not in BEHAVIOR_RECIPES:
        raise unknown_choice("behavior env", args.env, list(BEHAVIOR_RECIPES))
    work_dir = args.work_dir or cache_root() / "behavior" / args.env
    if args.data_command == "train-behavior":
        from corl_bench.data.behavior import train_behavior
        from corl_bench.threads import set_torch_threads

        set_torch_threads()  # SAC's 256x256 updates: one thread unless CORL_BENCH_THREADS
        recipe = BEHAVIOR_RECIPES[args.env]
        train_behavior(
            recipe["env_id"],
            args.steps,
            work_dir,
            seed=args.seed,
            snapshot_every=args.snapshot_every,
            progress=True,
            sac_kwargs=recipe.get("sac_kwargs"),
            eval_env_id=recipe.get("eval_env_id"),
            obs_transform=recipe.get("obs_transform"),
            env_kwargs=recipe.get("env_kwargs"),
        )
        print(f"snapshots: {work_dir / 'snapshots'}")
        return 0
    from corl_bench.data.mujoco_builder import export_behavior

    print(f"exported: {export_behavior(work_dir, args.env)}")
    return 0


def _cmd_pretrain(args) -> int:
    from corl_bench.pretraining import pretrain
    from corl_bench.progress import ProgressLog
    from corl_bench.sequences import get_sequence

    path = pretrain(
        args.method,
        args.source,
        get_sequence(args.seq),
        args.preset,
        args.assignments,
        progress=_progress(args),
        limit=args.limit,
        log=ProgressLog() if _log_lines(args) else None,
        workers=args.jobs,
    )
    print(f"backbone: {path}")
    return 0


def _cmd_tune(args) -> int:
    from corl_bench.flags import parse_list
    from corl_bench.tuning import export_tuned, tune, tune_all

    if [bool(args.method), args.all_baselines, args.methods is not None].count(True) != 1:
        raise UsageError(
            "tune needs exactly one of --method NAME, --methods A,B or --all-baselines"
        )
    if args.all_baselines or args.methods is not None:
        if args.study:
            raise UsageError(
                "--study names one study; --all-baselines and --methods name each method's "
                "study themselves"
            )
        results, record = tune_all(
            args.seq,
            args.trials,
            args.preset,
            args.seed,
            args.storage,
            args.tuning_seeds,
            args.forgetting_penalty,
            progress=_progress(args),
            workers=args.workers,
            param_budget=args.param_budget,
            fixed=args.assignments,
            methods=None if args.methods is None else parse_list(args.methods, "methods"),
        )
    else:
        study, where = tune(
            args.method,
            args.seq,
            args.trials,
            args.preset,
            args.seed,
            args.storage,
            args.study,
            args.tuning_seeds,
            args.forgetting_penalty,
            progress=_progress(args),
            fixed=args.assignments,
            workers=args.workers,
            param_budget=args.param_budget,
        )
        results, record = [(args.method, study, where)], None
    for method, study, where in results:
        try:
            best = study.best_trial
        except ValueError:
            print(f"{method}: no completed trial yet ({len(study.trials)} trials in {where})")
            continue
        print(
            f"{method}: best trial {best.number} objective {best.value:.4f} "
            f"params {best.params} ({where})"
        )
        if args.export:
            print(f"exported to {export_tuned(study, where, method, args.seq)}")
    if record is not None:
        print(f"budget and studies recorded in {record}")
    return 0


COMMANDS = {
    "run": _cmd_run,
    "pretrain": _cmd_pretrain,
    "tune": _cmd_tune,
    "report": _cmd_report,
    "page": _cmd_page,
    "list": _cmd_list,
    "show": _cmd_show,
    "data": _cmd_data,
}


def main(argv: list[str] | None = None) -> int:
    try:
        args = _build_parser().parse_args(argv)
        if args.command is None:
            raise UsageError("a command is needed; valid: " + ", ".join(COMMANDS))
        return COMMANDS[args.command](args)
    except UsageError as err:
        print(f"corl-bench: error: {err}", file=sys.stderr)
        return 2
    except ProtocolViolation as err:
        print(f"corl-bench: protocol violation: {err}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("corl-bench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
