"""The canonical scan: what every driver returns and every stage reads (docs/formats.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scanflow.errors import DriverError

# Optional per-point fields and their stored dtypes, in file order.
OPTIONAL_FIELDS = {
    "reflectance": np.float32,  # the source's own value and scale; ``meta['reflectance_range']`` gives it
    "row": np.int32,  # the scanner's grid, where the source has one
    "column": np.int32,
    "rgb": np.uint8,  # (N, 3)
    "time": np.float64,  # per-point time stamp in seconds, where the source has one
}


@dataclass
class Scan:
    """Points in the scanner's own frame (metres, right-handed; CONTRACT.md) with optional fields.

    ``pose`` is the pose prior ``T_site_scan`` the source file carries (E57 pose, PTX registration,
    3DTK ``.pose``), or None. ``meta`` holds scan id, day, time, sensor and source facts.
    """

    xyz: np.ndarray
    reflectance: np.ndarray | None = None
    row: np.ndarray | None = None
    column: np.ndarray | None = None
    rgb: np.ndarray | None = None
    time: np.ndarray | None = None
    pose: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def part(self, start: int, stop: int) -> "Scan":
        """Points ``start:stop`` with their fields (views, no copy); pose and meta are the scan's."""
        cut = lambda a: None if a is None else a[start:stop]  # noqa: E731
        return Scan(xyz=self.xyz[start:stop], reflectance=cut(self.reflectance), row=cut(self.row),
                    column=cut(self.column), rgb=cut(self.rgb), time=cut(self.time), pose=self.pose,
                    meta=self.meta)  # fmt: skip

    @property
    def fields(self) -> list[str]:
        """Names of the fields present, ``x, y, z`` first."""
        return ["x", "y", "z"] + [name for name in OPTIONAL_FIELDS if getattr(self, name) is not None]

    def validated(self, source: str) -> "Scan":
        """Check shapes, dtypes and finiteness; raise DriverError naming ``source`` and the field."""
        xyz = np.asarray(self.xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise DriverError(source, "xyz", f"expected an (N, 3) array of coordinates, got shape {xyz.shape}")
        n = xyz.shape[0]
        if n == 0:
            raise DriverError(source, "points", "the scan holds no points (empty scan)")
        bad = ~np.isfinite(xyz).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DriverError(
                source, f"point {i}", f"{int(bad.sum())} points have NaN or infinite coordinates (first: {xyz[i].tolist()})"
            )
        self.xyz = xyz
        for name, dtype in OPTIONAL_FIELDS.items():
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value)
            want = (n, 3) if name == "rgb" else (n,)
            if value.shape != want:
                raise DriverError(source, name, f"expected shape {want}, got {value.shape}")
            if value.dtype.kind == "f" and not np.isfinite(value).all():
                raise DriverError(source, name, "contains NaN or infinite values")
            setattr(self, name, value.astype(dtype, copy=False))
        if (self.row is None) != (self.column is None):
            raise DriverError(source, "row/column", "a grid needs both row and column indices")
        if self.pose is not None:
            from scanflow import se3

            pose = np.asarray(self.pose, dtype=float)
            if not se3.is_rigid(pose, tol=1e-5):
                raise DriverError(source, "pose", "the scan pose is not a rigid transform")
            self.pose = pose
        return self

    def grid_shape(self) -> tuple[int, int] | None:
        """(rows, columns) of the scanner grid, or None."""
        if self.row is None:
            return None
        return int(self.row.max()) + 1, int(self.column.max()) + 1
