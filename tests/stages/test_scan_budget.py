"""Issue #19's guard: the campaign stages hold a pair of full-resolution scans, not the campaign.

ICP runs in this process on a synthetic campaign of canonical scan files, with its ScanStore replaced
by one that records every store it makes; ``peak_live`` counts the arrays a store handed out that were
still alive anywhere (weak references), so a stage that kept them in a dict of its own would be caught
too. The global registration must read no full scan at all (its per-scan reduced copies instead).
Registration quality is checked alongside: the budget must not cost accuracy.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from scanflow import lum, se3
from scanflow import scan_store as store_module
from scanflow.scan import Scan
from scanflow.scanfile import write_scan

REPO = Path(__file__).resolve().parents[2]
SCANS = 8


def _stage(name):
    spec = importlib.util.spec_from_file_location(f"budget_stage_{name}", REPO / "stages" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    rng = np.random.default_rng(19)
    ids, truth, initial, points = lum.synthetic_campaign(rng, SCANS, per_scan=6000)
    folder = tmp_path_factory.mktemp("budget")
    for s in ids:
        write_scan(folder / f"{s}.ply", Scan(xyz=points[s]))
    (folder / "initial.json").write_text(json.dumps({s: se3.to_rows(T) for s, T in initial.items()}))
    return folder, ids, truth


@pytest.fixture
def recorded(monkeypatch):
    made = []

    class Recording(store_module.ScanStore):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    return made, Recording


def _errors(poses, truth, ids):
    rel = [se3.inverse(truth[ids[0]]) @ truth[s] for s in ids]
    got = [se3.inverse(poses[ids[0]]) @ poses[s] for s in ids]
    return max(float(np.linalg.norm(g[:3, 3] - r[:3, 3])) for g, r in zip(got, rel))


def test_icp_holds_two_scans_at_a_time(campaign, recorded, monkeypatch, tmp_path):
    folder, ids, truth = campaign
    made, Recording = recorded
    icp = _stage("icp")
    monkeypatch.setattr(icp, "ScanStore", Recording)
    params = {"voxel_m": 0.05, "max_pair_distance_m": 0.2, "max_iterations": 40, "min_overlap": 0.2,
              "residual": {"max_range_m": 5.0, "max_distance_m": 0.25}}
    icp.icp([str(folder / f"{s}.ply") for s in ids], ids, str(folder / "initial.json"), "odometry", params,
            str(tmp_path / "icp.json"), str(tmp_path / "pairs.json"))  # fmt: skip
    assert len(made) == 1 and made[0].peak_live <= 2
    assert made[0].loads <= 2 * SCANS  # the pairs once (each reduced once), then the residuals once
    poses = {s: np.asarray(T, float) for s, T in json.loads((tmp_path / "icp.json").read_text()).items()}
    assert sorted(poses) == ids and _errors(poses, truth, ids) < 0.02


def test_global_registration_reads_no_full_scan(campaign, recorded, monkeypatch, tmp_path):
    """It reads the per-scan reduced copies (stages/reduce.py), never a full scan."""
    from scanflow.reduced_copies import reduce_scan, write_reduced
    from scanflow.scanfile import read_scan

    folder, ids, truth = campaign
    made, Recording = recorded
    monkeypatch.setattr(store_module, "ScanStore", Recording)
    reads = []
    monkeypatch.setattr("scanflow.scanfile.read_scan", lambda *a, **k: reads.append(a) or read_scan(*a, **k))
    stage = _stage("global_registration")  # loaded after both patches: a name it imports is the recording one
    params = {"voxel_m": 0.1, "max_pair_distance_m": 0.3, "min_point_pairs": 100}
    reduced = []
    for s in ids:
        xyz = read_scan(folder / f"{s}.ply").xyz
        reduced.append(str(tmp_path / f"{s}.npz"))
        write_reduced(reduced[-1], s, reduce_scan(xyz, 0.1, None, 0.1),
                      {"global_voxel_m": 0.1, "global_max_range_m": None, "graph_voxel_m": 0.1}, len(xyz))  # fmt: skip
    edges = [{"pair": [a, b], "kind": "sequential"} for a, b in zip(ids, ids[1:])] + [{"pair": [ids[-1], ids[0]], "kind": "loop"}]
    (tmp_path / "graph.json").write_text(json.dumps({"edges": edges}))
    stage.global_registration(reduced, ids, str(folder / "initial.json"), str(tmp_path / "graph.json"), params,
                              str(tmp_path / "global.json"), str(tmp_path / "report.json"),
                              str(tmp_path / "covariance.json"))  # fmt: skip
    assert made == [] and reads == []
    poses = {s: np.asarray(T, float) for s, T in json.loads((tmp_path / "global.json").read_text()).items()}
    assert _errors(poses, truth, ids) < 0.01


def test_the_store_counts_what_is_still_alive_and_keeps_its_capacity(campaign):
    folder, ids, _ = campaign
    store = store_module.ScanStore({s: folder / f"{s}.ply" for s in ids}, capacity=2)
    kept = [store.xyz(s) for s in ids[:4]]  # the caller keeps four: the store cannot hide them
    assert store.peak_live == 4 and store.loads == 4
    del kept
    assert store.live == 2  # the store's own two
    again = store.xyz(ids[3])
    assert store.loads == 4 and not again.flags.writeable  # held, not read again; read-only
    store.clear()
    del again
    assert store.live == 0
