"""The project's own error: every bad input ends here, naming the file and the field."""

from __future__ import annotations

from pathlib import Path


class ScanflowError(Exception):
    """A user-facing error: ``<file>: <where>: <what>`` on one line.

    ``where`` is a field, key path, line or byte offset inside ``file``; either may be empty.
    """

    def __init__(self, file: str | Path | None, where: str | None, what: str):
        self.file = str(file) if file is not None else None
        self.where = where
        self.what = what
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = [p for p in (self.file, self.where) if p]
        text = " ".join(str(self.what).split())  # never more than one line
        return ": ".join(parts + [text])


class DriverError(ScanflowError):
    """A raw file that a driver cannot read (truncated, malformed, wrong header)."""


class ConfigError(ScanflowError):
    """A site config that does not match the schema or names a missing raw file."""
