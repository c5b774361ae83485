"""Atomic writes: a stage's output appears under its final name only when complete.

A writer works in ``.<name>.<8 random characters>.part`` beside the output and renames it into place.
A writer that was killed (SIGKILL, out of memory, power) leaves that temporary behind; the next writer
of the same output removes it first, so a resumed run leaves no debris (tests/reliability/test_kill_resume.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; rename it to ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextlib.contextmanager
def atomic_dir(path: str | Path):
    """Yield a temporary folder beside ``path``; it replaces ``path`` (file or folder) only if the block
    succeeds, and is removed if not."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700
    try:
        yield tmp
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Remove what killed writers of ``path`` left (``.<name>.XXXXXXXX.part``); the removed paths.

    The pattern is exact (tempfile's 8 characters), so the temporaries of ``<name>.json`` beside a
    folder ``<name>`` are not touched."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[A-Za-z0-9_]{{8}}\.part")
    stale = [p for p in path.parent.iterdir() if pattern.fullmatch(p.name)] if path.parent.is_dir() else []
    for p in stale:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return stale


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: str | Path, data) -> None:
    """Write ``data`` as indented, key-sorted JSON (stable bytes for the same content)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")


NPZ_LEVEL = 1  # deflate level: 10 M-pixel panoramas compress to the same size at 1 as at 6, twice as fast


def write_npz(path: str | Path, **arrays) -> None:
    """Write ``arrays`` as a compressed ``.npz`` (``numpy.load`` reads it) at deflate level 1 with fixed
    member dates: numpy's ``savez_compressed`` uses level 6 and stamps the time, so equal arrays gave
    different bytes. Written atomically."""
    import zipfile

    import numpy as np

    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=NPZ_LEVEL) as zf:
            for name, value in arrays.items():
                buffer = io.BytesIO()  # one array's bytes at a time (writestr is the call that takes a level)
                np.lib.format.write_array(buffer, np.asanyarray(value), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                zf.writestr(info, buffer.getbuffer(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=NPZ_LEVEL)
                del buffer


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
