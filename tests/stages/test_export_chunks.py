"""Issue #19's guard on the export: a scan larger than one write chunk is converted and written chunk by
chunk, and every point comes back, in the same order and with the same values as from a one-chunk run, in
the merged LAZ, the per-scan LAZ, the COPC, the PLY and the E57."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest

from scanflow import se3
from scanflow.scanfile import read_scan

REPO = Path(__file__).resolve().parents[2]
POINTS = 20_000  # per scan; chunks of 7000: three chunks a scan, the last one short


def _bench_export():
    spec = importlib.util.spec_from_file_location("bench_export_for_chunks", REPO / "bench" / "export.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    work = tmp_path_factory.mktemp("chunks")
    campaign = _bench_export().generate(work, 2, POINTS)
    out = {}
    for name, extra in (("chunked", ["--chunk-points", "7000"]), ("whole", [])):
        args = [a if a != str(work / "export") else str(work / name) for a in campaign["args"]] + extra
        proc = subprocess.run([sys.executable, str(REPO / "stages" / "export.py"), *args], cwd=REPO,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[name] = work / name
    return work, out


def test_every_point_comes_back_from_a_chunked_export(exports, copc_matches_laz):
    work, out = exports
    poses = {s: np.asarray(T, float) for s, T in json.loads((work / "poses" / "global.json").read_text()).items()}
    ids = sorted(poses)
    chunked = laspy.read(out["chunked"] / "bench-export.laz")
    assert chunked.header.point_count == 2 * POINTS
    # the input, scan by scan, moved into the site frame, in the file's order
    source = [read_scan(work / "scans" / f"{s}.ply") for s in ids]
    expected = np.vstack([se3.transform_points(poses[s], scan.xyz) for s, scan in zip(ids, source)])
    got = np.column_stack([chunked.x, chunked.y, chunked.z])
    assert np.abs(got - expected).max() <= 0.5e-4 + 1e-9  # LAS's 0.1 mm integers
    assert np.array_equal(np.asarray(chunked.reflectance), np.concatenate([s.reflectance for s in source]))
    assert np.array_equal(np.asarray(chunked.scan_row), np.concatenate([s.row for s in source]))
    # the same records as when each scan is one chunk
    whole = laspy.read(out["whole"] / "bench-export.laz")
    assert chunked.points.array.tobytes() == whole.points.array.tobytes()
    for s in ids:
        a, b = laspy.read(out["chunked"] / "scans" / f"{s}.laz"), laspy.read(out["whole"] / "scans" / f"{s}.laz")
        assert a.header.point_count == POINTS and a.points.array.tobytes() == b.points.array.tobytes()
    copc_matches_laz(out["chunked"] / "bench-export.copc.laz", out["chunked"] / "bench-export.laz")
    for other in ("bench-export.ply", "bench-export.copc.laz"):
        assert (out["chunked"] / other).read_bytes() == (out["whole"] / other).read_bytes(), other


def test_the_e57_holds_every_point_of_a_chunked_export(exports):
    import pye57

    work, out = exports
    e57 = pye57.E57(str(out["chunked"] / "bench-export.e57"))
    try:
        for k, s in enumerate(sorted(json.loads((work / "poses" / "global.json").read_text()))):
            data = e57.read_scan_raw(k, ignore_unsupported_fields=True)
            scan = read_scan(work / "scans" / f"{s}.ply")
            xyz = np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]])
            assert len(xyz) == POINTS and np.abs(xyz - scan.xyz).max() <= 0.5e-4 + 1e-9
    finally:
        e57.close()


def test_a_chunk_size_that_is_not_a_count_is_refused(exports):
    work, _ = exports
    args = ["--site-config", str(work / f"{_bench_export().SITE_ID}.yaml"), "--poses", str(work / "poses" / "global.json"),
            "--scans", str(work / "scans" / "scan000.ply"), "--summaries", str(work / "import" / "scan000.json"),
            "--out", str(work / "bad"), "--chunk-points", "0"]  # fmt: skip
    proc = subprocess.run([sys.executable, str(REPO / "stages" / "export.py"), *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode != 0 and "--chunk-points" in proc.stderr and "got 0" in proc.stderr, proc.stderr[-2000:]
    assert not (work / "bad").exists()
