"""Errors the harness raises on purpose."""

from __future__ import annotations

import difflib


class UsageError(Exception):
    """Bad input from the user: the CLI prints it as one line and exits with code 2."""


class ProtocolViolation(RuntimeError):
    """A method read data the continual protocol does not allow it to read."""


def unknown_choice(kind: str, value: str, valid: list[str]) -> UsageError:
    """An error naming the valid choices, closest match first."""
    close = difflib.get_close_matches(value, valid, n=len(valid), cutoff=0.0)
    ordered = close + [v for v in sorted(valid) if v not in close]
    return UsageError(f"unknown {kind} '{value}'; valid: {', '.join(ordered)}")
