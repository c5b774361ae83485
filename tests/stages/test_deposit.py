"""The deposit's BagIt bag (scanflow.deposit) and its ADS metadata (scanflow.archive_metadata)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from scanflow.archive_metadata import NOT_RECORDED, ads_metadata, render_text
from scanflow.deposit import build_bag, check_dest, source_roots, validate_bag
from scanflow.errors import ScanflowError

INFO = {"Source-Organization": "scanflow tests", "Bagging-Date": "2026-05-06"}
TAG_FILES = ("bagit.txt", "bag-info.txt", "manifest-sha256.txt", "manifest-sha512.txt",
             "tagmanifest-sha256.txt", "tagmanifest-sha512.txt")


@pytest.fixture
def site(tmp_path):
    """A small site: a binary raw scan, logs, a folder of matrices, an empty file."""
    root = tmp_path / "results" / "site"
    rng = np.random.default_rng(7)
    (root / "raw" / "scans").mkdir(parents=True)
    (root / "raw" / "scans" / "scan000.e57").write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    (root / "raw" / "logs").mkdir()
    (root / "raw" / "logs" / "wheels.csv").write_text("t,left,right\n0,0,0\n1,10,12\n")
    (root / "raw" / "logs" / "empty.csv").write_bytes(b"")
    (root / "export" / "matrices").mkdir(parents=True)
    for i in range(3):
        (root / "export" / "matrices" / f"scan00{i}.txt").write_text(f"1 0 0 {i}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    return root


def entries(root):
    return [(root / "raw", "raw"), (root / "export" / "matrices", "matrices")]


def crate_of(payload: dict) -> bytes:
    return json.dumps({k: v["sha256"] for k, v in sorted(payload.items())}, indent=1).encode()


def build(root, bag, **kw):
    generated = {"metadata/ads.txt": b"Project Name: test\n", "ro-crate-metadata.json": crate_of}
    return build_bag(bag, entries(root), generated, INFO, allowed_roots=[root], **kw)


def flip(path: Path, offset: int) -> bytes:
    data = path.read_bytes()
    changed = bytearray(data)
    changed[offset] ^= 0x01
    path.write_bytes(bytes(changed))
    return data


def test_bag_validates_and_any_changed_byte_fails(site, tmp_path):
    bag = tmp_path / "deposit"
    result = build(site, bag)
    validate_bag(bag)
    payload = sorted(p for p in (bag / "data").rglob("*") if p.is_file())
    assert len(payload) == result["files"] == 8
    assert result["bytes"] == sum(p.stat().st_size for p in payload)
    assert f"Payload-Oxum: {result['oxum']}" in (bag / "bag-info.txt").read_text()
    scan = bag / "data" / "raw" / "scans" / "scan000.e57"
    assert scan.read_bytes() == (site / "raw" / "scans" / "scan000.e57").read_bytes()
    sha512 = hashlib.sha512(scan.read_bytes()).hexdigest()
    assert f"{sha512}  data/raw/scans/scan000.e57" in (bag / "manifest-sha512.txt").read_text()
    # The callable saw every other payload file's checksum.
    crate = json.loads((bag / "data" / "ro-crate-metadata.json").read_text())
    assert set(crate) == {str(p.relative_to(bag / "data")) for p in payload} - {"ro-crate-metadata.json"}
    assert crate["raw/scans/scan000.e57"] == hashlib.sha256(scan.read_bytes()).hexdigest()

    for path in payload + [bag / name for name in ("bag-info.txt", "manifest-sha256.txt", "bagit.txt")]:
        if path.stat().st_size == 0:
            path.write_bytes(b"x")
            with pytest.raises(ScanflowError, match="not a valid BagIt bag"):
                validate_bag(bag)
            path.write_bytes(b"")
            continue
        original = flip(path, path.stat().st_size // 2)
        with pytest.raises(ScanflowError, match="not a valid BagIt bag"):
            validate_bag(bag)
        path.write_bytes(original)
    validate_bag(bag)  # every flip undone


def test_missing_manifest_or_file_fails(site, tmp_path):
    bag = tmp_path / "deposit"
    build(site, bag)
    (bag / "data" / "matrices" / "scan001.txt").unlink()
    with pytest.raises(ScanflowError, match="scan001.txt"):
        validate_bag(bag)
    build(site, bag)
    (bag / "manifest-sha512.txt").unlink()
    with pytest.raises(ScanflowError, match="manifest-sha512"):
        validate_bag(bag)


def test_rebuild_gives_identical_tag_files_and_replaces_cleanly(site, tmp_path):
    bag = tmp_path / "deposit"
    build(site, bag)
    first = {name: (bag / name).read_bytes() for name in TAG_FILES}
    (bag / "data" / "stray.txt").write_text("left from an older deposit\n")
    build(site, bag)
    assert {name: (bag / name).read_bytes() for name in TAG_FILES} == first
    assert not (bag / "data" / "stray.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deposit", "results"]  # no .part or .old left
    lines = first["tagmanifest-sha256.txt"].decode().splitlines()
    assert [line.split(" ", 1)[1] for line in lines] == sorted(TAG_FILES[:4])


def test_symlink_out_of_the_site_is_refused(site, tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "secret.txt").write_text("host file\n")
    inside_link = site / "raw" / "logs" / "alias.csv"
    inside_link.symlink_to(site / "raw" / "logs" / "wheels.csv")  # inside: followed, bytes copied
    bag = tmp_path / "deposit"
    build(site, bag)
    assert (bag / "data" / "raw" / "logs" / "alias.csv").read_bytes() == (site / "raw/logs/wheels.csv").read_bytes()
    assert not (bag / "data" / "raw" / "logs" / "alias.csv").is_symlink()
    before = (bag / "manifest-sha256.txt").read_bytes()

    link = site / "raw" / "logs" / "secret.csv"
    link.symlink_to(outside / "secret.txt")
    with pytest.raises(ScanflowError) as e:
        build(site, bag)
    assert str(link) in str(e.value) and "outside" in str(e.value)
    link.unlink()
    (site / "raw" / "linked").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ScanflowError, match="linked"):
        build(site, bag)
    (site / "raw" / "linked").unlink()
    with pytest.raises(ScanflowError, match="secret.txt"):  # a direct entry too
        build_bag(bag, [(outside / "secret.txt", "x.txt")], {}, INFO, allowed_roots=[site])
    # The failed builds left the previous bag as it was and no staging folder.
    assert (bag / "manifest-sha256.txt").read_bytes() == before
    validate_bag(bag)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deposit", "elsewhere", "results"]


def test_a_link_from_results_into_the_checkout_is_refused_but_the_code_files_are_read(tmp_path):
    checkout = tmp_path / "checkout"
    results = checkout / "results" / "site"
    (results / "export" / "matrices").mkdir(parents=True)
    (results / "export" / "matrices" / "scan000.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (checkout / "results" / "other" / "raw").mkdir(parents=True)
    (checkout / "results" / "other" / "raw" / "private.e57").write_bytes(b"another site")
    (checkout / "stages").mkdir()
    (checkout / "stages" / "deposit.py").write_text("# code\n")
    (checkout / "pyproject.toml").write_text("[project]\n")
    (results / "raw").mkdir()
    config = checkout / "config.yaml"
    config.write_text("site: {id: site}\n")
    code = [checkout / "stages" / "deposit.py"]
    roots = source_roots(results, results / "raw", config, code)
    entries = [(results / "export" / "matrices", "matrices"), (code[0], "workflow/stages/deposit.py")]
    counts = build_bag(tmp_path / "bag", entries, {}, INFO, allowed_roots=roots)
    assert sorted(counts["payload"]) == ["matrices/scan000.txt", "workflow/stages/deposit.py"]
    for target in (checkout / "pyproject.toml", checkout / "results" / "other" / "raw" / "private.e57"):
        link = results / "export" / "matrices" / "scan001.txt"
        link.symlink_to(target)
        with pytest.raises(ScanflowError, match="outside the folders the deposit may read"):
            build_bag(tmp_path / "bag", entries, {}, INFO, allowed_roots=roots)
        link.unlink()


@pytest.mark.parametrize("dest", ["../x", "/etc/x", "a/../../b", "a/./b", "a//b", "", "a\nb", "a%0Ab", " a", "a\\b"])
def test_escaping_or_unsafe_destinations_are_refused(dest):
    with pytest.raises(ScanflowError):
        check_dest(dest)


def test_clashing_destinations_are_refused(site, tmp_path):
    scan = site / "raw" / "scans" / "scan000.e57"
    for pairs, what in (
        ([(scan, "a.e57"), (scan, "a.e57")], "twice"),
        ([(scan, "a.e57"), (scan, "A.E57")], "only in case"),
        ([(scan, "a"), (scan, "a/b")], "folder"),
    ):
        with pytest.raises(ScanflowError, match=what):
            build_bag(tmp_path / "deposit", pairs, {}, INFO, allowed_roots=[site])
    with pytest.raises(ScanflowError, match="twice"):
        build_bag(tmp_path / "deposit", [(scan, "a.e57")], {"a.e57": b""}, INFO, allowed_roots=[site])
    assert not (tmp_path / "deposit").exists()


def test_source_inside_the_deposit_is_refused(site, tmp_path):
    bag = site / "deposit"
    build_bag(bag, [(site / "raw", "raw")], {}, INFO, allowed_roots=[site])
    with pytest.raises(ScanflowError, match="inside the deposit"):
        build_bag(bag, [(site, "all")], {}, INFO, allowed_roots=[site])
    validate_bag(bag)


# ----------------------------------------------------------------------------------------- ADS metadata

def _config():
    return {
        "site": {"id": "villa", "name": "Villa survey", "monument": "Roman villa", "location": "Somewhere, Italy",
                 "crs": "EPSG:32633", "operator": "A. Surveyor", "organisation": "Lab", "licence": "CC-BY-4.0",
                 "description": "", "instruments": {"scanner": {"make": "RIEGL", "model": "VZ-400", "serial": "S1"},
                                                    "camera": {"make": "Canon", "model": "Canon EOS 1000D",
                                                               "serial": None}}},
        "days": [
            {"id": "day1", "date": "2026-05-04", "conditions": "indoors, overcast",
             "logs": {"markers": {"file": "logs/markers.csv", "driver": "markers"}},
             "scans": [{"id": "s0", "scan": {"file": "s0.e57", "driver": "e57"}, "sensor": "scanner",
                        "photos": {"files": ["p0.jpg", "p1.jpg"]}},
                       {"id": "s1", "scan": {"file": "s1.e57", "driver": "e57"}, "sensor": "scanner"}]},
            {"id": "day2", "conditions": "", "scans": [{"id": "s2", "scan": {"file": "s2.ply", "driver": "ply"}}]},
        ],
    }


def test_ads_metadata_fields_and_not_recorded():
    metrics = {"import": {"scans": 3, "points_total": 1500},
               "registration": {"global_rms_m": 0.0123, "pairs": {"total": 3, "registered": 2,
                                                                  "failed": [["s1", "s2", "too few matches"]]}},
               "export": {"points": 1400}}
    meta = ads_metadata(_config(), metrics, {"file": "villa.laz", "matrices": {"s0": "matrices/s0.txt"}},
                        "FBR, then ICP, then a global LUM", scan_summaries={"s0": {"points": 600}})
    project = {f["key"]: f["value"] for f in meta["project"]}
    assert project["project_name"] == "Villa survey"
    assert project["monument_description"] == NOT_RECORDED  # "" in the config
    assert project["monument_number"] == NOT_RECORDED
    assert project["survey_location"] == "Somewhere, Italy; coordinate reference system EPSG:32633"
    assert project["survey_dates"] == ["day1: 2026-05-04", f"day2: {NOT_RECORDED}"]
    assert project["survey_conditions"] == ["day1: indoors, overcast", f"day2: {NOT_RECORDED}"]
    assert "laser scanner: RIEGL VZ-400, serial number S1" in project["scanner_details"]
    assert f"camera: Canon EOS 1000D, serial number {NOT_RECORDED}" in project["scanner_details"]
    assert project["control_data"].endswith("logs/markers.csv")
    assert project["turntable"] == NOT_RECORDED
    assert project["rgb_capture"].startswith("yes, external: Canon EOS 1000D") and "2 photos at 1 of 3" in \
        project["rgb_capture"]
    assert project["estimated_resolution"] == NOT_RECORDED
    assert project["points_acquired"] == 1500
    rows = {r["scan"]: r for r in meta["scans"]}
    assert rows["s0"]["points"] == 600 and rows["s1"]["points"] == NOT_RECORDED
    assert rows["s0"]["matrix"] == "matrices/s0.txt" and rows["s2"]["instrument"] == "RIEGL VZ-400"
    assert rows["s2"]["date"] == NOT_RECORDED and rows["s0"]["photos"] == 2
    registration = {f["key"]: f["value"] for f in meta["registration"]}
    assert registration["global_registration_error_m"] == 0.0123
    assert registration["total_points"] == 1400 and registration["registered_dataset"] == "villa.laz"
    assert registration["pairs_failed"] == ["s1-s2: too few matches"]
    text = render_text(meta)
    assert "Global Registration Error in units (m): 0.0123" in text
    assert "Registration Method:" in text and "FBR, then ICP, then a global LUM" in text
    assert text == render_text(meta) and not any(line != line.rstrip() for line in text.splitlines())


def test_ads_metadata_of_an_empty_record_invents_nothing():
    meta = ads_metadata({"site": {"id": "x", "name": "X"}, "days": []}, {}, None, "")
    values = [f["value"] for f in meta["project"] + meta["registration"]
              if f["key"] not in ("project_name", "project_id", "scanner_details", "survey_location")]
    assert values and all(v == NOT_RECORDED for v in values), values
    assert meta["scans"] == []
    assert NOT_RECORDED in render_text(meta)


def test_deposit_files_keep_permissions_readable(site, tmp_path):
    bag = tmp_path / "deposit"
    build(site, bag)
    mask = os.umask(0)
    os.umask(mask)
    assert (bag / "data").stat().st_mode & 0o777 == 0o777 & ~mask
