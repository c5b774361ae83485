"""`make site FROM=<folder>` (scanflow/site_folder.py): a site file from a folder of raw files, which
validates and runs to the end: on the shared E57 and 3DTK folders, and on a multi-scan E57 written here
from the tiny site's raw scans (one E57 holding a campaign, as vendors' software exports it)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from scanflow import se3, site_folder
from scanflow.config import load_site
from scanflow.errors import ScanflowError

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))


def run_to_the_end(site_file: Path, work: Path) -> Path:
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--configfile", str(site_file),
           "--cores", "2"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    results = work / "results" / site_file.stem
    assert (results / "deposit" / "bagit.txt").is_file() and (results / "export" / "export.json").is_file()
    return results


def test_a_folder_of_mixed_files(tmp_path):
    raw = tmp_path / "campaign"
    (raw / "station2").mkdir(parents=True)
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-5, 5, (500, 3))
    (raw / "station1.xyz").write_text("//X Y Z Intensity\n" + "".join(f"{x} {y} {z} {i}\n" for (x, y, z), i in
                                                                        zip(xyz, rng.integers(0, 255, 500))))  # fmt: skip
    (raw / "plain.xyz").write_text("".join(f"{x} {y} {z}\n" for x, y, z in xyz))
    (raw / "notes.txt").write_text("scanned on a rainy day\nby the team\n")
    (raw / "station1_p0.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (raw / "station2" / "photo.jpg").write_bytes(b"\xff\xd8")
    (raw / "lonely.png").write_bytes(b"\x89PNG")
    found = site_folder.find(raw)
    scans = {s["id"]: s for s in found.scans}
    assert sorted(scans) == ["plain", "station1"]
    assert scans["station1"]["scan"] == {"file": "station1.xyz", "driver": "ascii",
                                         "columns": ["x", "y", "z", "reflectance"], "skip_lines": 1}  # fmt: skip
    assert scans["plain"]["scan"]["columns"] == ["x", "y", "z"] and scans["plain"]["scan"]["skip_lines"] == 0
    assert scans["station1"]["photos"] == {"files": ["station1_p0.jpg"]}
    unused = dict(found.unused)
    assert "columns are not evident" in unused["notes.txt"]
    assert "no scan to go with" in unused["lonely.png"] and "no scan to go with" in unused["station2/photo.jpg"]


def test_nothing_written_when_it_cannot_be_a_site(tmp_path):
    with pytest.raises(ScanflowError, match="not a folder"):
        site_folder.write_site(tmp_path / "missing", "x", tmp_path / "x.yaml")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "README").write_text("nothing here")
    with pytest.raises(ScanflowError, match="no scan scanflow can read"):
        site_folder.write_site(tmp_path / "empty", "x", tmp_path / "x.yaml")
    assert not (tmp_path / "x.yaml").exists()
    (tmp_path / "x.yaml").write_text("kept")
    with pytest.raises(ScanflowError, match="exists already"):
        site_folder.write_site(tmp_path / "empty", "x", tmp_path / "x.yaml")
    assert (tmp_path / "x.yaml").read_text() == "kept"
    assert site_folder.main([str(tmp_path / "empty"), "--site", "y", "--out", str(tmp_path / "y.yaml")]) == 2


@pytest.mark.workflow
@pytest.mark.slow  # three whole runs (about 90 s); the folder scanning itself is tested above in the fast suite
@pytest.mark.parametrize(("folder", "scans"), [("e57_pump_libe57", 1), ("3dtk_dat", 3)])
def test_shared_folders_give_a_site_that_runs_to_the_end(shared_data, tmp_path, folder, scans):
    site = tmp_path / f"{folder.replace('_', '-')}.yaml"
    out, found = site_folder.write_site(shared_data(folder), site.stem, site)
    cfg = load_site(out)
    assert len(found.scans) == scans and cfg["raw_dir"] == f"$SCANFLOW_DATA/{folder}"
    assert out.read_text().count(site_folder.BLANK) >= 9  # every archive field is marked
    if folder == "3dtk_dat":
        assert [s["pose"]["file"] for s in cfg["days"][0]["scans"]] == ["scan000.pose", "scan001.pose", "scan002.pose"]
    results = run_to_the_end(out, tmp_path / "work")
    metrics = json.loads((results / "report" / "metrics.json").read_text())
    assert metrics["import"]["scans"] == scans


@pytest.mark.workflow
@pytest.mark.slow
def test_a_multi_scan_e57_gives_one_entry_per_scan_and_runs_to_the_end(tiny_imported, tmp_path):
    """Two tiny scans in one E57 with poses 3 cm and 0.5 deg off the truth (a rough placement, as a
    vendor's software might export them): one entry each (index 0, 1), and the run registers them."""
    from drivers import e57
    from scanflow.e57_export import E57Scan, write_e57

    truth = json.loads((tiny_imported / "truth" / "poses.json").read_text())
    ids = sorted(truth)[:2]
    raw = tmp_path / "vendor-export"
    raw.mkdir()
    off = se3.make(se3.from_axis_angle([0.0, 0.0, 1.0], np.radians(0.5))[:3, :3], [0.03, -0.02, 0.0])
    scans = []
    for k, sid in enumerate(ids):
        s = e57.read(tiny_imported / "raw" / "scans" / f"{sid}.e57")
        pose = np.array(truth[sid]) @ (off if k else np.eye(4))
        scans.append(E57Scan(name=sid, pose=pose, xyz=s.xyz, intensity=s.reflectance, row=s.row, column=s.column))
    write_e57(raw / "campaign.e57", iter(scans), iter([]), guid_seed="test:multi")
    out, found = site_folder.write_site(raw, "vendor-campaign", tmp_path / "vendor-campaign.yaml")
    entries = load_site(out)["days"][0]["scans"]
    assert [(e["id"], e["scan"]["index"]) for e in entries] == [("campaign-00", 0), ("campaign-01", 1)]
    results = run_to_the_end(out, tmp_path / "work")
    poses = {k: np.array(v) for k, v in json.loads((results / "poses" / "global.json").read_text()).items()}
    # relative pose of the two scans against the truth's (the site frame is the first scan's E57 frame)
    rel = se3.inverse(poses["campaign-00"]) @ poses["campaign-01"]
    rel_true = se3.inverse(np.array(truth[ids[0]])) @ np.array(truth[ids[1]])
    t_err, r_err = se3.pose_error(rel, rel_true)
    assert t_err < 0.01 and np.degrees(r_err) < 0.1, (t_err, np.degrees(r_err))
