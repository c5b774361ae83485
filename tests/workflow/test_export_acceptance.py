"""Issue #6's acceptance on the demo site's exported products (`make demo` writes them; CI runs it
before the tests). Everything is read back with the libraries a user would use: pye57, laspy,
plyfile, bagit, rocrate."""

import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "results" / "demo"
EXPORT = DEMO / "export"

pytestmark = pytest.mark.skipif(not (EXPORT / "export.json").exists(), reason="run `make demo` first (no results/demo/export)")


def _scan_ids():
    days = json.loads((DEMO / "truth" / "scenario.json").read_text())["days"]
    return [s for day in days.values() for s in day]


def _global():
    return {k: np.asarray(v, float) for k, v in json.loads((DEMO / "poses" / "global.json").read_text()).items()}


def test_e57_has_every_scan_with_its_global_pose_and_every_photo():
    import pye57

    from scanflow import se3
    from scanflow.e57_export import read_e57_images

    poses, ids = _global(), _scan_ids()
    e57 = pye57.E57(str(EXPORT / "demo.e57"))
    try:
        assert e57.scan_count == len(ids)
        for i, scan_id in enumerate(ids):
            header = e57.get_header(i)
            assert header["name"].value() == scan_id
            T = se3.make(header.rotation_matrix, header.translation)
            assert np.abs(T - poses[scan_id]).max() < 1e-6
            assert header.point_count == json.loads((DEMO / "import" / f"{scan_id}.json").read_text())["points"]
    finally:
        e57.close()
    images = read_e57_images(EXPORT / "demo.e57")
    photos = sum(json.loads((DEMO / "undistort" / f"{s}.json").read_text())["count"] for s in ids)
    assert len(images) == photos == 42
    first = json.loads((DEMO / "undistort" / "scan000.json").read_text())
    jpeg = (DEMO / "undistort" / "scan000" / first["photos"][0]["file"]).read_bytes()
    assert any(im["jpeg"] == jpeg for im in images)


def test_laz_has_every_point_with_colour_and_crs():
    import laspy

    summary = json.loads((EXPORT / "export.json").read_text())
    ids = _scan_ids()
    total = sum(json.loads((DEMO / "import" / f"{s}.json").read_text())["points"] for s in ids)
    las = laspy.read(str(EXPORT / "demo.laz"))
    assert las.header.point_count == total == summary["points"]
    metrics = json.loads((DEMO / "report" / "metrics.json").read_text())
    assert metrics["export"] == {"points": total, "scans": len(ids), "images": 42}
    assert las.header.version == "1.4" and las.header.point_format.id == 7
    crs = las.header.parse_crs()
    assert crs is not None and crs.to_wkt() == summary["crs_wkt"]
    coloured = np.asarray(las.coloured).astype(bool)
    assert coloured.sum() == sum(v["coloured"] for v in summary["per_scan"].values()) > 0.3 * total
    rgb = np.column_stack([las.red, las.green, las.blue])[coloured]
    assert (rgb % 257 == 0).all() and len(np.unique(rgb // 257, axis=0)) > 1000  # real photo colours
    assert not np.column_stack([las.red, las.green, las.blue])[~coloured].any()
    assert sorted(np.unique(np.asarray(las.point_source_id))) == list(range(1, len(ids) + 1))
    # one scan's points, back in its scanner frame, match the imported scan
    from scanflow import se3
    from scanflow.scanfile import read_scan

    sel = np.asarray(las.point_source_id) == 4
    site = np.column_stack([las.x, las.y, las.z])[sel]
    local = se3.transform_points(np.linalg.inv(_global()[ids[3]]), site)
    imported = read_scan(DEMO / "import" / f"{ids[3]}.ply").xyz
    assert np.abs(local - imported).max() < 1e-4
    one = laspy.read(str(EXPORT / "scans" / f"{ids[3]}.laz"))
    assert one.header.point_count == len(imported)


def test_copc_is_the_merged_model_streamable_by_bounds_and_level(copc_matches_laz):
    """Issue #18: the COPC beside the plain LAZ holds its points, CRS, extra bytes and scan table."""
    found = copc_matches_laz(EXPORT / "demo.copc.laz", EXPORT / "demo.laz")
    summary = json.loads((EXPORT / "export.json").read_text())["copc"]
    assert found["nodes"] == summary["nodes"] > 8 and summary["points"] == sum(found["levels"])
    assert found["levels"][0] < summary["points"] / 10  # the root is a thinned copy a viewer starts with
    assert (DEMO / "deposit" / "data" / "model" / "demo.copc.laz").is_file()


def test_ply_matrices_and_frames_agree_with_the_global_poses():
    from plyfile import PlyData

    from drivers.threedtk import read_frames, read_pose

    poses, ids = _global(), _scan_ids()
    for s in ids:
        rows = [r for r in (EXPORT / "matrices" / f"{s}.txt").read_text().splitlines() if not r.startswith("#")]
        assert np.abs(np.array([[float(v) for v in r.split()] for r in rows]) - poses[s]).max() < 1e-9
        assert np.abs(read_frames(EXPORT / "frames" / f"{s}.frames")[-1][0] - poses[s]).max() < 1e-6
        assert np.abs(read_pose(EXPORT / "frames" / f"{s}.pose") - poses[s]).max() < 1e-6
    ply = PlyData.read(str(EXPORT / "demo.ply"))
    assert ply["vertex"].count == json.loads((EXPORT / "export.json").read_text())["points"]


DEPOSIT = DEMO / "deposit"


def test_deposit_validates_and_every_payload_byte_counts(tmp_path):
    import shutil

    import bagit

    from scanflow.deposit import validate_bag

    validate_bag(DEPOSIT)
    copy = tmp_path / "bag"
    shutil.copytree(DEPOSIT, copy)
    payload = sorted(p for p in (copy / "data").rglob("*") if p.is_file() and p.stat().st_size)
    assert len(payload) > 100
    for p in payload:  # one byte changed in every (non-empty) payload file: bagit must name each of them
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0x01
        p.write_bytes(bytes(data))
    with pytest.raises(bagit.BagValidationError) as failed:
        bagit.Bag(str(copy)).validate(processes=1)
    named = {d.path for d in failed.value.details if isinstance(d, bagit.ChecksumMismatch)}
    assert named == {p.relative_to(copy).as_posix() for p in payload}
    # what the archive asked for is in the bag
    data = DEPOSIT / "data"
    ids = _scan_ids()
    assert all((data / "matrices" / f"{s}.txt").is_file() for s in ids)
    assert (data / "model" / "demo.laz").is_file() and (data / "model" / "demo.e57").is_file()
    assert len(list((data / "raw" / "scans").glob("*.e57"))) == len(ids)
    ads = (data / "metadata" / "ads.txt").read_text()
    for words in ("RIEGL", "S2222-SIM", "global RMS", "2026-05-04"):
        assert words in ads, words


def test_ro_crate_lists_every_stage_that_ran():
    import subprocess
    import sys

    from rocrate.rocrate import ROCrate

    dag = subprocess.run([sys.executable, "-m", "snakemake", "--configfile", "config/sites/demo.yaml", "-n", "-F",
                          "--quiet", "rules"], cwd=ROOT, capture_output=True, text=True, check=True)
    lines = (dag.stdout + dag.stderr).splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Job stats:")) + 3  # title, header, rule
    rules = set()
    for line in lines[start:]:
        if line.startswith("total"):
            break
        rules.add(line.split()[0])
    rules -= {"all"}
    crate = ROCrate(str(DEPOSIT / "data"))
    staged = {e["name"] for e in crate.get_entities() if e.type == "SoftwareApplication"}
    assert {"simulate", "import_scan", "icp", "global_registration", "colour", "export", "deposit"} <= rules
    assert rules <= staged, sorted(rules - staged)
    actions = [e for e in crate.get_entities() if e.type == "CreateAction"]
    global_job = [a for a in actions if any(r.id == "#file:results/demo/poses/global.json" or
                                            r.id.endswith("poses/global.json") for r in (a.get("result") or []))]
    assert global_job, "the job that made the global poses is in the crate"


def test_report_and_floorplan_show_the_scans_and_graph():
    html = (DEMO / "report" / "index.html").read_text()
    summary = json.loads((DEMO / "report" / "floorplan.json").read_text())
    for s in _scan_ids():
        assert s in html and s in summary["positions"]
    assert "data:image/png;base64," in html
    assert summary["edge_counts"]["registered"] + summary["edge_counts"]["helped"] >= len(_scan_ids()) - 1
    assert (ROOT / "docs" / "img" / "floorplan-demo.png").is_file() and (ROOT / "docs" / "img" / "report-demo.png").is_file()
