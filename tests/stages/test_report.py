"""The report stage: one self-contained, deterministic HTML page per site, on a synthetic site (every
kind of pair: failed, fallback, retried, FBR override), on the demo's results and on a site without a
camera (3dtk-dat); the stage script from the command line, and a bad input."""

import base64
import json
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from scanflow.config import load_site
from scanflow.files import read_json
from scanflow.report import build_report, cm, gather_inputs, read_benchmarks

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "report.py"
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}
PNG = b"\x89PNG\r\n\x1a\n"


class Page(HTMLParser):
    """Parses the page and records what a test checks: unbalanced or misnested tags, images, links,
    scripts, the text of every table row and of every section."""

    def __init__(self, text: str):
        super().__init__(convert_charrefs=True)
        self.stack, self.errors, self.images, self.links, self.scripts = [], [], [], [], 0
        self.rows, self._row, self.sections, self.absent = [], None, [], []
        self.feed(text)
        self.close()
        if self.stack:
            self.errors.append(f"unclosed: {self.stack}")

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs)
        if tag in ("a", "link") and "href" in attrs:
            self.links.append(attrs["href"])
        if tag == "script":
            self.scripts += 1
        if tag == "tr":
            self._row = []
        if tag in ("td", "th") and self._row is not None:
            self._row.append("")  # an empty cell stays a cell
        if tag == "section":
            self.sections.append(attrs.get("id"))
            if "absent" in attrs.get("class", ""):
                self.absent.append(attrs.get("id"))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'} at line {self.getpos()[0]}")
            return
        self.stack.pop()
        if tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._row and self.stack and self.stack[-1] in ("td", "th"):
            self._row[-1] += data

    def row(self, first: str) -> list[str]:
        found = [r for r in self.rows if r and r[0] == first]
        assert found, f"no table row starts with {first!r}"
        return found[0]


def check_page(text: str) -> Page:
    page = Page(text)
    assert not page.errors, page.errors[:5]
    assert text.startswith("<!DOCTYPE html>")
    assert page.scripts == 0 and "<script" not in text
    assert not re.search(r'(src|href)="(https?:|//)', text), "the page must not load anything from the network"
    for img in page.images:  # every figure embedded, and a real PNG
        assert img["src"].startswith("data:image/png;base64,"), img["src"][:40]
        assert base64.b64decode(img["src"].split(",", 1)[1]).startswith(PNG)
        assert img.get("alt")
    assert all(href.startswith("#") for href in page.links)
    return page


def write_png(path: Path) -> Path:
    fig = Figure(figsize=(2, 1.5), dpi=50)
    fig.subplots().plot([0, 1, 1, 0, 0], [0, 0, 1, 1, 0])
    fig.savefig(path, format="png", metadata={"Software": None})
    return path


# -- a synthetic site ---------------------------------------------------------------------------------


def _pair(a, b, start, status="registered", kind="sequential", reason=None, rms=0.02):
    record = {"pair": [a, b], "kind": kind, "start": start, "status": status, "reason": reason}
    if status == "registered":
        record |= {"overlap": 0.6, "rms_m": rms}
    return record


@pytest.fixture
def synthetic(tmp_path):
    scans = ["s0", "s1", "s2", "s3", "s4"]
    metrics = {
        "import": {"scans": 5, "points_total": 500},
        "registration": {
            "pairs": {
                "total": 6,
                "registered": 4,
                "failed": [["s2", "s3", "fbr: too few matches; icp: overlap 3% < 10% & low"]],
            },
            "fbr_inliers": {"min": 14, "median": 80.0},
            "global_rms_m": 0.0213,
            "overlap_residual": [
                {"pair": ["s0", "s1"], "kept_fraction": 0.8123, "mean_m": 0.012345},
                {"pair": ["s1", "s2"], "kept_fraction": 0.5, "mean_m": 0.04321},
                {"pair": ["s3", "s4"], "kept_fraction": 0.25, "mean_m": 0.0611},
            ],
        },
        "camera": {
            "intrinsics_rms_px": 0.5,
            "intrinsics": {
                "model": "OPENCV",
                "fx": 1000.0,
                "fy": 1001.0,
                "cx": 500.0,
                "cy": 400.0,
                "dist": [0.1, -0.01, 0, 0, 0],
            },
            "days": {
                "d1": {"reprojection_px": {"mean": 0.123, "max": 0.456}, "captures_used": 2},
                "d2": {"reprojection_px": {"mean": 0.222, "max": 0.333}, "captures_used": 1},
            },
        },
        "colour": {
            "points": 200,
            "coloured": 120,
            "hidden": 10,
            "seen_by_no_photo": 80,
            "stage_seconds": 1.0,
            "tests_per_second": 1e6,
        },
        "evaluation": {
            "registration": {
                "prior": {
                    "trans_err_m": {"median": 0.0, "p90": 1.0, "max": 2.0},
                    "rot_err_deg": {"median": 0.0, "p90": 5.0, "max": 10.0},
                },
                "icp": {
                    "trans_err_m": {"median": 0.001, "p90": 0.002, "max": 0.003},
                    "rot_err_deg": {"median": 0.01, "p90": 0.02, "max": 0.03},
                },
            },
            "colour": {
                "wrong_colour_fraction": {"with_test": 0.00018153, "without_test": 0.005},
                "coverage_of_visible": 0.99,
            },
        },
    }
    icp = {
        "initial_source": "fbr",
        "pairs": [
            _pair("s0", "s1", "fbr", rms=0.0111),
            _pair("s1", "s2", "odometry", rms=0.0222),
            _pair("s2", "s3", "odometry", status="failed", reason="overlap 3% < 10% & low"),
            _pair("s3", "s4", "chain", rms=0.0333),
            _pair("s0", "s4", "odometry", kind="reconnect", rms=0.0444),
        ],
        "attempts": [_pair("s1", "s4", "odometry", status="failed", kind="reconnect", reason="degenerate <geometry>")],
        "unplaced": [],
    }
    graph = {"edges": [{"pair": ["s0", "s2"], "kind": "loop", "source": "icp poses", "overlap": 0.4}], "failed": []}
    glob = {
        "edges": [
            {"pair": ["s0", "s1"], "rms_m": 0.0199, "rms_before_m": 0.02, "status": "ok"},
            {"pair": ["s0", "s2"], "rms_m": 0.0299, "rms_before_m": 0.03, "status": "ok"},
        ]
    }
    fbr = {
        "pairs": [
            {"pair": ["s0", "s1"], "inliers": 80, "status": "registered"},
            {"pair": ["s1", "s2"], "inliers": 5, "status": "failed"},
        ]
    }
    capture = {
        "id": "d1-cal0",
        "used": True,
        "found_in_photo": True,
        "found_in_scan": True,
        "head_angle_rad": 0.5,
        "reprojection_px": {"mean": 0.2, "max": 0.4},
    }
    camera = {
        "intrinsics": {
            "rms_px": 0.5,
            "images": [
                {"file": "b0.jpg", "found": True, "error_px": 0.4},
                {"file": "b1.jpg", "found": False, "error_px": None},
            ],
        },
        "extrinsics": {
            "d1": {"captures": [capture, capture | {"id": "d1-cal1", "used": False, "reprojection_px": None}]},
            "d2": {"captures": [capture | {"id": "d2-cal0"}]},
        },
    }
    colour = {
        s: {"points": 40, "coloured": 24, "hidden": 2, "seen_by_no_photo": 16, "photos": 3, "stage_seconds": 0.2}
        for s in scans
    }
    bench = tmp_path / "benchmarks"
    header = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
    for rel, rows in {
        "icp.tsv": ["12.5\t0:00:12\t300.5"],
        "import/s0.tsv": ["1.0\t0:00:01\t100.0"],
        "import/s1.tsv": ["3.0\t0:00:03\tNA"],
        "import/calibration/c0.tsv": ["0.5\t0:00:00\t50.0"],
        "colour/s0.tsv": ["2.0\t0:00:02\t200.0", "4.0\t0:00:04\t250.0"],
    }.items():
        (bench / rel).parent.mkdir(parents=True, exist_ok=True)
        (bench / rel).write_text(header + "".join(r + "\t1\t1\t1\t0\t0\t50\t1\n" for r in rows))
    site = {
        "id": "synth",
        "name": "Synthetic <site> & co",
        "monument": "A test room",
        "location": "Nowhere",
        "crs": None,
        "instruments": {"scanner": {"make": "ACME", "model": "S-1", "serial": None}},
    }
    days = [
        {"id": "d1", "date": "2026-01-02", "scans": [{"id": s} for s in scans[:3]]},
        {"id": "d2", "scans": [{"id": s} for s in scans[3:]]},
    ]
    imports = {"s3": {"day": "d2", "points": 100, "driver_meta": {"acquired": "2026-01-03T10:00:00Z"}}}
    return dict(
        site=site,
        metrics=metrics,
        floorplan_png=write_png(tmp_path / "floorplan.png"),
        registration={"icp": icp, "graph": graph, "global": glob, "fbr": fbr},
        camera=camera,
        colour=colour,
        evaluation=metrics["evaluation"],
        evaluation_topview=write_png(tmp_path / "topview.png"),
        benchmarks=read_benchmarks(bench),
        days=days,
        imports=imports,
        fbr_overrides=[["s0", "s1"]],
    )


def test_read_benchmarks(synthetic):
    b = synthetic["benchmarks"]
    assert list(b) == ["colour", "icp", "import"]
    assert b["icp"] == [("icp", 12.5, 300.5)]
    assert b["import"] == [("calibration/c0", 0.5, 50.0), ("s0", 1.0, 100.0), ("s1", 3.0, None)]
    assert b["colour"] == [("s0", 3.0, 250.0)]  # repeat(): mean time, largest memory


def test_synthetic_page(synthetic):
    text = build_report(**synthetic)
    page = check_page(text)
    assert text == build_report(**synthetic), "the same inputs must give the same bytes"
    assert page.absent == [] and page.sections == [
        "scans",
        "floorplan",
        "registration",
        "calibration",
        "colouring",
        "evaluation",
        "runtime",
    ]
    # floor plan, registration, calibration, colouring, truth errors, top view, run time
    assert len(page.images) == 7
    assert synthetic["floorplan_png"].read_bytes() == base64.b64decode(page.images[0]["src"].split(",", 1)[1])
    assert "<title>scanflow report: Synthetic &lt;site&gt; &amp; co</title>" in text
    assert page.row("d1")[:2] == ["d1", "2026-01-02"] and page.row("d2")[:2] == ["d2", "2026-01-03"]  # date from import
    # every ICP pair with its numbers: start, residual (cm, 2 decimals), kept fraction, FBR inliers, global RMS
    assert page.row("s0\u2013s1") == [
        "s0\u2013s1",
        "sequential",
        "fbr (FBR override)",
        "registered",
        "60.0%",
        "1.11",
        "1.23",
        "0.812",
        "80",
        "1.99",
        "",
    ]
    assert page.row("s1\u2013s2")[2:7] == ["odometry", "registered", "60.0%", "2.22", cm(0.04321)]
    assert page.row("s3\u2013s4")[2] == "chain" and page.row("s3\u2013s4")[6] == "6.11"
    failed = page.row("s2\u2013s3")
    assert failed[3] == "failed" and failed[-1] == "fbr: too few matches; icp: overlap 3% < 10% & low"
    assert "overlap 3% &lt; 10% &amp; low" in text and "degenerate &lt;geometry&gt;" in text  # escaped
    assert page.row("s0\u2013s4")[1] == "reconnect"
    assert page.row("s0\u2013s2")[1:] == ["loop", "40.0%", "3.00", "2.99", "ok"]  # a graph edge ICP did not make
    assert page.row("global RMS (cm)") == ["global RMS (cm)", "2.13"]
    # calibration per day and capture, colouring per scan, truth errors, run time per stage
    assert ["d1", "2", "0.123", "0.456", "calibrated"] in page.rows
    assert ["d1", "d1-cal1", "no", "yes", "yes", "-", "-", "28.65"] in page.rows
    assert page.row("s4")[:4] == ["s4", "40", "3", "24"]
    assert ["icp", "- / -", "0.10", "0.20", "0.30", "0.010", "0.020", "0.030"] in page.rows
    assert ["wrong colour (share of coloured points)", "0.0182%", "0.5%"] in page.rows
    assert ["import", "3", "4.50", "3.00", "s1", "100.0"] in page.rows
    assert ["colour", "1", "3.00", "3.00", "s0", "250.0"] in page.rows


def test_sections_of_stages_that_did_not_run(synthetic):
    text = build_report(
        site=synthetic["site"], metrics={"import": synthetic["metrics"]["import"]}, days=synthetic["days"]
    )
    page = check_page(text)
    assert page.images == []
    assert page.absent == ["floorplan", "registration", "calibration", "colouring", "evaluation", "runtime"]
    for line in (
        "The registration stages (fbr, icp, graph, global) did not run for this site.",
        "The camera stages (intrinsics, cocalibrate) did not run for this site.",
        "The colour stage did not run for this site.",
        "This site has no ground truth (the evaluate stage did not run).",
        "No floor plan: the floorplan stage did not run for this site.",
    ):
        assert line in text
    assert check_page(build_report(site={"id": "x", "name": "x"}, metrics={})).absent[0] == "scans"


# -- the real results ---------------------------------------------------------------------------------


def _site(name: str) -> tuple[dict, dict, Path]:
    results = REPO / "results" / name
    if not (results / "report" / "metrics.json").is_file():
        pytest.skip(f"results/{name}/report/metrics.json not found: run `make run SITE={name}` first")
    config = load_site(REPO / "config" / "sites" / f"{name}.yaml")
    return config, read_json(results / "report" / "metrics.json"), results


def test_demo_page(tmp_path):
    config, metrics, results = _site("demo")
    inputs = gather_inputs(results, config)
    floorplan = results / "report" / "floorplan.png"
    floorplan = floorplan if floorplan.is_file() else write_png(tmp_path / "floorplan.png")
    text = build_report(site=config["site"], metrics=metrics, floorplan_png=floorplan, **inputs)
    page = check_page(text)
    assert text == build_report(site=config["site"], metrics=metrics, floorplan_png=floorplan, **inputs)
    assert page.absent == []
    assert base64.b64decode(page.images[0]["src"].split(",", 1)[1]) == floorplan.read_bytes()
    # floor plan, registration, pose uncertainty, calibration, colouring, truth errors, top view, run time
    assert len(page.images) == 8
    assert "Pose uncertainty (global registration, 1 sigma" in text
    for scan in (s["id"] for d in config["days"] for s in d["scans"]):
        assert page.row(scan)[0] == scan  # the scans table (and the colouring table)
    residual = {tuple(r["pair"]): r for r in metrics["registration"]["overlap_residual"]}
    for pair in inputs["registration"]["icp"]["pairs"]:
        row = page.row(f"{pair['pair'][0]}\u2013{pair['pair'][1]}")
        assert row[3] == pair["status"]
        assert row[5] == cm(pair["rms_m"])
        if tuple(pair["pair"]) in residual:  # the summary's number, as printed (cm, 2 decimals)
            assert row[6] == f"{100 * residual[tuple(pair['pair'])]['mean_m']:.2f}"
    for day, d in metrics["camera"]["days"].items():
        rep = d["reprojection_px"]
        assert [day, str(d["captures_used"]), f"{rep['mean']:.3f}", f"{rep['max']:.3f}", "calibrated"] in page.rows
    glob = metrics["evaluation"]["registration"]["global"]["trans_err_m"]
    assert page.row("global")[2] == f"{100 * glob['median']:.2f}"
    assert "Simulated Roman house (demo)" in text and "2026-05-05" in text


def test_site_without_camera():
    config, metrics, results = _site("3dtk-dat")
    inputs = gather_inputs(results, config)
    assert "camera" not in metrics and inputs["camera"] == {} and inputs["colour"] == {}
    text = build_report(site=config["site"], metrics=metrics, **inputs)
    page = check_page(text)
    assert {"calibration", "colouring"} <= set(page.absent) and "registration" not in page.absent
    assert "The camera stages (intrinsics, cocalibrate) did not run for this site." in text
    for pair in metrics["registration"]["overlap_residual"]:
        assert page.row(f"{pair['pair'][0]}\u2013{pair['pair'][1]}")[6] == cm(pair["mean_m"])


def test_stage_script(tmp_path):
    config, metrics, results = _site("3dtk-dat")
    out = tmp_path / "report" / "index.html"
    args = [
        sys.executable,
        str(SCRIPT),
        "--site-config",
        str(REPO / "config" / "sites" / "3dtk-dat.yaml"),
        "--metrics",
        str(results / "report" / "metrics.json"),
        "--results",
        str(results),
        "--out",
        str(out),
    ]
    done = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    check_page(out.read_text())
    assert [p.name for p in out.parent.iterdir()] == ["index.html"]  # no temporary file left
    # a missing input: one line naming the file, exit code 2, no page
    bad = subprocess.run(args[:5] + [str(tmp_path / "none.json")] + args[6:], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "none.json: file not found" in bad.stderr and not out.exists()
    assert json.loads((results / "report" / "metrics.json").read_text()) == metrics  # inputs untouched


def test_pose_uncertainty_is_shown_per_scan(synthetic):
    """poses/global_covariance.json (CONTRACT.md: rotation rad first, then translation m) as a figure and
    a table: position sigma = sqrt(trace of the translation block), rotation sigma likewise, in degrees."""
    cov = {"s0": np.zeros((6, 6)).tolist(), "s1": np.diag([1e-6, 1e-6, 4e-6, 4e-6, 9e-6, 12e-6]).tolist()}
    registration = dict(synthetic["registration"], covariance=cov)
    registration["global"] = dict(registration["global"], covariance_sigma_m=0.0123)
    page = check_page(build_report(**(synthetic | {"registration": registration})))
    assert len(page.images) == 8  # the seven of the synthetic page and the uncertainty figure
    assert page.row("s1")[1:] == ["5.00", f"{np.degrees(np.sqrt(6e-6)):.4f}"]  # sqrt(25e-6) m = 5 mm
    assert page.row("s0")[1:] == ["0.00", "0.0000"]
    assert "1.23 cm per axis" in build_report(**(synthetic | {"registration": registration}))
