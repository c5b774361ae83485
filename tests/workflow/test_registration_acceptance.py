"""Issue #4's acceptance on the simulated sites, read from a finished run's metrics.json.

These check a run of the whole workflow (`make demo`, `make run SITE=garden-house`, `make run
SITE=imperial-hall`); a site that has not been run is skipped with the command that runs it. CI runs
the demo first (.ci/run), so the demo's checks always run there.
"""

import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def metrics(site: str) -> dict:
    path = REPO / "results" / site / "report" / "metrics.json"
    if not path.is_file():
        pytest.skip(f"{site} has not been run: `make run SITE={site}` first ({path} missing)")
    data = json.loads(path.read_text())
    if "registration" not in data:
        pytest.skip(f"{path} predates the registration chain: rerun `make run SITE={site}`")
    return data


def test_demo_global_poses():
    """Global poses: median <= 5 mm and 0.05 deg, p90 <= 1 cm, max <= 2 cm."""
    e = metrics("demo")["evaluation"]["registration"]["global"]
    assert e["scans_placed"] == e["scans_total"] == 7
    assert e["trans_err_m"]["median"] <= 0.005 and e["rot_err_deg"]["median"] <= 0.05
    assert e["trans_err_m"]["p90"] <= 0.01 and e["trans_err_m"]["max"] <= 0.02


def test_demo_fbr_alone():
    """FBR without odometry: >= 90 % of the sequential pairs registered, each within 5 cm and 0.5 deg."""
    m = metrics("demo")
    pairs = m["evaluation"]["pairs"]["fbr"]["per_pair"]
    sequential = [p for p in pairs if p["kind"] == "sequential"]
    assert len(sequential) >= 0.9 * 6
    assert all(p["trans_err_m"] <= 0.05 and p["rot_err_deg"] <= 0.5 for p in sequential), sequential
    assert m["registration"]["pairs"]["failed"] == []


@pytest.mark.slow
def test_garden_house():
    """Every overlapping pair registered; the failed pairs are exactly the scenario's unregistrable ones;
    global median <= 1 cm and p90 <= 2 cm; odometry with the IMU beats wheels alone (median)."""
    m = metrics("garden-house")
    failed = m["evaluation"]["failed_pairs"]
    assert failed["match"], failed
    e = m["evaluation"]["registration"]
    assert e["global"]["trans_err_m"]["median"] <= 0.01 and e["global"]["trans_err_m"]["p90"] <= 0.02
    assert e["odometry"]["trans_err_m"]["median"] < e["odometry_wheels"]["trans_err_m"]["median"]


@pytest.mark.slow
def test_imperial_hall():
    """Tracking calibration within 5 mm and 0.1 deg; medians rank odometry > tracking > FBR > global."""
    m = metrics("imperial-hall")
    cal = m["evaluation"]["tracking_calibration"]
    assert cal["trans_err_m"] <= 0.005 and cal["rot_err_deg"] <= 0.1
    med = {s: m["evaluation"]["registration"][s]["trans_err_m"]["median"] for s in ("odometry", "tracking", "fbr", "global")}
    assert med["odometry"] > med["tracking"] > med["fbr"] > med["global"], med
    assert m["tracking"]["residual_m"]["median"] > 0
    assert (REPO / "results" / "imperial-hall" / "evaluate" / "topview.png").is_file()
