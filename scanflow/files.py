"""Atomic writes: a stage's output appears under its final name only when complete."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; rename it to ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: str | Path, data) -> None:
    """Write ``data`` as indented, key-sorted JSON (stable bytes for the same content)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")


def read_json(path: str | Path):
    """Read a JSON file, naming the file and the position on a parse error."""
    from scanflow.errors import ScanflowError

    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    except json.JSONDecodeError as e:
        raise ScanflowError(path, f"line {e.lineno} column {e.colno}", f"invalid JSON: {e.msg}") from None


def sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file, read in 1 MB blocks (raw scans can be large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_poses(path: str | Path) -> dict:
    """A pose file (CONTRACT.md: scan id -> row-major 4x4 T_site_scan) as 4x4 arrays; a matrix that is not
    a rigid transform raises a ScanflowError naming the file and the scan."""
    from scanflow import se3
    from scanflow.errors import ScanflowError

    out = {}
    for scan, rows in read_json(path).items():
        try:
            out[scan] = se3.from_rows(rows, where="the pose")
        except (ValueError, TypeError) as e:
            raise ScanflowError(path, scan, str(e)) from None
    return out


def write_poses(path: str | Path, poses: dict) -> None:
    """Write scan id -> 4x4 array as a pose file, atomically."""
    from scanflow import se3

    write_json(path, {s: se3.to_rows(T) for s, T in poses.items()})
