"""Readers of raw formats, one module per source format. ``read_scan_file`` is the one entry point."""

from __future__ import annotations

import importlib
from pathlib import Path

from scanflow.errors import DriverError
from scanflow.scan import Scan


# driver name -> (module in drivers/, function). Modules are imported on use, so that a stage pays
# only for the libraries of the format it reads.
_READERS = {
    "3dtk-uos": ("threedtk", "read_uos"),
    "3dtk-uosr": ("threedtk", "read_uosr"),
    "3dtk-xyz": ("threedtk", "read_xyz"),
    "3dtk-xyzr": ("threedtk", "read_xyzr"),
    "e57": ("e57", "read"),
    "las": ("las", "read"),
    "ptx": ("ptx", "read"),
    "ply": ("ply", "read"),
    "ascii": ("ascii_points", "read"),
    "pcd": ("pcd", "read"),
}
SCAN_DRIVERS = tuple(_READERS)


def read_scan_file(path: str | Path, driver: str, **options) -> Scan:
    """Read one scan from ``path`` with the named driver; the result is validated."""
    path = Path(path)
    if driver not in _READERS:
        raise DriverError(path, "driver", f"unknown scan driver {driver!r} (known: {', '.join(SCAN_DRIVERS)})")
    if not path.is_file():
        raise DriverError(path, None, "raw file not found")
    if path.stat().st_size == 0:
        raise DriverError(path, "byte 0", "the file is empty")
    module, function = _READERS[driver]
    reader = getattr(importlib.import_module(f"drivers.{module}"), function)
    scan = reader(path, **options)
    return scan.validated(str(path))
