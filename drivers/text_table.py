"""Fast parsing of whitespace- or delimiter-separated numeric tables, with line-exact errors."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np

from scanflow.errors import DriverError


def load_table(
    path: Path,
    ncols: int | tuple[int, ...],
    *,
    text: str | None = None,
    first_line: int = 1,
    delimiter: str | None = None,
    comment: str | None = "#",
) -> np.ndarray:
    """Parse ``text`` (default: the whole file) as rows of ``ncols`` numbers (float64, shape (N, ncols)).

    ``ncols`` may be a tuple of accepted widths (the table's first row decides). ``first_line`` is the
    file's line number of the first line of ``text``, so that errors name the line in the file.
    The fast path is numpy's C parser; only on failure is the text walked again to find the bad line.
    """
    if text is None:
        text = _read_text(path)
    widths = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled by the caller
            table = np.loadtxt(io.StringIO(text), dtype=np.float64, delimiter=delimiter, comments=comment, ndmin=2)
    except ValueError:
        table = None
    if table is not None and (table.size == 0 or table.shape[1] in widths):
        return table.reshape(-1, table.shape[1] if table.size else widths[0])
    raise _diagnose(path, text, widths, first_line, delimiter, comment)


def _read_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise DriverError(path, f"byte {e.start}", "not a text file (invalid UTF-8)") from None


def _diagnose(path, text, widths, first_line, delimiter, comment) -> DriverError:
    """Find the first line that is not a row of numbers of an accepted width."""
    want = None
    for offset, line in enumerate(text.splitlines()):
        body = line.split(comment, 1)[0] if comment else line
        tokens = body.split(delimiter) if delimiter else body.split()
        tokens = [t.strip() for t in tokens]
        if not tokens or tokens == [""]:
            continue
        where = f"line {first_line + offset}"
        for t in tokens:
            try:
                float(t)
            except ValueError:
                return DriverError(path, where, f"expected a number, found {t[:40]!r}")
        if want is None:
            if len(tokens) not in widths:
                return DriverError(path, where, f"expected {_widths(widths)} numbers per line, found {len(tokens)}")
            want = len(tokens)
        elif len(tokens) != want:
            return DriverError(path, where, f"expected {want} numbers as on the lines before, found {len(tokens)}")
    return DriverError(path, None, "cannot parse the numeric table")


def _widths(widths) -> str:
    return " or ".join(str(w) for w in widths)
