"""A paper's claims, declared in one data file, judged on our runs.

Each claim (``results/claims.yaml``) names a sequence, the methods it compares, a metric
of :data:`corl_bench.report.aggregate.INTERVAL_COLUMNS` (on the ``last`` matrix), the
paper's numbers and where they come from, and a kind:

* ``better``: the first method beats each of the others on the metric (higher is better,
  but lower for forgetting: ``better: lower`` overrides). It **holds** when the first
  method's 95% CI lies wholly on the better side of every other's, **does not hold** when
  some other method's CI lies wholly on the better side of the first's, and otherwise we
  **cannot tell** (the CIs overlap).
* ``at_most``: the method's metric is at most ``bound``: it holds when the CI's upper end
  is at most ``bound``, does not hold when the lower end is above it, and otherwise we
  cannot tell.

Ours are each method's IQM with its 95% stratified-bootstrap CI over seeds x tasks (the
page's IQM table: :func:`corl_bench.report.aggregate.build_intervals`), multiplied by the
claim's ``scale`` to read in the paper's unit. A claim one of whose methods has no run on
the sequence is **not run**: never an estimate. A method run on fewer than
:data:`MIN_SEEDS` seeds gives **cannot tell**: with one run per task the bootstrap resamples
nothing, so its "CI" is a point, and a verdict drawn from it would be one seed's noise
stated as certainty. The verdict compares our methods with each
other; the paper's numbers are shown beside them, never judged against ours (other data,
other budget).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from corl_bench.errors import UsageError
from corl_bench.report.aggregate import INTERVAL_COLUMNS, column_key

HOLDS, DOES_NOT_HOLD, CANNOT_TELL, NOT_RUN = "holds", "does not hold", "cannot tell", "not run"
KINDS = ("better", "at_most")
METRICS = tuple(dict.fromkeys(metric for _, metric, kind in INTERVAL_COLUMNS if kind == "last"))
LOWER_IS_BETTER = ("forgetting",)
MIN_SEEDS = 2  # the fewest seeds whose bootstrap CI is an interval


@dataclass
class Claim:
    claim: str
    sequence: str
    kind: str
    methods: list[str]
    metric: str
    paper: dict[str, float] = field(default_factory=dict)
    source: str = ""
    unit: str = ""
    scale: float = 1.0
    digits: int = 3
    bound: float | None = None
    better: str = "higher"


def _claim(entry: dict, where: str) -> Claim:
    if not isinstance(entry, dict):
        raise UsageError(f"{where}: a claim is a mapping, got {type(entry).__name__}")
    missing = [k for k in ("claim", "sequence", "kind", "methods", "metric") if k not in entry]
    if missing:
        raise UsageError(f"{where}: a claim needs {', '.join(missing)}")
    known = set(Claim.__dataclass_fields__)
    unknown = sorted(set(entry) - known)
    if unknown:
        raise UsageError(
            f"{where}: unknown claim field(s) {', '.join(unknown)}; "
            f"valid: {', '.join(sorted(known))}"
        )
    claim = Claim(
        **{
            **entry,
            "methods": [str(m) for m in entry["methods"] or []],
            "paper": {str(k): float(v) for k, v in (entry.get("paper") or {}).items()},
        }
    )
    if claim.kind not in KINDS:
        raise UsageError(f"{where}: unknown claim kind '{claim.kind}'; valid: {', '.join(KINDS)}")
    if claim.metric not in METRICS:
        raise UsageError(f"{where}: unknown metric '{claim.metric}'; valid: {', '.join(METRICS)}")
    if claim.kind == "better" and len(claim.methods) < 2:
        raise UsageError(f"{where}: a 'better' claim compares at least two methods")
    if claim.kind == "at_most" and (len(claim.methods) != 1 or claim.bound is None):
        raise UsageError(f"{where}: an 'at_most' claim names one method and a bound")
    if "better" not in entry:
        claim.better = "lower" if claim.metric in LOWER_IS_BETTER else "higher"
    if claim.better not in ("higher", "lower"):
        raise UsageError(f"{where}: 'better' is higher or lower, got '{claim.better}'")
    return claim


def load_claims(path: Path) -> list[Claim]:
    """The claims of ``path`` (a mapping with a ``claims:`` list); a malformed one is a usage
    error."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise UsageError(f"cannot read the claims file {path}: {err.strerror}") from err
    except yaml.YAMLError as err:
        raise UsageError(f"the claims file {path} is not valid YAML: {err}") from err
    if not isinstance(data, dict) or not isinstance(data.get("claims"), list):
        raise UsageError(f"the claims file {path} needs a top-level 'claims:' list")
    return [_claim(entry, f"{path} claim {k + 1}") for k, entry in enumerate(data["claims"])]


Estimate = tuple  # (point, low, high) or (point, low, high, seeds)


def _seeds(estimate: Estimate) -> int | None:
    return int(estimate[3]) if len(estimate) > 3 else None


def judge(claim: Claim, estimates: dict[str, Estimate]) -> str:
    """The verdict on ``claim`` given each run method's ``(point, low, high)`` (see the module
    docstring); a method absent from ``estimates`` has no run."""
    if any(m not in estimates for m in claim.methods):
        return NOT_RUN
    values = [estimates[m][:3] for m in claim.methods]
    if not all(np.isfinite(v).all() for v in values):
        return CANNOT_TELL
    if any((_seeds(estimates[m]) or MIN_SEEDS) < MIN_SEEDS for m in claim.methods):
        return CANNOT_TELL
    if claim.kind == "at_most":
        _, low, high = values[0]
        return HOLDS if high <= claim.bound else DOES_NOT_HOLD if low > claim.bound else CANNOT_TELL
    sign = 1.0 if claim.better == "higher" else -1.0
    _, a_low, a_high = values[0]
    wins, losses = [], []
    for _, b_low, b_high in values[1:]:
        if sign > 0:
            wins.append(a_low > b_high)
            losses.append(a_high < b_low)
        else:
            wins.append(a_high < b_low)
            losses.append(a_low > b_high)
    return HOLDS if all(wins) else DOES_NOT_HOLD if any(losses) else CANNOT_TELL


def estimates_of(intervals: pd.DataFrame, sequence: str, metric: str) -> dict[str, Estimate]:
    """method -> (IQM, low, high, seeds) of ``metric`` (last matrix) on ``sequence``, from
    :func:`corl_bench.report.aggregate.build_intervals`."""
    key = column_key(metric, "last")
    part = intervals[intervals["sequence"] == sequence] if len(intervals) else intervals
    return {
        str(row["method"]): (
            float(row[f"{key}_iqm"]),
            float(row[f"{key}_low"]),
            float(row[f"{key}_high"]),
            int(row["seeds"]),
        )
        for _, row in part.iterrows()
    }


def _number(value: float, claim: Claim) -> str:
    value = float(value) * claim.scale
    text = f"{value:.{claim.digits}f}"
    return text if float(text) != 0 else f"{0:.{claim.digits}f}"  # no "-0.0"


def ours_cell(claim: Claim, estimates: dict[str, Estimate]) -> str:
    parts = []
    for method in claim.methods:
        if method not in estimates:
            parts.append(f"{method}: {NOT_RUN}")
        elif not np.isfinite(estimates[method][0]):
            parts.append(f"{method}: n/a")
        else:
            point, low, high = estimates[method][:3]
            seeds = _seeds(estimates[method])
            few = (
                f" ({seeds} seed{'s' if seeds != 1 else ''})"
                if (seeds or MIN_SEEDS) < MIN_SEEDS
                else ""
            )
            parts.append(
                f"{method}: {_number(point, claim)} [{_number(low, claim)}, "
                f"{_number(high, claim)}]{few}"
            )
    return "; ".join(parts)


def paper_cell(claim: Claim) -> str:
    if not claim.paper:
        return "no number reported"
    return "; ".join(f"{method}: {value:g}" for method, value in claim.paper.items())


def claim_rows(claims: list[Claim], intervals: pd.DataFrame, sequence: str) -> list[dict]:
    """One row per claim on ``sequence``: the claim, metric (with unit), paper, ours, verdict."""
    rows = []
    for claim in claims:
        if claim.sequence != sequence:
            continue
        estimates = estimates_of(intervals, sequence, claim.metric)
        metric = claim.metric + (f" ({claim.unit})" if claim.unit else "")
        if claim.kind == "at_most":
            metric += f", at most {claim.bound:g}"
        rows.append(
            {
                "claim": claim.claim,
                "metric": metric,
                "paper": paper_cell(claim),
                "ours": ours_cell(claim, estimates),
                "verdict": judge(claim, estimates),
                "source": claim.source,
            }
        )
    return rows


__all__ = [
    "CANNOT_TELL",
    "Claim",
    "DOES_NOT_HOLD",
    "HOLDS",
    "NOT_RUN",
    "claim_rows",
    "estimates_of",
    "judge",
    "load_claims",
    "ours_cell",
    "paper_cell",
]
