"""Full-resolution scans for the campaign stages, a few at a time.

A campaign has 50-150 scans of 10-40 M points; holding every scan's coordinates at once (28 GB of
float64 for 59 scans of 20 M points) is more than a machine has. ``ScanStore`` reads a scan's xyz when a
stage asks for it and keeps at most ``capacity`` of them (least recently used out), so a stage that
walks the pairs of a campaign holds a pair, not the campaign. It also counts how many of the arrays it
handed out are still alive anywhere (a weak reference each): ``peak_live`` is what the guard tests hold
every campaign stage to, whatever the stage keeps on its own.
"""

from __future__ import annotations

import logging
import weakref
from collections import OrderedDict
from pathlib import Path

import numpy as np

from scanflow.scanfile import read_scan

log = logging.getLogger("scanflow.scan_store")


class ScanStore:
    """xyz of each scan by id, read from ``paths`` (scan id -> canonical scan file) on demand."""

    def __init__(self, paths: dict[str, str | Path], capacity: int = 2):
        if capacity < 1:
            raise ValueError("a scan store holds at least one scan")
        self.paths, self.capacity = dict(paths), capacity
        self._held: OrderedDict[str, np.ndarray] = OrderedDict()
        self.loads = 0
        self.live = 0
        self.peak_live = 0

    def __contains__(self, scan_id: str) -> bool:
        return scan_id in self.paths

    def xyz(self, scan_id: str) -> np.ndarray:
        """The scan's points in its own frame (read-only: the store may hand the same array out again)."""
        if scan_id in self._held:
            self._held.move_to_end(scan_id)
            return self._held[scan_id]
        while len(self._held) >= self.capacity:
            self._held.popitem(last=False)
        xyz = read_scan(self.paths[scan_id]).xyz
        xyz.flags.writeable = False
        self.loads += 1
        self.live += 1
        self.peak_live = max(self.peak_live, self.live)
        weakref.finalize(xyz, self._released)
        self._held[scan_id] = xyz
        log.debug("read %s (%d points; %d scans live)", scan_id, len(xyz), self.live)
        return xyz

    def _released(self) -> None:
        self.live -= 1

    def clear(self) -> None:
        self._held.clear()
