"""Feature-based registration (scanflow.fbr, stages/fbr.py): triangle RANSAC on synthetic matches,
degenerate triangles, a synthetic room scanned twice, unrelated scans that must fail, per-pair
overrides and reconnection, determinism, and the demo site's sequential pairs against the truth."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from scanflow import fbr, se3
from scanflow.errors import ScanflowError
from scanflow.scan import Scan
from scanflow.scanfile import write_scan

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "stages" / "fbr.py"
DEMO = REPO / "results" / "demo"
DEMO_IDS = [f"scan{k:03d}" for k in range(7)]


def _load_stage():
    spec = importlib.util.spec_from_file_location("stage_fbr", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


stage = _load_stage()


def _params(**over):
    return fbr.check_params(over, ["a", "b"])


# -- synthetic data ------------------------------------------------------------------------------------


def synthetic_scan(blob_seed: int, T_world_scan: np.ndarray, rows: int = 200, cols: int = 720) -> Scan:
    """A box room (x -5..5, y -4..4, z -1.2..2 m) seen from T_world_scan on a 0.5 degree grid, its
    reflectance a fixed world texture of Gaussian blobs drawn from ``blob_seed``."""
    rng = np.random.default_rng(blob_seed)
    lo, hi = np.array([-5.0, -4.0, -1.2]), np.array([5.0, 4.0, 2.0])
    centres = rng.uniform(lo, hi, size=(600, 3))
    face = rng.integers(0, 6, size=600)  # put each blob on a face of the box
    axis = face % 3
    centres[np.arange(600), axis] = np.where(face < 3, lo[axis], hi[axis])
    sigma = rng.uniform(0.06, 0.2, size=600)
    elevation = np.radians(50 - 0.5 * np.arange(rows))
    azimuth = np.radians(0.5 * np.arange(cols))
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    R, c = T_world_scan[:3, :3], T_world_scan[:3, 3]
    dw = d @ R.T
    with np.errstate(divide="ignore"):
        t = np.where(dw > 0, (hi - c) / dw, (lo - c) / dw)
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf).min(axis=1)
    pw = c + t[:, None] * dw
    dist, near = cKDTree(centres).query(pw, k=8)  # the nearest blobs: the others add < 1e-4
    refl = 0.2 + 0.6 * np.exp(-(dist**2) / (2 * sigma[near] ** 2)).sum(axis=1)
    row, col = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return Scan(
        xyz=t[:, None] * d, reflectance=np.clip(refl, 0, 1).astype(np.float32), row=row.ravel().astype(np.int32),
        column=col.ravel().astype(np.int32), meta={"reflectance_range": [0.0, 1.0]},
    ).validated("synthetic")  # fmt: skip


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """Room A scanned from three positions, and an unrelated room B: (folder, paths, true poses)."""
    base = tmp_path_factory.mktemp("fbr_synthetic")
    poses = {
        "s0": np.eye(4),
        "s1": se3.from_axis_angle([0, 0, 1], np.radians(35), [1.6, 0.9, 0.05]),
        "s2": se3.from_axis_angle([0.1, 0, 1], np.radians(-60), [-1.5, 1.2, -0.1]),
        "other": se3.from_axis_angle([0, 0, 1], np.radians(10), [0.5, 0.2, 0.0]),
    }
    paths = {}
    for name, T in poses.items():
        paths[name] = base / f"{name}.ply"
        write_scan(paths[name], synthetic_scan(2 if name == "other" else 1, T))
    return base, paths, poses


def _candidates(path: Path, pairs) -> str:
    path.write_text(json.dumps({"pairs": [{"pair": list(p), "kind": k} for p, k in pairs]}))
    return str(path)


def _run(folder: Path, paths: dict, ids: list[str], pairs, params=None, tag="run"):
    out_poses, out_pairs = folder / f"{tag}_poses.json", folder / f"{tag}_pairs.json"
    stage.register_scans(
        [str(paths[i]) for i in ids], ids, _candidates(folder / f"{tag}_candidates.json", pairs), str(out_poses),
        str(out_pairs), params={"projection": "grid", **(params or {})},
    )  # fmt: skip
    return json.loads(out_poses.read_text()), json.loads(out_pairs.read_text())


def _error(T_est, T_true):
    t, r = se3.pose_error(np.asarray(T_est), T_true)
    return t, np.degrees(r)


# -- RANSAC and its filters ----------------------------------------------------------------------------


def _sift_like(rng, n):
    """Descriptors as OpenCV's SIFT gives them: whole numbers 0..255, about 512 long, many zeros."""
    d = rng.gamma(0.6, 30.0, (n, 128)) * (rng.random((n, 128)) < 0.7)
    d *= 512.0 / np.linalg.norm(d, axis=1, keepdims=True)
    return np.clip(np.rint(d), 0, 255).astype(np.float32)


def _opencv_nearest_two(query, train):
    import cv2

    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(query, train, k=2)
    return (np.array([m[0].trainIdx for m in knn]), np.array([m[0].distance for m in knn], np.float32),
            np.array([m[1].distance for m in knn], np.float32))  # fmt: skip


def test_matching_is_opencvs_brute_force_bit_for_bit():
    rng = np.random.default_rng(3)
    query, train = _sift_like(rng, 1500), _sift_like(rng, 2600)
    train[100] = train[7]  # an exact tie: the lower index wins, as in OpenCV
    query[5] = train[7]
    small = fbr.MATCH_BLOCK_ELEMENTS
    try:
        fbr.MATCH_BLOCK_ELEMENTS = 2600 * 97  # blocks of 97 queries and a short last one
        ours = fbr.nearest_two(query, train)
    finally:
        fbr.MATCH_BLOCK_ELEMENTS = small
    ref = _opencv_nearest_two(query, train)
    assert np.array_equal(ours[0], ref[0])
    assert np.array_equal(ours[1], ref[1]) and np.array_equal(ours[2], ref[2])  # the same float32 values
    assert ours[0][5] == 7 and ours[1][5] == 0 and ours[2][5] == 0


def test_matching_other_descriptors_in_float64():
    rng = np.random.default_rng(4)
    query, train = rng.normal(size=(300, 128)).astype(np.float32), rng.normal(size=(400, 128)).astype(np.float32)
    nearest, d1, d2 = fbr.nearest_two(query, train)
    full = np.linalg.norm(query[:, None, :].astype(float) - train[None, :, :], axis=2)
    assert np.array_equal(nearest, full.argmin(axis=1))
    part = np.sort(full, axis=1)
    assert np.allclose(d1, part[:, 0], rtol=1e-6) and np.allclose(d2, part[:, 1], rtol=1e-6)


def test_ransac_finds_the_transform_among_60_percent_outliers():
    rng = np.random.default_rng(3)
    T = se3.from_axis_angle([0.2, -0.1, 1], 2.0, [3.0, -1.0, 0.4])  # T_a_b
    n_in, n_out = 80, 120
    B = rng.uniform([-8, -6, -1.5], [8, 6, 3], size=(n_in + n_out, 3))
    A = se3.transform_points(T, B) + rng.normal(scale=0.005, size=B.shape)
    A[n_in:] = rng.uniform([-8, -6, -1.5], [8, 6, 3], size=(n_out, 3))  # 60 % wrong partners
    perm = rng.permutation(len(A))
    A, B = A[perm], B[perm]
    truth = perm < n_in
    result = fbr.triangle_ransac(A, B, _params(), np.random.default_rng(0))
    t_err, r_err = _error(result.T, T)
    assert t_err < 0.005 and r_err < 0.05, (t_err, r_err)
    assert np.array_equal(result.inliers, truth)
    assert result.rms_m < 0.015
    # the same through register_pair: registered, with the counts
    fa = fbr.Features(np.zeros((len(A), 2)), np.zeros((len(A), 128), np.float32), A, np.arange(len(A)))
    fb = fbr.Features(np.zeros((len(B), 2)), np.zeros((len(B), 128), np.float32), B, np.arange(len(B)))
    record = fbr.register_pair(fa, fb, _params(), matches=(np.arange(len(A)), np.arange(len(B))))
    assert record["status"] == "registered" and record["inliers"] == n_in and record["matches"] == n_in + n_out
    assert np.abs(np.array(record["T_a_b"]) - result.T).max() < 1e-12


def test_degenerate_and_incongruent_triangles_are_rejected():
    good = np.array([[0.0, 0, 0], [2, 0, 0], [0, 1.5, 0]])
    collinear = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0.05, 0]])  # long sides, height 3 cm
    short = np.array([[0.0, 0, 0], [0.2, 0, 0], [0, 2, 0]])  # a 20 cm side
    T = se3.from_axis_angle([0, 0, 1], 0.7, [1, 2, 3])
    A = np.vstack([good, collinear, short, good])
    B = se3.transform_points(se3.inverse(T), A)
    B[9:] = se3.transform_points(se3.inverse(T), good * [1.0, 1.1, 1.0])  # one side 15 cm longer in b
    triples = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11], [0, 0, 1]])
    ok = fbr.triangle_filter(A, B, triples, min_side=0.5, side_tol=0.05)
    assert ok.tolist() == [True, False, False, False, False]
    # a looser side tolerance lets the incongruent triangle through, nothing else
    assert fbr.triangle_filter(A, B, triples, 0.5, 0.2).tolist() == [True, False, False, True, False]


def test_count_inliers_equals_the_direct_distances():
    rng = np.random.default_rng(4)
    A, B = rng.uniform(-20, 20, size=(300, 3)), rng.uniform(-20, 20, size=(300, 3))
    T = np.stack([se3.from_axis_angle(rng.normal(size=3), rng.uniform(0, 3), rng.normal(size=3)) for _ in range(50)])
    B[:100] = se3.transform_points(se3.inverse(T[7]), A[:100]) + rng.normal(scale=0.02, size=(100, 3))
    direct = [(np.linalg.norm(se3.transform_points(Ti, B) - A, axis=1) <= 0.05).sum() for Ti in T]
    assert fbr.count_inliers(T, A, B, 0.05).tolist() == direct
    assert direct[7] > 80


def test_too_few_matches_fail_with_the_numbers():
    fa = fbr.Features(np.zeros((2, 2)), np.zeros((2, 128), np.float32), np.eye(3)[:2], np.arange(2))
    record = fbr.register_pair(fa, fa, _params(), matches=(np.arange(2), np.arange(2)))
    assert record["status"] == "failed" and record["T_a_b"] is None
    assert record["reason"] == "only 2 matches (< 3)"


def test_params_are_checked():
    with pytest.raises(ScanflowError, match="unknown FBR parameter"):
        fbr.check_params({"ration": 0.8}, ["a", "b"])
    with pytest.raises(ScanflowError, match=r"pairs\[0\].pair: unknown scan 'c'"):
        fbr.check_params({"pairs": [{"pair": ["a", "c"]}]}, ["a", "b"])
    with pytest.raises(ScanflowError, match=r"pairs\[0\].ratio: must be a number in \(0, 1\]"):
        fbr.check_params({"pairs": [{"pair": ["a", "b"], "ratio": 1.5}]}, ["a", "b"])
    with pytest.raises(ScanflowError, match="not a per-pair parameter"):
        fbr.check_params({"pairs": [{"pair": ["a", "b"], "reconnect_candidates": 1}]}, ["a", "b"])
    p = fbr.check_params({"ratio": 0.7, "pairs": [{"pair": ["b", "a"], "min_inliers": 30}]}, ["a", "b"])
    expected = {**{k: fbr.DEFAULTS[k] for k in fbr.PAIR_KEYS}, "ratio": 0.7, "min_inliers": 30}
    assert fbr.pair_params(p, "a", "b") == expected


def test_schema_defaults_are_the_code_defaults():
    schema = yaml.safe_load((REPO / "config" / "schema" / "fbr.schema.yaml").read_text())
    props = schema["properties"]
    assert {k: v["default"] for k, v in props.items() if k != "pairs"} == {**fbr.DEFAULTS, **fbr.STAGE_DEFAULTS}
    assert all(v.get("description") for v in props.values())
    # overrides carry no defaults: a filled-in default would replace the stage's own value
    items = props["pairs"]["items"]["properties"]
    assert set(items) == set(fbr.PAIR_KEYS) | {"pair"} and not any("default" in v for v in items.values())


# -- synthetic scans through the stage -----------------------------------------------------------------


def test_synthetic_room_registers_and_chains(synthetic, tmp_path):
    _, paths, truth = synthetic
    ids = ["s0", "s1", "s2"]
    poses, doc = _run(tmp_path, paths, ids, [(("s0", "s1"), "sequential"), (("s1", "s2"), "sequential")])
    assert [p["status"] for p in doc["pairs"]] == ["registered", "registered"]
    for p in doc["pairs"]:
        a, b = p["pair"]
        t, r = _error(p["T_a_b"], se3.inverse(truth[a]) @ truth[b])
        assert t < 0.02 and r < 0.2, (p["pair"], t, r)
        assert p["inliers"] >= 50 and p["rms_m"] < 0.03 and p["free_space_violation"] < 0.05
    assert sorted(poses) == ids
    for s in ids:
        t, r = _error(poses[s], truth[s])
        assert t < 0.03 and r < 0.3, (s, t, r)
    assert all(n > 200 for n in doc["features"].values())


def test_unrelated_scans_fail_with_a_reason(synthetic, tmp_path):
    _, paths, _ = synthetic
    poses, doc = _run(tmp_path, paths, ["s0", "other"], [(("s0", "other"), "config")])
    (pair,) = doc["pairs"]
    assert pair["status"] == "failed" and pair["T_a_b"] is None
    assert pair["reason"] and any(ch.isdigit() for ch in pair["reason"]), pair["reason"]
    assert list(poses) == ["s0"]  # only the reference: a failed pair places nothing
    assert doc["attempts"] == []  # no connected scan left to try "other" against


def test_override_reconnect_and_determinism(synthetic, tmp_path):
    """A per-pair override fails s0-s1 (min_inliers beyond reach); s1 and s2 are then apart from the
    reference and reconnect through s0-s2. Two runs write identical bytes."""
    _, paths, truth = synthetic
    ids = ["s0", "s1", "s2"]
    cands = [(("s0", "s1"), "sequential"), (("s1", "s2"), "sequential")]
    params = {"pairs": [{"pair": ["s1", "s0"], "min_inliers": 100000}]}
    poses, doc = _run(tmp_path, paths, ids, cands, params, tag="one")
    first = doc["pairs"][0]
    assert first["status"] == "failed" and first["params"]["min_inliers"] == 100000
    assert first["reason"].startswith("only ") and "(< 100000)" in first["reason"]
    assert doc["pairs"][1]["status"] == "registered" and doc["pairs"][1]["params"]["min_inliers"] == 12
    assert doc["pairs"][2]["pair"] == ["s0", "s2"] and doc["pairs"][2]["kind"] == "reconnect"
    assert doc["pairs"][2]["status"] == "registered"
    assert sorted(poses) == ids
    t, r = _error(poses["s1"], truth["s1"])
    assert t < 0.03 and r < 0.3
    _run(tmp_path, paths, ids, cands, params, tag="two")
    for kind in ("poses", "pairs"):
        assert (tmp_path / f"one_{kind}.json").read_bytes() == (tmp_path / f"two_{kind}.json").read_bytes()


def test_cli_bad_candidates_exit_2(synthetic, tmp_path):
    _, paths, _ = synthetic
    cands = _candidates(tmp_path / "c.json", [(("s0", "nope"), "sequential")])
    out = tmp_path / "poses.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--scans", str(paths["s0"]), str(paths["s1"]), "--scan-ids", "s0", "s1",
         "--panorama", "grid", "--candidates", cands, "--out-poses", str(out), "--out-pairs", str(tmp_path / "p.json")],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "pairs[0].pair" in proc.stderr and "unknown scan 'nope'" in proc.stderr
    assert not out.exists()


# -- the demo site -------------------------------------------------------------------------------------


def _demo_projections():
    found = ["grid"]
    for projection in ("mercator", "equirectangular"):
        if all((DEMO / "panoramas" / s / f"{projection}.npz").exists() for s in DEMO_IDS):
            found.append(projection)
    return found


@pytest.mark.parametrize("projection", ["grid", "mercator", "equirectangular"])
def test_demo_sequential_pairs_within_5cm_and_half_a_degree(projection, tmp_path):
    """The issue's acceptance: FBR alone registers >= 90 % of the demo's sequential pairs, each within
    5 cm and 0.5 degree of the truth (measured: all 6 within 0.8 cm and 0.16 degree in all three)."""
    if not all((DEMO / "import" / f"{s}.ply").exists() for s in DEMO_IDS):
        pytest.skip(f"demo scans not found under {DEMO / 'import'}: run `make demo` first")
    if projection not in _demo_projections():
        pytest.skip(f"no {projection}.npz panoramas under {DEMO / 'panoramas'}: run the panorama stage first")
    truth = {k: np.array(v) for k, v in json.loads((DEMO / "truth" / "poses.json").read_text()).items()}
    pairs = [((a, b), "sequential") for a, b in zip(DEMO_IDS, DEMO_IDS[1:])]
    out_poses, out_pairs = tmp_path / "poses.json", tmp_path / "pairs.json"
    panoramas = None if projection == "grid" else [str(DEMO / "panoramas" / s) for s in DEMO_IDS]
    stage.register_scans(
        [str(DEMO / "import" / f"{s}.ply") for s in DEMO_IDS], DEMO_IDS, _candidates(tmp_path / "c.json", pairs),
        str(out_poses), str(out_pairs), panoramas=panoramas, params={"projection": projection},
    )  # fmt: skip
    doc = json.loads(out_pairs.read_text())
    registered = [p for p in doc["pairs"] if p["status"] == "registered" and p["kind"] == "sequential"]
    assert len(registered) >= 0.9 * len(pairs), [(p["pair"], p["reason"]) for p in doc["pairs"]]
    for p in registered:
        a, b = p["pair"]
        t, r = _error(p["T_a_b"], se3.inverse(truth[a]) @ truth[b])
        assert t < 0.05 and r < 0.5, (p["pair"], t, r)
        assert p["inliers"] >= p["params"]["min_inliers"]
    poses = json.loads(out_poses.read_text())
    assert poses[DEMO_IDS[0]] == se3.to_rows(np.eye(4))


def test_free_space_test_separates_true_and_wrong_poses(synthetic):
    from scanflow.scanfile import read_scan

    _, paths, truth = synthetic
    a, b = read_scan(paths["s0"]).xyz, read_scan(paths["s1"]).xyz
    fa, fb = fbr.FreeSpace(a), fbr.FreeSpace(b)
    T = se3.inverse(truth["s0"]) @ truth["s1"]
    assert fbr.free_space_violation(fa, fb, T, 0.1) < 0.05
    for wrong in (se3.from_axis_angle([0, 0, 1], np.pi / 2) @ T, se3.from_axis_angle([0, 0, 1], 0, [0.7, 0.7, 0]) @ T):
        assert fbr.free_space_violation(fa, fb, wrong, 0.1) > 2 * fbr.DEFAULTS["max_free_space_violation"]
