"""bench/scale.py's arithmetic on made-up job records: which jobs are per scan, per pair or per run, the
ratio targets, the straight-line projection, and the dense family's configs (its first N scans)."""

import importlib.util
from pathlib import Path

import pytest
import yaml

from scanflow.config import load_site

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scale():
    spec = importlib.util.spec_from_file_location("bench_scale", REPO / "bench" / "scale.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(n, per_scan_s, icp_s, export_s, export_mb):
    jobs = [{"stage": "import", "job": f"import/scan{k:03d}", "wall_s": per_scan_s, "cpu_s": per_scan_s,
             "rss_mb": 900.0} for k in range(n)]  # fmt: skip
    jobs += [{"stage": "import/photos", "job": "import/photos/day1", "wall_s": 2.0, "cpu_s": 1.0, "rss_mb": 50.0},
             {"stage": "icp", "job": "icp", "wall_s": icp_s * (n - 1), "cpu_s": 1.0, "rss_mb": 1500.0},
             {"stage": "export", "job": "export", "wall_s": export_s, "cpu_s": 1.0, "rss_mb": export_mb}]  # fmt: skip
    return {"scans": n, "site": f"dense-{n}", "wall_s": 1.0, "cpu_s": 1.0, "simulate_s": 1.0, "jobs": jobs,
            "points": [10_000_000] * n, "pairs": n - 1}  # fmt: skip


def test_units_ratios_and_projection(scale, capsys):
    stages = scale.per_stage(_run(2, 10.0, 4.0, 6.0, 800.0))
    assert stages["import"]["unit"] == "scan" and stages["import"]["per_unit_s"] == 10.0
    assert stages["import/photos"]["unit"] == "run"  # a day's job, not a scan's
    assert stages["icp"]["unit"] == "pair" and stages["icp"]["per_unit_s"] == 4.0
    missed = scale.report([_run(2, 10.0, 4.0, 6.0, 800.0), _run(8, 14.0, 4.2, 18.0, 1100.0)])
    out = capsys.readouterr().out
    # import: 14 / 10 s a scan (x1.4) misses; ICP x1.05 holds; export memory x1.375 above 500 MB misses
    assert missed == ["import CPU time per scan x1.40 > 1.3", "export memory x1.38 > 1.25"]
    # export grows 6 -> 18 s from 2 to 8 scans: 2 s a scan, 2 + 2 x 59 = 120 s at 59 scans
    assert scale.linear(6.0, 18.0, 2, 8, 59) == pytest.approx(120.0)
    # 2 cores: 14 x 59 / 2 = 413 s, ICP 4.2 x 58 = 243.6 s, the rest on the line: 120 + 2 (photos) = 122 s
    assert "= **13 min** (target 60 min)" in out
    assert "| export per scan | 2.2 s | 3 s | met |" in out


def test_the_family_is_the_dense_site_cut_to_its_first_scans(scale, tmp_path):
    path, site_id = scale.family_config(4, 0.5, tmp_path)
    config = load_site(path)
    assert site_id == "dense-4" == config["site"]["id"]
    assert [s["id"] for d in config["simulation"]["days"] for s in d["scans"]] == [f"scan{k:03d}" for k in range(4)]
    assert config["simulation"]["scanner"]["step_deg"] == 0.5
    dense = yaml.safe_load((REPO / "bench" / "sites" / "dense.yaml").read_text())
    assert dense["simulation"]["scanner"]["step_deg"] == 0.06 and len(dense["simulation"]["days"][0]["scans"]) == 8
    with pytest.raises(SystemExit, match="outside 2 .. 8"):
        scale.family_config(9, 0.5, tmp_path)
