"""Shared fixtures: where the real data sets are (and a skip with a clear message where they are not), and
the tiny simulated site run once per session for the tests that need it, and the check that a COPC
file holds what its plain LAZ holds."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """``$SCANFLOW_DATA``, default ``../shared/data`` beside the checkout (CONTRACT.md)."""
    return Path(os.environ.get("SCANFLOW_DATA", REPO.parent / "shared" / "data")).resolve()


@pytest.fixture
def shared_data():
    """Return a function ``shared_data('3dtk_dat')`` giving that data set's folder, or skipping."""

    def get(name: str) -> Path:
        folder = data_root() / name
        if not folder.is_dir():
            pytest.skip(
                f"real data set {name!r} not found at {folder}: put ../shared/data beside the checkout "
                "or point SCANFLOW_DATA at a folder that holds it"
            )
        return folder

    return get


# -- the tiny simulated site, run once per session -------------------------------------------------------
TINY_SITE = REPO / "config" / "sites" / "tiny.yaml"
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))


def tiny_command(work: Path, *extra: str) -> list[str]:
    """The plain run of the tiny site in the working directory ``work`` (two cores, the repo's Snakefile)."""
    return [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--configfile", str(TINY_SITE),
            "--cores", "2", *extra]  # fmt: skip


@dataclass(frozen=True)
class TinyRun:
    work: Path  # the working directory (.snakemake/ is there)
    results: Path  # work/results/tiny
    log: str  # what Snakemake printed
    seconds: float

    def command(self, *extra: str) -> list[str]:
        """The same Snakemake call in the same working directory, with ``extra`` arguments."""
        return tiny_command(self.work, *extra)


@pytest.fixture(scope="session")
def tiny_reference(tmp_path_factory) -> TinyRun:
    """One clean, uninterrupted run of the whole tiny site, shared by every test that compares another
    way of running it (a second run, kill-and-resume, SLURM, the stage image) with the plain one, and
    by the end-to-end checks on its outputs: about a minute, paid once. Tests only read it."""
    work = tmp_path_factory.mktemp("tiny-reference")
    start = time.monotonic()
    proc = subprocess.run(tiny_command(work), capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return TinyRun(work, work / "results" / "tiny", proc.stdout + proc.stderr, time.monotonic() - start)


def tiny_import_targets() -> list[str]:
    """What the camera tests read from results/tiny/ in the repo, beside the simulated raw files and truth:
    the imported scans and calibration captures and every photo summary. Made by the simulate and import jobs
    alone (about 20 s), not the whole site; a full `make run SITE=tiny` leaves the same files."""
    from scanflow import config as site_config

    cfg = site_config.load_site(TINY_SITE)
    results = f"results/{cfg['site']['id']}/import"
    captures, scans = [c["id"] for c in site_config.captures(cfg)], [s["id"] for s in site_config.scans(cfg)]
    return ([f"{results}/{s}.ply" for s in scans] + [f"{results}/calibration/{c}.ply" for c in captures]
            + [f"{results}/photos/{i}.json" for i in captures + scans])  # fmt: skip


@pytest.fixture(scope="session")
def tiny_imported() -> Path:
    """results/tiny/ in the repo with its raw files, truth and imported calibration captures and photos."""
    results = REPO / "results" / "tiny"
    targets = tiny_import_targets()
    if not (results / "truth" / "calibration.json").exists() or not all((REPO / t).exists() for t in targets):
        proc = subprocess.run(tiny_command(REPO, *targets, "-q"), cwd=REPO, capture_output=True, text=True,
                              timeout=900)  # fmt: skip
        if proc.returncode != 0:
            pytest.fail(f"generating results/tiny up to its imports failed:\n{(proc.stdout + proc.stderr)[-3000:]}")
    return results


def _sorted_records(array) -> np.ndarray:
    """Point records in one order whatever order a file stored them in (for comparing two files)."""
    order = np.lexsort([array[f] for f in ("intensity", "gps_time", "point_source_id", "Z", "Y", "X")])
    return array[order]


def check_copc_matches_laz(copc_path: Path, laz_path: Path) -> dict:
    """The COPC file holds the LAZ's points, header and VLRs, and answers queries by bounds and level as
    the COPC spec says: laspy's COPC reader and copclib (an independent implementation) both read it."""
    import copclib
    import laspy

    laz = laspy.read(laz_path)
    with laspy.CopcReader.open(str(copc_path)) as reader:
        header, info = reader.header, reader.copc_info
        assert header.point_count == laz.header.point_count
        assert np.array_equal(header.offsets, laz.header.offsets) and np.array_equal(header.scales, laz.header.scales)
        assert header.parse_crs().equals(laz.header.parse_crs())
        assert list(header.point_format.extra_dimension_names) == list(laz.header.point_format.extra_dimension_names)
        ours = {(v.record_id): v.record_data for v in header.vlrs if v.user_id == "scanflow"}
        assert ours == {v.record_id: v.record_data for v in laz.header.vlrs if v.user_id == "scanflow"}
        assert np.allclose(header.mins, laz.header.mins) and np.allclose(header.maxs, laz.header.maxs)
        everything = reader.query()
        assert _sorted_records(everything.array).tobytes() == _sorted_records(laz.points.array).tobytes()
        # by bounds: the middle of the model in x and y, every height
        low, high = laz.header.mins, laz.header.maxs
        box_low, box_high = low + (high - low) * [0.3, 0.3, -0.1], low + (high - low) * [0.7, 0.7, 1.1]
        part = reader.query(bounds=laspy.copc.Bounds(box_low, box_high))
        # laspy keeps a point when its stored integers lie within the box's, rounded: the same test here
        lo_int = np.round((box_low - laz.header.offsets) / laz.header.scales).astype(np.int64)
        hi_int = np.round((box_high - laz.header.offsets) / laz.header.scales).astype(np.int64)
        stored = np.column_stack([laz.X, laz.Y, laz.Z]).astype(np.int64)
        inside = np.all((stored >= lo_int) & (stored <= hi_int), axis=1)
        assert 0 < len(part) < len(laz.points)
        assert _sorted_records(part.array).tobytes() == _sorted_records(laz.points.array[inside]).tobytes()
        # by level: level 0 is a thinned copy, at most one point per root cell; the levels add up to all
        root = reader.query(level=0)
        cell = 2 * info.halfsize / 128
        corner = info.center - info.halfsize
        cells = np.floor((np.column_stack([root.x, root.y, root.z]) - corner) / cell).astype(np.int64)
        if len(root) < len(laz.points):
            assert len(np.unique(cells, axis=0)) == len(root)
        levels = [len(reader.query(level=d)) for d in range(0, 14)]
        assert sum(levels) == len(laz.points)
    # copclib: every node's points lie inside its voxel, every node's parent is in the hierarchy
    copc = copclib.FileReader(str(copc_path))
    nodes = copc.GetAllNodes()
    keys = {(n.key.d, n.key.x, n.key.y, n.key.z) for n in nodes}
    cube = copc.copc_config.copc_info  # the spec's cube (copclib's Box(key, header) assumes one at the header's min)
    corner = np.array([cube.center_x, cube.center_y, cube.center_z]) - cube.halfsize
    eps = 1e-9 + copc.copc_config.las_header.scale.x
    for n in nodes:
        d, x, y, z = n.key.d, n.key.x, n.key.y, n.key.z
        assert d == 0 or (d - 1, x // 2, y // 2, z // 2) in keys
        size = 2 * cube.halfsize / 2**d
        points = copc.GetPoints(n)
        xyz = np.column_stack([np.asarray(points.x), np.asarray(points.y), np.asarray(points.z)])
        assert len(xyz) == n.point_count
        low = corner + size * np.array([x, y, z])
        assert np.all(xyz >= low - eps) and np.all(xyz <= low + size + eps)
    assert sum(n.point_count for n in nodes) == len(laz.points)
    return {"nodes": len(nodes), "levels": levels}


@pytest.fixture
def copc_matches_laz():
    return check_copc_matches_laz
