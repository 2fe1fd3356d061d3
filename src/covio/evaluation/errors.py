"""The one exception type of :mod:`covio.evaluation`."""

from __future__ import annotations

from pathlib import Path

from covio.errors import CovioError

__all__ = ["EvaluationError"]


class EvaluationError(CovioError, ValueError):
    """Bad input to an evaluation: a malformed trajectory file, mismatched lengths, no segment.

    ``source`` names the file (or sequence) and ``line`` the 1-based line number where known;
    both are part of the message, as ``FILE, line N: message``.
    """

    def __init__(
        self, message: str, *, source: str | Path | None = None, line: int | None = None
    ) -> None:
        self.message = message
        self.source = None if source is None else str(source)
        self.line = line
        parts = []
        if self.source is not None:
            parts.append(self.source)
        if line is not None:
            parts.append(f"line {line}")
        prefix = ", ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)
