"""Logging for stages: one format, to the rule's log file and to stderr, with progress lines."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def setup(stage: str, log_file: str | Path | None = None) -> logging.Logger:
    """Logger ``scanflow.<stage>`` writing to stderr and, when given, to ``log_file`` (overwritten)."""
    root = logging.getLogger("scanflow")
    root.handlers.clear()
    root.setLevel(logging.INFO)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_file:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file, mode="w"))
    for h in handlers:
        h.setFormatter(logging.Formatter(FORMAT, "%H:%M:%S"))
        root.addHandler(h)
    return logging.getLogger(f"scanflow.{stage}")


class Progress:
    """Logs ``label: done/total (pct)`` at most every ``every_s`` seconds and at the end."""

    def __init__(self, log: logging.Logger, label: str, total: int, every_s: float = 5.0):
        self.log, self.label, self.total, self.every_s = log, label, max(int(total), 1), every_s
        self.done = 0
        self._last = time.monotonic()

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.done >= self.total or now - self._last >= self.every_s:
            self._last = now
            self.log.info("%s: %d/%d (%.0f%%)", self.label, self.done, self.total, 100.0 * self.done / self.total)
