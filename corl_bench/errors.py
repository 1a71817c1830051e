"""Errors the harness raises on purpose."""

from __future__ import annotations

import difflib


class UsageError(Exception):
    """Bad input from the user: the CLI prints it as one line and exits with code 2."""


class ProtocolViolation(RuntimeError):
    """A method read data the continual protocol does not allow it to read."""


class NonFiniteLoss(FloatingPointError):
    """A training loss became NaN or infinite. ``step``: the update (1-based) within the
    current ``train_steps`` call at which it was seen, when known."""

    def __init__(self, message: str, step: int | None = None):
        super().__init__(message)
        self.step = step

    def __reduce__(self):
        return type(self), (str(self), self.step)


def unknown_choice(kind: str, value: str, valid: list[str]) -> UsageError:
    """An error naming the valid choices, closest match first."""
    close = difflib.get_close_matches(value, valid, n=len(valid), cutoff=0.0)
    ordered = close + [v for v in sorted(valid) if v not in close]
    return UsageError(f"unknown {kind} '{value}'; valid: {', '.join(ordered)}")
