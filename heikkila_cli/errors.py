"""Exceptions that the command line turns into exit codes.

``InputError`` (exit 2): bad usage or bad input — a file that is missing or malformed.
``ComputationError`` (exit 1): the input was valid but the computation failed.
Both carry a one-line message; ``path`` names the file concerned when there is one.
"""

from __future__ import annotations


class HeikkilaError(Exception):
    exit_code = 1

    def __init__(self, message: str, path: str | None = None):
        super().__init__(message)
        self.message = message
        self.path = path

    def __reduce__(self):
        # across a process boundary (a pool's or a cluster's worker) keep the path too
        return (type(self), (self.message, self.path))

    def __str__(self) -> str:
        text = f"{self.path}: {self.message}" if self.path else self.message
        # a file name that is not UTF-8 (surrogate escapes) is shown as \xNN
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


class InputError(HeikkilaError):
    """Bad input or usage: exit code 2."""

    exit_code = 2


class ComputationError(HeikkilaError):
    """A computation that failed (no convergence, degenerate data): exit code 1."""

    exit_code = 1


# standard streams that were closed when the process started (``>&-``, ``2>&-``): the entry
# point puts /dev/null in their place, so that nothing fails writing to them, and an output
# asked for on one of them is refused up front (artefacts.check_output_path)
CLOSED_STREAMS: set[int] = set()
