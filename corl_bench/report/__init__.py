"""Reports over an experiment: summary tables (CSV, Markdown, terminal) and figures.

Plotting lives in :mod:`corl_bench.report.plots` and is imported only when a report is
written, so importing this package does not select a matplotlib backend.
"""

from corl_bench.report.tables import build_summary, format_markdown, format_text, write_report

__all__ = ["build_summary", "format_markdown", "format_text", "write_report"]
