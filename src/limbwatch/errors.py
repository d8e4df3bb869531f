"""One exception hierarchy for limbwatch; the CLI maps it to messages and exit codes."""

from __future__ import annotations

from pathlib import Path


class LimbwatchError(Exception):
    """Base class of every error limbwatch raises on purpose."""

    exit_code = 1


class InputError(LimbwatchError):
    """Bad input: a file, a line or a row that cannot be used."""

    exit_code = 2

    def __init__(self, message: str, *, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.problem = message
        where = ""
        if self.path is not None:
            where = self.path
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)


class ParseError(InputError):
    """A gait log line that does not parse (raised in strict mode), or a log with no records."""

    def __init__(self, message: str, *, path: str | Path | None = None, line: int | None = None,
                 reason: str | None = None):
        self.reason = reason
        super().__init__(message, path=path, line=line)


class DatasetError(InputError):
    """A malformed dataset folder or manifest."""


class OutputError(LimbwatchError):
    """An output that cannot be written while running (a full disk, a device gone): exit 1.

    A path that cannot be opened for writing at the start is bad usage (:class:`InputError`)."""

    def __init__(self, message: str, *, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        self.problem = message
        super().__init__((f"{self.path}: " if self.path is not None else "") + message)


class ModelError(LimbwatchError):
    """A model bundle that cannot be loaded: damaged, foreign, or of another format version."""

    exit_code = 3


class SimulationError(LimbwatchError):
    """The simulator could not produce a trial."""

    exit_code = 4
