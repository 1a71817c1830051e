"""Results pages: one generated Markdown page per sequence, with its figures, its claims
table and the cost of its grid, and the runs' text records exported beside it.

``write_page`` reads finished runs only through :func:`corl_bench.results.load_experiment`
and renders with the report's own tables (:mod:`corl_bench.report.document`), statistics
(:mod:`corl_bench.report.aggregate`) and figures (:mod:`corl_bench.report.plots`). Everything
on the page comes from the runs' records (``config.yaml``, ``env.json``, ``compute.json``,
``experiment.json``, the matrices and curves), never from the machine that writes the page,
so the same run directories give the same page and the same PNGs byte for byte: the
bootstrap is seeded, the figures are drawn with matplotlib's default style (no user
``matplotlibrc``), and no clock is read.

``export_runs`` copies each job's text record (:data:`TEXT_RECORDS`, never checkpoints or
logs) into the repository's ``results/`` tree, so that a clone regenerates every page from
them; it refuses a tree of more than ``max_bytes``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections import Counter
from pathlib import Path

from corl_bench.atomic import atomic_write_bytes, atomic_write_text
from corl_bench.errors import UsageError
from corl_bench.paths import PROJECT_ROOT
from corl_bench.results import find_runs, load_experiment

# a job's text record, as the driver writes it; checkpoints/ and log.txt stay behind
TEXT_RECORDS = (
    "config.yaml",
    "env.json",
    "matrix.csv",
    "curves.csv",
    "compute.json",
    "status.json",
)
EXPERIMENT_RECORD = "experiment.json"
DEFAULT_MAX_EXPORT_BYTES = 5_000_000
DEFAULT_CLAIMS = PROJECT_ROOT / "results" / "claims.yaml"
DEFAULT_JOBS = 2
# where a sequence's data comes from, by env family (SequenceSpec's task kinds)
DATA_SOURCES = {
    "mujoco": "datasets regenerated from the shipped SAC behaviour policies on gymnasium's "
    "MuJoCo v5 environments, not the original D4RL files",
    "antdir": "datasets regenerated from the shipped SAC behaviour policies on gymnasium's "
    "MuJoCo v5 Ant, not the original Ant-dir files",
    "metaworld": "datasets rolled out by Meta-World v3's scripted experts with Gaussian action "
    "noise, not the agents' replay buffers L2M trained on",
}
DATA_NOTE = (
    "Ours are on rebuilt data ({sources}) at a CPU "
    "budget, so the comparison with the paper is qualitative: each verdict compares our "
    "methods with each other through their 95% CIs (holds, does not hold, or cannot tell when "
    "the CIs overlap or a method has a single seed, whose CI is a point); the paper's numbers "
    "stand beside ours and are never judged against them."
)


# export ---------------------------------------------------------------------------------
def _job_dirs(experiment: Path) -> list[Path]:
    """Every job directory of an experiment (finished or not)."""
    return sorted(p for p in Path(experiment).glob("*/*/seed*") if p.is_dir())


def export_runs(
    experiments: list[Path], dest: Path, max_bytes: int = DEFAULT_MAX_EXPORT_BYTES
) -> list[Path]:
    """Copy each experiment's ``experiment.json`` and each job's :data:`TEXT_RECORDS` into
    ``dest/<experiment name>/`` (the same layout, so the copy is an experiment the report
    reads); returns the copied experiments.

    An experiment that is already its own copy under ``dest`` (a page's exported run whose
    original folder is gone, beside a new run being added) is kept as it is.

    Refuses (:class:`~corl_bench.errors.UsageError`, nothing written) when the copy would
    exceed ``max_bytes``, when two experiments share a name, when ``dest`` lies inside an
    experiment or an experiment and its copy under ``dest`` nest otherwise, or when an
    earlier copy under ``dest`` holds anything but text records (a checkpoint, a log),
    which this never overwrites. A job's files are replaced wholesale,
    so a re-export after ``--resume`` leaves no stale record.
    """
    experiments = [Path(e) for e in experiments]
    dest = Path(dest)
    names = Counter(e.resolve().name for e in experiments)
    twice = sorted(n for n, count in names.items() if count > 1)
    if twice:
        raise UsageError(f"--export-runs: two experiments are named {', '.join(twice)}; rename one")
    plan: list[tuple[Path, Path]] = []
    kept = [e for e in experiments if (dest / e.resolve().name).resolve() == e.resolve()]
    for experiment in experiments:
        if experiment in kept:
            continue
        if dest.resolve().is_relative_to(experiment.resolve()):
            raise UsageError(f"--export-runs {dest} lies inside the experiment {experiment}")
        target = dest / experiment.resolve().name
        if target.resolve().is_relative_to(
            experiment.resolve()
        ) or experiment.resolve().is_relative_to(target.resolve()):
            raise UsageError(
                f"--export-runs: {experiment} and its copy {target} lie inside each other"
            )
        if (experiment / EXPERIMENT_RECORD).exists():
            plan.append((experiment / EXPERIMENT_RECORD, target / EXPERIMENT_RECORD))
        for job in _job_dirs(experiment):
            relative = job.relative_to(experiment)
            plan += [
                (job / name, target / relative / name)
                for name in TEXT_RECORDS
                if (job / name).is_file()
            ]
    total = sum(source.stat().st_size for source, _ in plan)
    if total > max_bytes:
        raise UsageError(
            f"--export-runs: the runs' text records are {total / 1e6:.1f} MB, more than the "
            f"{max_bytes / 1e6:.1f} MB limit (--max-export-mb raises it)"
        )
    allowed = set(TEXT_RECORDS) | {EXPERIMENT_RECORD}
    experiments_copied = [e for e in experiments if e not in kept]
    for experiment in experiments_copied:
        target = dest / experiment.resolve().name
        if target.exists():
            foreign = sorted(p for p in target.rglob("*") if p.is_file() and p.name not in allowed)
            if foreign:
                raise UsageError(
                    f"--export-runs: {target} holds {foreign[0]}, which is not a run's text record "
                    "(checkpoints and logs are never exported); remove it first"
                )
    for experiment in experiments_copied:
        target = dest / experiment.resolve().name
        if target.exists():
            shutil.rmtree(target)
    for source, target in plan:
        atomic_write_bytes(target, source.read_bytes())
    return [dest / e.resolve().name for e in experiments]


# provenance -----------------------------------------------------------------------------
def _root_of(page: Path) -> Path:
    """The git checkout holding the page (paths on the page are relative to it), else its folder."""
    page = page.resolve()
    for parent in page.parents:
        if (parent / ".git").exists():
            return parent
    return page.parent


def _shown(path: Path, root: Path) -> str:
    path = Path(path).resolve()
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()


def _agreed(values: list, what: str, notes: list[str], fmt=str) -> str:
    """The one value every run recorded, or the values with their run counts when they differ."""
    counts = Counter("not recorded" if v is None else fmt(v) for v in values)
    if len(counts) == 1:
        return next(iter(counts))
    listed = ", ".join(
        f"{value} ({count} run{'s' if count != 1 else ''})"
        for value, count in sorted(counts.items())
    )
    notes.append(f"the runs disagree on the {what}: {listed}")
    return f"varies: {listed}"


def _date(values: list) -> str:
    stamps = sorted(v for v in values if v)
    if not stamps:
        return "not recorded"
    first, last = stamps[0], stamps[-1]
    span = first[:10] if first[:10] == last[:10] else f"{first[:10]} to {last[:10]}"
    unrecorded = len(values) - len(stamps)
    return f"{span} (runs started {first[11:16]} to {last[11:16]} UTC)" + (
        f"; {unrecorded} runs did not record it" if unrecorded else ""
    )


def _data(records, envs: list[dict], notes: list[str]) -> str:
    """Which build of each task's data the runs trained on: the first 12 hex digits of the
    SHA-256 each run's ``env.json`` recorded (``data_sha256``), tasks in the runs' order."""
    builds = [e.get("data_sha256") for e in envs]
    recorded = [b for b in builds if isinstance(b, dict)]
    if not recorded:
        return "not recorded"
    tasks = list(dict.fromkeys(t for r in records for t in (r.config.get("datasets") or {})))
    tasks += sorted({t for b in recorded for t in b} - set(tasks))
    parts = []
    for task in tasks:
        counts = Counter(
            f"`{str(b[task])[:12]}`" if b.get(task) else "no build record"
            for b in recorded
            if task in b
        )
        if len(counts) == 1:
            parts.append(f"{task} {next(iter(counts))}")
            continue
        listed = ", ".join(
            f"{value} ({count} run{'s' if count != 1 else ''})"
            for value, count in sorted(counts.items())
        )
        parts.append(f"{task}: {listed}")
        notes.append(
            f"the runs trained on {len(counts)} builds of {task}'s data ({listed}): each "
            "machine builds its own, and MuJoCo's last-bit differences between CPUs give "
            "other episodes, so runs of different builds compare as draws, not as pairs"
        )
    unrecorded = len(builds) - len(recorded)
    return "; ".join(parts) + (f"; {unrecorded} runs did not record it" if unrecorded else "")


def _machine(env: dict) -> str:
    model = env.get("cpu_model") or env.get("processor") or "unknown CPU"
    text = f"{model}, {env.get('cpu_count', '?')} cores"
    if env.get("gpu"):
        text += f", GPU {env['gpu']}"
    return (
        text + f"; device {env.get('device', '?')}, {env.get('torch_threads', '?')} torch thread(s)"
    )


def _run_command(records, sequence: str, preset: str) -> str:
    """The ``corl-bench run`` line the runs' records say made them (methods and seeds as found)."""
    methods = list(
        dict.fromkeys(
            r.method.removesuffix("-task-agnostic")
            for r in sorted(records, key=lambda r: (r.is_reference, r.method))
        )
    )
    seeds = sorted({r.seed for r in records})
    parts = [
        "corl-bench run",
        f"--methods {','.join(methods)}",
        f"--seq {sequence}",
        f"--preset {preset}",
        f"--seeds {','.join(map(str, seeds))}",
    ]
    provenance = [r.config.get("provenance") or {} for r in records]
    if any(((p.get("tuned") or {}).get("values")) for p in provenance):
        parts.append("--tuned")
    budgets = {(p.get("param_budget") or {}).get("target") for p in provenance} - {None}
    if len(budgets) == 1:
        parts.append(f"--param-budget {int(next(iter(budgets)))}")
    if any(r.method.endswith("-task-agnostic") for r in records):
        parts.append("--task-agnostic")
    sets = [tuple(sorted((p.get("set") or {}).items())) for p in provenance]
    if len(set(sets)) == 1:
        parts += [f"--set {k}={v}" for k, v in sets[0]]
    return " ".join(parts)


def not_run(records) -> list[str]:
    """The (method, seed) cells of the runs' method x seed grid that no record fills, e.g.
    ``["l2m seed2"]``: the jobs the page's command line names but no run finished."""
    methods = sorted({r.method for r in records})
    seeds = sorted({r.seed for r in records})
    have = {(r.method, r.seed) for r in records}
    return [f"{m} seed{s}" for m in methods for s in seeds if (m, s) not in have]


def _stamp(
    records, sequence: str, command: str, notes: list[str], unfinished: list[str] = ()
) -> list[str]:
    """The page's stamp; ``unfinished``: the jobs the runs planned that did not finish
    (``method seed<k>``, as :func:`corl_bench.report.grid.grid_cost` lists them)."""
    envs = [_env(r) for r in records]
    preset = _agreed(
        [(r.config.get("provenance") or {}).get("preset") for r in records], "preset", notes
    )
    commit = _agreed([e.get("git_commit") for e in envs], "git commit", notes, lambda c: f"`{c}`")
    machine = _agreed([_machine(e) if e else None for e in envs], "machine", notes)
    rows = [
        (
            "Command",
            f"`{command}` (from the repository root; regenerates this page and its figures)",
        ),
        (
            "Runs",
            f"{len(records)} finished jobs of `{_run_command(records, sequence, preset)}`"
            + (
                f"; not run: {', '.join(absent)}"
                if (absent := [j for j in not_run(records) if j not in unfinished])
                else ""
            )
            + (f"; planned, not finished: {', '.join(unfinished)}" if unfinished else ""),
        ),
        ("Commit", commit),
        ("Machine", machine),
        ("Data (SHA-256)", _data(records, envs, notes)),
        ("Date", _date([e.get("recorded_utc") for e in envs])),
        ("Preset", preset),
    ]
    return ["| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows), ""]


def _env(record) -> dict:
    path = record.path / "env.json"
    try:
        return json.loads(path.read_text()) if path.exists() else {}
    except ValueError:
        return {}


# figures --------------------------------------------------------------------------------
def _default_style():
    """matplotlib's default style, whatever the user's matplotlibrc: the same figure bytes
    for the same runs (the PNG metadata holds only matplotlib's version, no date)."""
    import matplotlib

    defaults = {k: v for k, v in matplotlib.rcParamsDefault.items() if k != "backend"}
    return matplotlib.rc_context(rc=defaults)


def _figures(records, intervals, sequence: str, figure_dir: Path) -> list[tuple[str, Path]]:
    """The heatmaps (one per method) and the interval chart as PNGs in ``figure_dir``;
    PNGs there that this page no longer draws are removed."""
    from corl_bench.report import aggregate, plots

    figures: list[tuple[str, Path]] = []
    with tempfile.TemporaryDirectory(prefix="corl-page-") as scratch, _default_style():
        scratch = Path(scratch)
        drawn: list[tuple[str, str, list[Path]]] = []
        for (seq, method), runs in aggregate.group_runs(records).items():
            if seq == sequence:
                name = f"{sequence}__{method}__heatmap.png"
                drawn.append(
                    (
                        f"{method}: performance matrix (last, mean over seeds)",
                        name,
                        plots.plot_heatmap(runs, scratch / name),
                    )
                )
        columns = [
            (h, aggregate.column_key(m, k)) for h, m, k in aggregate.INTERVAL_COLUMNS if k == "last"
        ]
        name = f"{sequence}__intervals.png"
        drawn.append(
            (
                "IQM and 95% stratified-bootstrap CIs",
                name,
                plots.plot_intervals(intervals, sequence, columns, scratch / name),
            )
        )
        for caption, name, _ in drawn:
            target = figure_dir / name
            atomic_write_bytes(target, (scratch / name).read_bytes())
            figures.append((caption, target))
    keep = {path.name for _, path in figures}
    for stale in figure_dir.glob("*.png"):
        if stale.name not in keep:
            stale.unlink()
    return figures


# the page -------------------------------------------------------------------------------
def data_note(sequence: str) -> str:
    """The page's sentence on where the sequence's data comes from and what that means for
    comparing with the paper."""
    from corl_bench.errors import UsageError
    from corl_bench.sequences import get_sequence

    try:
        kinds = sorted({task.kind for task in get_sequence(sequence).tasks})
    except UsageError:  # a sequence this checkout no longer knows: the MuJoCo wording
        kinds = ["mujoco"]
    return DATA_NOTE.format(sources="; ".join(DATA_SOURCES.get(k, k) for k in kinds))


def _claims_section(claims_path: Path | None, intervals, sequence: str, root: Path) -> list[str]:
    from corl_bench.report import claims as claims_module
    from corl_bench.report.document import Table, markdown_table

    lines = ["## Claims of the VQ-CD paper", ""]
    if claims_path is None:
        return lines + ["No claims file (`--claims`).", ""]
    claims = claims_module.load_claims(claims_path)
    rows = claims_module.claim_rows(claims, intervals, sequence)
    lines += [data_note(sequence), ""]
    if rows:
        table = Table(
            f"Claims on {sequence}",
            ["Claim", "Metric", "Paper", "Ours: IQM [95% CI]", "Verdict"],
            [[r["claim"], r["metric"], r["paper"], r["ours"], f"**{r['verdict']}**"] for r in rows],
            legend="Sources: "
            + "; ".join(dict.fromkeys(r["source"] for r in rows if r["source"]))
            + f". Declared in `{_shown(claims_path, root)}`; ours from the IQM table below.",
        )
        lines += markdown_table(table)
        unregistered = _unregistered(claims, sequence)
        if unregistered:
            lines += [
                "Not registered in this checkout (`corl-bench list methods`), "
                "so no run can exist yet: " + ", ".join(unregistered) + ".",
                "",
            ]
    else:
        lines += [f"The claims file declares no claim on {sequence}.", ""]
    elsewhere = Counter(c.sequence for c in claims if c.sequence != sequence)
    if elsewhere:
        lines += [
            "Claims on other sequences, on their pages: "
            + ", ".join(f"{seq} ({n})" for seq, n in sorted(elsewhere.items()))
            + ".",
            "",
        ]
    return lines


def _unregistered(claims, sequence: str) -> list[str]:
    from corl_bench.methods.catalog import method_names

    known = set(method_names())
    named = dict.fromkeys(m for c in claims if c.sequence == sequence for m in c.methods)
    return [m for m in named if m not in known]


def _duration(seconds: float) -> str:
    return f"{seconds:,.0f} s ({seconds / 3600:.2f} h)"


def _unfinished(experiments: list[Path], sequence: str, records) -> list[str]:
    """The jobs (``method seed<k>``) some experiment planned on ``sequence`` that no record
    on the page holds: a job another of the page's experiments finished is not unfinished."""
    from corl_bench.report.grid import grid_cost

    have = {f"{r.method} seed{r.seed}" for r in records}
    missing = grid_cost(experiments, sequence=sequence).missing
    return [job for job in dict.fromkeys(missing) if job not in have]


def _cost_section(
    experiments: list[Path],
    sequence: str,
    jobs: int,
    absent: list[str] | None = None,
    unfinished: list[str] = (),
) -> list[str]:
    from corl_bench.report.document import Table, markdown_table
    from corl_bench.report.grid import grid_cost

    cost = grid_cost(experiments, jobs, sequence=sequence)
    lines = ["## Cost of the grid", ""]
    if not cost.jobs:
        return lines + ["No job recorded its wall time.", ""]
    lines += [
        f"{len(cost.jobs)} jobs measured: {_duration(cost.serial_s)} serial; "
        f"`--jobs {jobs}` makespan {_duration(cost.makespan_s)} in plan order, "
        f"{_duration(cost.longest_first_s)} longest first "
        f"(perfect balance {_duration(cost.balanced_s)}). Computed from each job's "
        "`compute.json` wall by `corl_bench.report.grid` "
        "(as `benchmarks/scripts/grid_makespan.py`); setup (data build, pre-training) is left out.",
        "",
    ]
    learners = Table(
        "Walls by learner",
        ["Learner", "Jobs", "Job-hours", "Median wall (s)"],
        [
            [
                learner,
                str(len(walls)),
                f"{sum(walls) / 3600:.3f}",
                f"{sorted(walls)[len(walls) // 2]:.0f}",
            ]
            for learner, walls in cost.by_learner()
        ],
    )
    walls = Table(
        "Job walls (plan order)",
        ["Method", "Seed", "Learner", "Wall (s)"],
        [[j.method, str(j.seed), j.learner, f"{j.wall_s:.1f}"] for j in cost.jobs],
    )
    lines += markdown_table(learners) + markdown_table(walls)
    if unfinished:
        lines += [
            f"Not finished ({len(unfinished)}), not in any table: {', '.join(unfinished)}.",
            "",
        ]
    elif absent:
        lines += [
            "Every job the runs planned finished; no run planned "
            f"{', '.join(absent)} (the grid's empty cells).",
            "",
        ]
    else:
        lines += ["Every planned job finished.", ""]
    return lines


def _command(
    experiments: list[Path],
    page: Path,
    root: Path,
    claims: Path | None,
    jobs: int,
    reps: int | None,
    seed: int,
    sequence: str | None,
) -> str:
    parts = [
        "corl-bench page",
        *(_shown(e, root) for e in experiments),
        f"--out {_shown(page, root)}",
    ]
    if sequence is not None:
        parts.append(f"--seq {sequence}")
    if claims is None:
        parts.append("--no-claims")
    elif Path(claims).resolve() != DEFAULT_CLAIMS.resolve():
        parts.append(f"--claims {_shown(claims, root)}")
    if jobs != DEFAULT_JOBS:
        parts.append(f"--jobs {jobs}")
    if reps is not None:
        parts.append(f"--reps {reps}")
    if seed != 0:
        parts.append(f"--ci-seed {seed}")
    return " ".join(parts)


def write_page(
    experiments: list[Path],
    page: Path,
    claims: Path | None = DEFAULT_CLAIMS,
    jobs: int = DEFAULT_JOBS,
    reps: int | None = None,
    seed: int = 0,
    sequence: str | None = None,
) -> dict:
    """Write the results page ``page`` (Markdown) for the finished runs of ``experiments`` on one
    sequence, and its PNGs under ``page``'s stem (``results/d4rl-m-quick.md`` ->
    ``results/d4rl-m-quick/``). Returns ``{"page": path, "files": [paths]}``.

    The page stamps, once, the command that regenerates it, the runs' ``corl-bench run`` line,
    commit, machine, date and preset (each from the runs' records; where runs disagree the
    stamp and a note say so); then the claims table (``claims``; ``None``: none), the tables
    (mean ± std, own-task and final scores per task, IQM with 95% stratified-bootstrap CIs
    of AP, forgetting, BWT and FWT, probability of improvement, fairness: parameters,
    retained samples, wall time), the heatmaps and the interval chart, the grid's cost (job
    walls and the ``--jobs`` makespan) and the notes (failed jobs included).
    """
    from corl_bench.experiment import describe_failure, failed_jobs
    from corl_bench.report import aggregate, build_summary, document, stats

    experiments = [Path(e) for e in experiments]
    page = Path(page)
    if page.suffix != ".md":
        raise UsageError(f"--out {page}: a results page is a Markdown file (.md)")
    if jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    reps_used = stats.DEFAULT_REPS if reps is None else int(reps)
    if reps_used < 1:
        raise UsageError(f"--reps must be a positive number of bootstrap replicates, got {reps}")
    if claims is not None and not Path(claims).exists():
        raise UsageError(f"no claims file {claims}")
    records, owner = [], {}
    for experiment in experiments:
        if not experiment.is_dir():
            raise UsageError(f"no experiment directory {experiment}")
        for record in load_experiment(experiment):
            key = (record.sequence, record.method, record.seed)
            if key in owner:
                raise UsageError(
                    f"{record.sequence}/{record.method}/seed{record.seed} "
                    f"is in both {owner[key]} and {experiment}; a page counts each job once"
                )
            owner[key] = experiment
            records.append(record)
    if not records:
        raise UsageError(f"no finished runs under {', '.join(map(str, experiments))}")
    sequences = sorted({r.sequence for r in records})
    if sequence is None and len(sequences) > 1:
        raise UsageError(
            f"a page is one sequence; these runs hold {', '.join(sequences)} (--seq picks one)"
        )
    if sequence is not None and sequence not in sequences:
        raise UsageError(
            f"--seq {sequence}: no finished run on it; the runs hold {', '.join(sequences)}"
        )
    chosen = sequence or sequences[0]
    records = [r for r in records if r.sequence == chosen]

    root = _root_of(page)
    notes: list[str] = []
    command = _command(experiments, page, root, claims, jobs, reps, seed, sequence)
    summary = build_summary(records)
    intervals = aggregate.build_intervals(records, reps=reps_used, seed=seed)
    improvement = aggregate.build_improvement(records, None, reps=reps_used, seed=seed)
    fairness = aggregate.build_fairness(records)
    preset = _agreed(
        [(r.config.get("provenance") or {}).get("preset") for r in records], "preset", []
    )

    lines = [
        f"# {chosen} at the {preset} preset",
        "",
        "<!-- generated by `corl-bench page`: do not edit; rerun the command below -->",
        "",
    ]
    unfinished = _unfinished(experiments, chosen, records)
    lines += _stamp(records, chosen, command, notes, unfinished)
    lines += _claims_section(Path(claims) if claims is not None else None, intervals, chosen, root)
    lines += ["## Tables", ""]
    order = [str(m) for m in summary[summary["sequence"] == chosen]["method"]]
    tables = [
        document.summary_table(summary, chosen),
        document.task_table(records, chosen, order),
        document.interval_table(intervals, chosen),
    ]
    poi = document.improvement_table(improvement, chosen)
    tables += [poi] if poi is not None else []
    transfer = document.transfer_table(records, chosen, order)
    tables += [transfer] if transfer is not None else []
    tables.append(document.fairness_table(fairness, chosen))
    for table in tables:
        lines += document.markdown_table(table)

    figure_dir = page.with_suffix("")
    figures = _figures(records, intervals, chosen, figure_dir)
    lines += ["## Figures", ""]
    for caption, path in figures:
        lines += [f"![{caption}]({path.relative_to(page.parent).as_posix()})", ""]
    lines += _cost_section(experiments, chosen, jobs, not_run(records), unfinished)

    finished = {p for e in experiments for p in find_runs(e)}
    for experiment in experiments:
        failed = {
            (f["method"], f["seed"]): f for f in failed_jobs(experiment) if f["sequence"] == chosen
        }
        for (method, job_seed), entry in sorted(failed.items()):
            notes.append(
                f"failed job, not in the tables: {method} seed{job_seed} ({experiment.name}): "
                f"{describe_failure(entry)}"
            )
        interrupted = [
            p
            for p in _job_dirs(experiment)
            if p.parent.parent.name == chosen
            and p not in finished
            and (p.parent.name, int(p.name.removeprefix("seed"))) not in failed
        ]
        if interrupted:
            notes.append(
                f"unfinished jobs, not in the tables ({experiment.name}; "
                "`corl-bench run ... --resume` continues them): "
                + ", ".join(f"{p.parent.name} {p.name}" for p in interrupted)
            )
    notes = list(summary.attrs.get("notes", [])) + notes
    if notes:
        lines += ["## Notes", "", *(f"- {note}" for note in notes), ""]
    text = "\n".join(lines).rstrip("\n") + "\n"
    atomic_write_text(page, text)
    return {"page": page, "files": [page, *(path for _, path in figures)], "sequence": chosen}
