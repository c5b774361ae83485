"""The import stage standalone, through its command line, on the real 3DTK scans."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from scanflow.scanfile import read_scan

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "import.py"


def run_import(tmp_path, raw, *extra):
    out_scan, out_summary = tmp_path / "out" / "s.ply", tmp_path / "out" / "s.json"
    cmd = [sys.executable, str(SCRIPT), str(raw), "--scan-id", "scan001", "--day", "day1",
           "--out-scan", str(out_scan), "--out-summary", str(out_summary), *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True), out_scan, out_summary


def test_import_3dtk_scan_with_pose(tmp_path, shared_data):
    folder = shared_data("3dtk_dat")
    proc, out_scan, out_summary = run_import(
        tmp_path, folder / "scan001.3d", "--driver", "3dtk-uos", "--pose-file", str(folder / "scan001.pose"),
        "--pose-driver", "3dtk-pose",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out_summary.read_text())
    assert summary["points"] == 81360
    assert summary["fields"] == ["x", "y", "z"]
    assert sum(summary["range_histogram"]["counts"]) == 81360
    assert len(summary["range_histogram"]["edges_m"]) == 33
    assert summary["source"]["sha256"] == __import__("hashlib").sha256((folder / "scan001.3d").read_bytes()).hexdigest()
    T = np.array(summary["pose_prior"]["T_site_scan"])
    assert summary["pose_prior"]["source"] == "3dtk-pose"
    assert np.allclose(T[:3, 3], [1.56917, 0.0310605, -0.0750803], atol=1e-7)
    scan = read_scan(out_scan)
    assert len(scan) == 81360 and scan.meta["scan_id"] == "scan001" and scan.meta["day"] == "day1"
    assert np.allclose(scan.pose, T)
    bbox = np.array([summary["bbox"]["min"], summary["bbox"]["max"]])
    assert np.allclose(bbox, [scan.xyz.min(axis=0), scan.xyz.max(axis=0)])
    assert "read 81360 points" in proc.stderr


def test_bad_input_gives_one_line_and_no_output(tmp_path, shared_data):
    raw = (shared_data("3dtk_dat") / "scan001.3d").read_bytes()
    broken = tmp_path / "broken.3d"
    broken.write_bytes(raw[:1000] + b"12.5 nan?x 3\n" + raw[1000:2000])
    proc, out_scan, out_summary = run_import(tmp_path, broken, "--driver", "3dtk-uos")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "broken.3d: line" in errors[0] and "Traceback" not in proc.stderr
    assert not out_scan.exists() and not out_summary.exists()
    assert not list((tmp_path / "out").glob("*")) if (tmp_path / "out").exists() else True


def test_config_prior_wins_over_pose_file(tmp_path, shared_data):
    folder = shared_data("3dtk_dat")
    prior = [[1, 0, 0, 9], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    proc, _, out_summary = run_import(
        tmp_path, folder / "scan001.3d", "--driver", "3dtk-uos", "--pose-file", str(folder / "scan001.pose"),
        "--pose-driver", "3dtk-pose", "--prior", json.dumps(prior),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out_summary.read_text())
    assert summary["pose_prior"] == {"T_site_scan": prior, "source": "config"}


def test_help_runs():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--driver" in proc.stdout
