"""The report's one renderer: tables (mean ± std, IQM with CIs, probability of improvement,
fairness) and figures per sequence, rendered as terminal text, Markdown or one
self-contained HTML page (figures inlined as base64 PNG). ``format_markdown`` and
``format_text`` render the summary table alone with the same code.

Every table keeps the non-continual references (multitask, separate) in their own block
below a labelled separator; they are never ranked with the continual methods.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from corl_bench.report.columns import (
    FAIRNESS_LEGEND,
    INTERVAL_COLUMNS,
    INTERVAL_LEGEND,
    LEGEND,
    POI_LEGEND,
    REFERENCES_LABEL,
    TABLE_COLUMNS,
    column_key,
)


@dataclass
class Table:
    title: str
    headers: list[str]
    rows: list[list[str]]
    references: list[list[str]] = field(default_factory=list)
    legend: str = ""


@dataclass
class Figure:
    caption: str
    png: Path


@dataclass
class Section:
    sequence: str
    tables: list[Table]
    figures: list[Figure]


def _fmt(value) -> str:
    if value is None or not np.isfinite(float(value)):
        return "n/a"
    value = float(value)
    return f"{0.0 if round(value, 3) == 0 else value:.3f}"


def mean_std_cell(mean: float, std: float) -> str:
    if not np.isfinite(mean):
        return "n/a"
    return f"{_fmt(mean)} ± {_fmt(std)}"


def ci_cell(point, low, high) -> str:
    if point is None or not np.isfinite(float(point)):
        return "n/a"
    return f"{_fmt(point)} [{_fmt(low)}, {_fmt(high)}]"


def _count(value) -> str:
    return (
        "n/a" if value is None or not np.isfinite(float(value)) else f"{int(round(float(value))):,}"
    )


def _number(value, digits: int = 1) -> str:
    return "n/a" if value is None or not np.isfinite(float(value)) else f"{float(value):.{digits}f}"


def _split(part: pd.DataFrame, render) -> tuple[list[list[str]], list[list[str]]]:
    continual, references = [], []
    for _, row in part.iterrows():
        (references if bool(row["reference"]) else continual).append(render(row))
    return continual, references


def summary_table(summary: pd.DataFrame, sequence: str) -> Table:
    part = summary[summary["sequence"] == sequence]

    def render(row):
        return [
            str(row["method"]),
            *(mean_std_cell(row[f"{m}_mean"], row[f"{m}_std"]) for _, m in TABLE_COLUMNS),
            str(int(row["seeds"])),
        ]

    rows, refs = _split(part, render)
    return Table(
        "Mean ± std over seeds",
        ["Method", *(h for h, _ in TABLE_COLUMNS), "seeds"],
        rows,
        refs,
        LEGEND,
    )


TASK_LEGEND = (
    "Per task, mean over seeds: the score when the task was learned (own, R[i, i]) -> after "
    "the last task (R[N-1, i]; the last task has only its own); own / separate = the own "
    "score over `separate`'s (one BC policy per task) mean own score, task by task."
)


def task_table(records: list, sequence: str, order: list[str]) -> Table:
    """Each method's own-task scores R[i, i] and final scores R[N-1, i] per task (mean over
    its seeds), and its own scores over ``separate``'s, in the methods' ``order``."""
    from corl_bench.report.aggregate import group_runs

    groups = {m: runs for (seq, m), runs in group_runs(records).items() if seq == sequence}
    tasks = groups[next(iter(groups))][0].task_names if groups else []

    def own(runs) -> np.ndarray:
        return np.array([np.mean([r.last[i, i] for r in runs]) for i in range(len(tasks))])

    reference = own(groups["separate"]) if "separate" in groups else None
    rows, refs = [], []
    for method in [m for m in order if m in groups]:
        runs = groups[method]
        mine = own(runs)
        final = np.array([np.mean([r.last[-1, i] for r in runs]) for i in range(len(tasks))])
        cells = [
            _fmt(mine[i]) if i == len(tasks) - 1 else f"{_fmt(mine[i])} -> {_fmt(final[i])}"
            for i in range(len(tasks))
        ]
        if reference is None or method == "separate":
            ratio = "-"
        else:
            ratio = " / ".join(
                f"{m / r:.2f}" if r > 0 and np.isfinite(m) else "n/a"
                for m, r in zip(mine, reference)
            )
        row = [method, *cells, ratio, str(len(runs))]
        (refs if runs[0].is_reference else rows).append(row)
    return Table(
        "Own-task and final scores per task",
        ["Method", *tasks, "own / separate", "seeds"],
        rows,
        refs,
        TASK_LEGEND,
    )


TRANSFER_LEGEND = (
    "Forward transfer per task, Continual World's FT_i = (AUC_i - AUC_i^b) / (1 - AUC_i^b): "
    "AUC_i the mean of task i's curve in its own phase, AUC_i^b the same for `separate` of the "
    "same seed; mean over the seeds where it is defined. skipped: `separate` reached the "
    "maximum there on every seed (the ratio is undefined). The FWT column above is each "
    "seed's mean over these tasks; where `separate` nearly reaches the maximum, one task's "
    "ratio is large."
)


def transfer_table(records: list, sequence: str, order: list[str]) -> Table | None:
    """Each continual method's forward transfer per task (mean over its seeds), the terms
    of the FWT column; None without `separate` runs to compare with."""
    from corl_bench.report.aggregate import REFERENCE_METHOD, group_runs, score_matrices

    groups = {m: runs for (seq, m), runs in group_runs(records).items() if seq == sequence}
    if REFERENCE_METHOD not in groups:
        return None
    tasks = groups[REFERENCE_METHOD][0].task_names
    matrices = {m: v for (seq, m), v in score_matrices(records).items() if seq == sequence}
    rows = []
    for method in [m for m in order if m in groups and not groups[m][0].is_reference]:
        values = matrices[method][("forward_transfer", "last")]
        cells = []
        for i in range(len(tasks)):
            column = values[:, i]
            finite = column[np.isfinite(column)]
            cells.append(f"{finite.mean():.2f}" if finite.size else "skipped")
        rows.append([method, *cells, str(len(groups[method]))])
    return Table(
        "Forward transfer per task", ["Method", *tasks, "seeds"], rows, [], TRANSFER_LEGEND
    )


def interval_table(intervals: pd.DataFrame, sequence: str) -> Table:
    part = intervals[intervals["sequence"] == sequence]

    def render(row):
        cells = [str(row["method"])]
        for _, metric, kind in INTERVAL_COLUMNS:
            key = column_key(metric, kind)
            cells.append(ci_cell(row[f"{key}_iqm"], row[f"{key}_low"], row[f"{key}_high"]))
        return cells + [f"{int(row['seeds'])} x {int(row['tasks'])}"]

    rows, refs = _split(part, render)
    legend = INTERVAL_LEGEND.format(
        reps=intervals.attrs.get("reps"), seed=intervals.attrs.get("seed")
    )
    return Table(
        "IQM [95% CI] over seeds x tasks",
        ["Method", *(h for h, _, _ in INTERVAL_COLUMNS), "seeds x tasks"],
        rows,
        refs,
        legend,
    )


def improvement_table(improvement: pd.DataFrame, sequence: str) -> Table | None:
    part = improvement[improvement["sequence"] == sequence]
    if len(part) == 0:
        return None
    rows = [
        [
            f"P({row['method']} > {row['other']})",
            ci_cell(row["probability"], row["low"], row["high"]),
        ]
        for _, row in part.iterrows()
    ]
    return Table(
        "Probability of improvement", ["Comparison", "P(X > Y) [95% CI]"], rows, [], POI_LEGEND
    )


def _trials(value) -> int | None:
    """A trial count from a card's tuned block, or None where it is missing or NaN."""
    if value is None or not np.isfinite(float(value)):
        return None
    return int(value)


def _configuration(row) -> str:
    if not row.get("tuned"):
        return "default"
    trials, pruned = row.get("trials"), row.get("pruned_trials")
    budget = f", {_trials(trials)} trials" if _trials(trials) is not None else ""
    if budget and _trials(pruned):
        full = row.get("complete_trials")  # a hand-edited card may give pruned_trials alone
        run_in_full = f"{int(full)} run in full, " if _trials(full) is not None else ""
        budget += f" ({run_in_full}{int(pruned)} pruned)"
    preset = f" at {row['tuning_preset']}" if isinstance(row.get("tuning_preset"), str) else ""
    return f"tuned (study {row.get('study')}{budget}{preset})"


def fairness_table(fairness: pd.DataFrame, sequence: str) -> Table:
    part = fairness[fairness["sequence"] == sequence]

    def render(row):
        keys = row.get("tuned_keys") or ""
        return [
            str(row["method"]),
            _configuration(row),
            keys if keys else "-",
            str(row.get("preset") or "n/a"),
            _count(row.get("param_budget")),
            _count(row.get("parameters")),
            _count(row.get("retained_samples")),
            _number(row.get("wall_time_s")),
            _number(row.get("peak_rss_mb")),
            _number(row.get("peak_gpu_mb")),
        ]

    rows, refs = _split(part, render)
    legend = f"{FAIRNESS_LEGEND} {_budget_sentence(part)}"
    headers = [
        "Method",
        "Hyperparameters",
        "Tuned keys",
        "Preset",
        "Param budget",
        "Parameters",
        "Retained samples",
        "Wall time (s)",
        "Peak RSS (MB)",
        "Peak GPU (MB)",
    ]
    return Table("Fairness", headers, rows, refs, legend)


def _budget_sentence(part: pd.DataFrame) -> str:
    """Whether the continual methods were tuned on one budget, and which ran untuned."""
    continual = part[~part["reference"].astype(bool)]
    tuned = continual[continual["tuned"].astype(bool)]
    untuned = sorted(continual.loc[~continual["tuned"].astype(bool), "method"])
    if len(tuned) == 0:
        return "No continual method was tuned: each ran at its card's values."
    budgets: dict[str, list[str]] = {}
    for _, row in tuned.iterrows():
        budgets.setdefault(str(row["tuning_budget"]), []).append(str(row["method"]))
    if len(budgets) == 1:
        ((budget, methods),) = budgets.items()
        sentence = f"Tuned on one budget ({budget}): {', '.join(sorted(methods))}."
    else:
        listed = "; ".join(f"{b} ({', '.join(sorted(m))})" for b, m in sorted(budgets.items()))
        sentence = (
            f"Tuned on {len(budgets)} different budgets, so the tuned methods did not get "
            f"equal tuning: {listed}."
        )
    if untuned:
        sentence += f" At their card's values (untuned): {', '.join(untuned)}."
        if len(budgets) == 1:
            sentence += _untuned_cost(tuned, continual, untuned)
    return sentence


def _untuned_cost(tuned: pd.DataFrame, continual: pd.DataFrame, untuned: list[str]) -> str:
    """What the one budget would cost the untuned methods, from this page's job walls: trials
    x runs per trial x the method's mean job wall (a trial is a run of the sequence on each
    tuning seed), beside what it cost the tuned ones by the same measure. A trial the pruner
    cuts costs less, so both are upper estimates."""
    trials = tuned["trials"].dropna()
    seeds = tuned["tuning_seed_count"].dropna()
    if not len(trials) or not len(seeds):
        return ""
    runs = float(trials.iloc[0]) * float(seeds.iloc[0])
    walls = continual.set_index("method")["wall_time_s"]
    spent = runs * float(walls[tuned["method"]].sum()) / 3600
    needed = runs * float(walls[untuned].sum()) / 3600
    if not (np.isfinite(spent) and np.isfinite(needed)):
        return ""
    return (
        f" The same budget for them would be about {_core_time(needed)} of jobs at their "
        f"wall times here ({runs:.0f} runs each), against about {_core_time(spent)} for the "
        "tuned ones."
    )


def _core_time(hours: float) -> str:
    if hours < 1:
        minutes = f"{hours * 60:.0f}"
        return f"{minutes} core-minute" + ("" if minutes == "1" else "s")
    return f"{hours:.0f} core-hours" if hours >= 10 else f"{hours:.1f} core-hours"


# renderers ------------------------------------------------------------------------------
def markdown_table(table: Table) -> list[str]:
    """One table as Markdown lines: title, header, rows, the references below their label,
    legend."""
    lines = [
        f"### {table.title}",
        "",
        "| " + " | ".join(table.headers) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(table.headers) - 1)) + "|",
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in table.rows]
    if table.references:
        lines.append(
            "| " + " | ".join([f"*{REFERENCES_LABEL}*", *[""] * (len(table.headers) - 1)]) + " |"
        )
        lines += ["| " + " | ".join(cells) + " |" for cells in table.references]
    lines.append("")
    if table.legend:
        lines += [table.legend, ""]
    return lines


def _text_table(table: Table) -> list[str]:
    body = table.rows + table.references
    widths = [max(len(r[k]) for r in [table.headers, *body]) for k in range(len(table.headers))]

    def render(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()

    lines = [f"-- {table.title} --", render(table.headers), render(["-" * w for w in widths])]
    lines += [render(cells) for cells in table.rows]
    if table.references:
        lines.append(f"   ({REFERENCES_LABEL})")
        lines += [render(cells) for cells in table.references]
    return lines + [""]


def _html_table(table: Table) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in table.headers)
    rows = [
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"
        for cells in table.rows
    ]
    if table.references:
        rows.append(
            f'<tr class="ref"><td colspan="{len(table.headers)}">'
            f"<em>{html.escape(REFERENCES_LABEL)}</em></td></tr>"
        )
        rows += [
            '<tr class="refrow">' + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"
            for cells in table.references
        ]
    legend = f'<p class="legend">{html.escape(table.legend)}</p>' if table.legend else ""
    return (
        f"<h3>{html.escape(table.title)}</h3>\n<table><thead><tr>{head}</tr></thead><tbody>\n"
        + "\n".join(rows)
        + f"\n</tbody></table>\n{legend}"
    )


def markdown(sections: list[Section], notes: list[str], out_dir: Path) -> str:
    lines = ["# Results", ""]
    for section in sections:
        lines += [f"## {section.sequence}", ""]
        for table in section.tables:
            lines += markdown_table(table)
        if section.figures:
            lines += ["### Figures", ""]
            for figure in section.figures:
                target = Path(figure.png)
                relative = target.relative_to(out_dir) if target.is_relative_to(out_dir) else target
                lines += [f"![{figure.caption}]({relative.as_posix()})", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {note}" for note in notes] + [""]
    return "\n".join(lines)


def text(sections: list[Section], notes: list[str]) -> str:
    lines: list[str] = []
    for section in sections:
        lines.append(f"== {section.sequence} ==")
        for table in section.tables:
            lines += _text_table(table)
    lines.append(f"Legend: {LEGEND}")
    if notes:
        lines.append("Notes:")
        lines += [f"  - {note}" for note in notes]
    return "\n".join(lines) + "\n"


STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 1400px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 0.3em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
tr.ref td { background: #f3f3f3; text-align: left; }
tr.refrow td { color: #555; }
.legend { font-size: 0.8em; color: #555; max-width: 1100px; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figure img { max-width: 680px; border: 1px solid #eee; }
figcaption { font-size: 0.8em; color: #555; }
"""


def html_page(sections: list[Section], notes: list[str], title: str) -> str:
    """One self-contained page: no external file, style or script; figures as data URIs."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    contents = "".join(
        f'<li><a href="#seq-{html.escape(s.sequence)}">{html.escape(s.sequence)}</a></li>'
        for s in sections
    )
    parts.append(f"<ul>{contents}</ul>")
    for section in sections:
        parts.append(
            f'<h2 id="seq-{html.escape(section.sequence)}">{html.escape(section.sequence)}</h2>'
        )
        parts += [_html_table(table) for table in section.tables]
        if section.figures:
            parts.append("<h3>Figures</h3>")
        for figure in section.figures:
            data = base64.b64encode(Path(figure.png).read_bytes()).decode("ascii")
            parts.append(
                f'<figure><img alt="{html.escape(figure.caption)}" '
                f'src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>"
            )
    if notes:
        parts.append(
            "<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
        )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# the summary table alone ------------------------------------------------------------------
def _summary_sections(summary: pd.DataFrame) -> list[Section]:
    return [
        Section(sequence, [summary_table(summary, sequence)], [])
        for sequence in dict.fromkeys(summary["sequence"])
    ]


def format_markdown(summary: pd.DataFrame) -> str:
    """Markdown: one mean ± std table per sequence, references below a labelled separator row."""
    return markdown(_summary_sections(summary), list(summary.attrs.get("notes", [])), Path("."))


def format_text(summary: pd.DataFrame) -> str:
    """The same tables for a terminal: plain, left-aligned, space-separated columns."""
    return text(_summary_sections(summary), list(summary.attrs.get("notes", [])))
