"""Global registration: the pose-graph optimiser (scanflow.posegraph), the Borrmann outer loop
(scanflow.lum) on synthetic scans and on the Stanford bunny against bun.conf, and the stage's command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

from scanflow import lum, posegraph, se3
from scanflow.errors import ScanflowError
from scanflow.pairgraph import overlapping_pairs
from scanflow.scan import Scan
from scanflow.scanfile import write_scan

REPO = Path(__file__).resolve().parents[2]
SCHEMA = REPO / "config" / "schema" / "global.schema.yaml"
BUNNY = "stanford_bunny_range_scans"
VIEWS = ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315"]


def random_pose(rng, scale=5.0):
    return se3.make(se3.so3_exp(rng.normal(size=3)), rng.normal(size=3) * scale)


# -- parameters --------------------------------------------------------------------------------------


def test_schema_defaults_are_the_code_defaults():
    schema = yaml.safe_load(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["additionalProperties"] is False
    defaults = {k: v["default"] for k, v in schema["properties"].items()}
    assert all("description" in v for v in schema["properties"].values())
    assert defaults == lum.GlobalParams().__dict__
    jsonschema.validate(defaults, schema)
    assert lum.params_from(defaults) == lum.GlobalParams()


@pytest.mark.parametrize(
    "values, key, text",
    [
        ({"voxel": 0.1}, "voxel", "unknown parameter"),
        ({"max_pair_distance_m": 0}, "max_pair_distance_m", "must be > 0"),
        ({"outer_iterations": 2.5}, "outer_iterations", "expected an integer"),
        ({"epsilon": "small"}, "epsilon", "expected a number"),
        ({"method": "newton"}, "method", "expected one of lm, gn"),
        ({"voxel_m": -1}, "voxel_m", "must be >= 0"),
    ],
)
def test_bad_parameters_name_the_key(values, key, text):
    with pytest.raises(ScanflowError) as err:
        lum.params_from(values, source="P.json")
    assert err.value.file == "P.json" and err.value.where == key and text in str(err.value)


# -- the pose-graph optimiser ------------------------------------------------------------------------


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    poses = np.array([random_pose(rng) for _ in range(6)])
    edges = np.array([[0, 1], [1, 2], [3, 2], [4, 5], [5, 0]])
    # measurements 0.3-1 rad away from the truth, so that Jr^-1 is far from the identity
    meas = np.array([se3.inverse(poses[i]) @ poses[j] @ random_pose(rng, 0.5) for i, j in edges])
    poses = poses[edges.ravel()]  # each edge its own two vertices, so that a perturbation moves one end only
    edges = np.arange(2 * len(edges)).reshape(-1, 2)
    e, Ji, Jj = posegraph.linearise(poses, edges, meas)
    h = 1e-6
    for which, J in ((0, Ji), (1, Jj)):
        numeric = np.zeros_like(J)
        for k in range(6):
            delta = np.zeros((len(poses), 6))
            delta[edges[:, which], k] = h
            up = posegraph.edge_errors(se3.compose_right(poses, delta), edges, meas)
            down = posegraph.edge_errors(se3.compose_right(poses, -delta), edges, meas)
            numeric[:, :, k] = (up - down) / (2 * h)
        assert np.abs(numeric - J).max() < 1e-6


def noisy_loop(rng, n=40, sigma_t=0.02, sigma_r=0.005):
    """Poses on a 10 m circle; odometry edges i -> i+1, a loop closure n-1 -> 0 and a few chords, each
    measured with Gaussian noise of the stated sigmas; the information matrices say the same."""
    truth = np.array([se3.from_axis_angle([0, 0, 1], 2 * np.pi * k / n + np.pi / 2,
                                          [10 * np.cos(2 * np.pi * k / n), 10 * np.sin(2 * np.pi * k / n),
                                           0.5 * np.sin(4 * np.pi * k / n)]) for k in range(n)])
    edges = np.array([[k, (k + 1) % n] for k in range(n)] + [[k, k + n // 4] for k in range(0, n - n // 4, 7)])
    noise = np.array([se3.make(se3.so3_exp(rng.normal(0, sigma_r, 3)), rng.normal(0, sigma_t, 3)) for _ in edges])
    meas = se3.inverse_many(truth[edges[:, 0]]) @ truth[edges[:, 1]] @ noise
    info = np.tile(np.diag([sigma_t**-2] * 3 + [sigma_r**-2] * 3), (len(edges), 1, 1))
    initial = [truth[0]]
    for k in range(n - 1):  # dead reckoning along the odometry edges
        initial.append(initial[-1] @ meas[k])
    return truth, posegraph.PoseGraph(list(range(n)), np.array(initial), edges, meas, info)


@pytest.mark.parametrize("method", posegraph.METHODS)
def test_noisy_loop_is_made_consistent(method):
    rng = np.random.default_rng(7)
    truth, graph = noisy_loop(rng)
    dof = 6 * len(graph.edges) - 6 * (len(graph.ids) - 1)
    poses, result = posegraph.optimise(graph, method=method)
    assert result.converged and result.iterations <= 10
    assert np.array_equal(poses[0], graph.poses[0])  # the first vertex is the fixed one
    # Measured: F 1299 -> 41.2 with 36 degrees of freedom: residuals at the noise level (chi-square, 36 dof);
    # worst pose 0.92 m -> 0.17 m off (what 40 steps of 0.005 rad noise leave on a 10 m circle);
    # relative poses along the edges 0.094 m 0.0145 rad RMS -> 0.028 m 0.0075 rad (noise: 0.035 m 0.0087 rad)
    assert result.initial_objective > 20 * dof
    assert 0.5 * dof < result.objective < 1.6 * dof
    before = max(se3.pose_error(a, b)[0] for a, b in zip(graph.poses, truth))
    after = max(se3.pose_error(a, b)[0] for a, b in zip(poses, truth))
    assert after < 0.25 * before, (before, after)
    rel = [se3.pose_error(se3.inverse(poses[i]) @ poses[j], se3.inverse(truth[i]) @ truth[j]) for i, j in graph.edges]
    rms_t, rms_r = np.sqrt(np.mean(np.square(rel), axis=0))
    assert rms_t < 1.2 * np.sqrt(3) * 0.02 and rms_r < 1.2 * np.sqrt(3) * 0.005


def test_unconstrained_vertex_and_extra_fixed_vertex():
    rng = np.random.default_rng(2)
    truth, graph = noisy_loop(rng, n=12)
    lonely = random_pose(rng)
    graph = posegraph.PoseGraph(graph.ids + [99], np.concatenate([graph.poses, lonely[None]]), graph.edges,
                                graph.measurements, graph.information)
    poses, result = posegraph.optimise(graph, fixed=[0, 5])
    assert result.converged
    assert np.abs(poses[-1] - lonely).max() < 1e-9  # no edge: damped to no move, no failure
    assert np.array_equal(poses[5], graph.poses[5])
    with pytest.raises(ValueError, match="not in the graph"):
        posegraph.optimise(graph, fixed=[1234])


# -- the Borrmann linearisation ----------------------------------------------------------------------


def test_horn_and_the_quadratic_model_of_an_edge():
    rng = np.random.default_rng(4)
    d = rng.normal(size=(300, 3)) + [2.0, -1.0, 0.5]
    X_true = random_pose(rng, 1.0)
    m = se3.transform_points(X_true, d) + rng.normal(0, 0.01, d.shape)
    X = lum.horn(m, d)
    assert se3.pose_error(X, X_true)[0] < 5e-3
    J = np.concatenate([np.tile(np.eye(3), (len(d), 1, 1)), -se3.skew(d)], axis=2)
    H = lum.pair_information(d)
    assert np.allclose(H, np.einsum("nki,nkj->ij", J, J))

    def energy(Y):
        r = m - se3.transform_points(Y, d)
        return float(np.sum(r * r))

    for _ in range(5):  # E(X* [Exp(phi) | rho]) - E(X*) = delta^T H delta up to third order
        delta = rng.normal(size=6) * 1e-3
        assert energy(se3.compose_right(X, delta)) - energy(X) == pytest.approx(delta @ H @ delta, rel=1e-2)


def test_reduce_points():
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-10, 10, (20000, 3))
    near = lum.reduce_points(xyz, 0.0, max_range_m=5.0)
    assert np.all(np.linalg.norm(near, axis=1) <= 5.0) and len(near) == np.sum(np.linalg.norm(xyz, axis=1) <= 5)
    cubes = lum.reduce_points(xyz, 2.0)
    assert len(cubes) == 1000  # 10 x 10 x 10 cubes, every one hit
    cells = np.floor(cubes / 2.0)
    assert len(np.unique(cells, axis=0)) == 1000  # a cube's mean stays in its cube


# -- scans: synthetic room, bunny --------------------------------------------------------------------


synthetic_campaign = lum.synthetic_campaign


def errors(poses, truth, ids):
    """Translation (m) and rotation (deg) error of every scan relative to the first (CONTRACT.md)."""
    out = []
    for s in ids:
        dt, dr = se3.pose_error(se3.relative_to(poses[ids[0]], poses[s]), se3.relative_to(truth[ids[0]], truth[s]))
        out.append((dt, np.degrees(dr)))
    return np.array(out)


def test_synthetic_loop_of_scans():
    rng = np.random.default_rng(11)
    ids, truth, initial, points = synthetic_campaign(rng, 10)
    edges = list(zip(ids, ids[1:])) + [(ids[-1], ids[0]), (ids[0], ids[5]), (ids[2], ids[7])]
    params = {"voxel_m": 0.1, "max_pair_distance_m": 0.3, "min_point_pairs": 100}
    poses, report = lum.optimise_scans(points, initial, edges, ids[0], params)
    before, after = errors(initial, truth, ids), errors(poses, truth, ids)
    print(f"synthetic 10 scans: max error {before.max(axis=0)} -> {after.max(axis=0)} (m, deg), "
          f"{report['iterations']} iterations, {report['seconds']:.1f} s")
    assert np.array_equal(poses[ids[0]], initial[ids[0]])
    assert before[:, 0].max() > 0.05
    # Measured: 0.11 m 1.3 deg -> 1.7 mm 0.02 deg
    assert after[:, 0].max() < 0.005 and after[:, 1].max() < 0.05
    assert report["converged"] and report["left_out"] == []
    assert [e["pair"] for e in report["edges"]] == [list(e) for e in edges]
    for e in report["edges"]:
        assert e["status"] == "ok" and e["point_pairs"] >= 100 and e["rms_m"] < e["rms_before_m"]
    assert report["global_rms_m"] < 0.1


def test_scans_not_connected_are_left_out_and_thin_edges_fail():
    rng = np.random.default_rng(12)
    ids, truth, initial, points = synthetic_campaign(rng, 4, per_scan=5000)
    far = se3.make(np.eye(3), [100.0, 0, 0]) @ initial[ids[3]]  # no overlap at all: no point pairs
    poses, report = lum.optimise_scans(points, {**initial, ids[3]: far}, [(ids[0], ids[1]), (ids[1], ids[3])],
                                       ids[0], {"voxel_m": 0.1, "max_pair_distance_m": 0.3, "outer_iterations": 3})
    assert sorted(poses) == [ids[0], ids[1], ids[3]] and report["left_out"] == [ids[2]]
    thin = report["edges"][1]
    assert thin["status"] == "failed" and thin["point_pairs"] == 0 and "0 point pairs" in thin["reason"]
    assert np.array_equal(poses[ids[3]], far)  # unreached over working edges: kept in place


def _bunny_icp(points, prior):
    """Sequential point-to-plane ICP (Open3D), each view against the previous one from the turntable
    priors, coarse to fine (voxel, correspondence distance)."""
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(xyz, voxel):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pcd = pcd.voxel_down_sample(voxel) if voxel else pcd
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(0.005, 3 * voxel), max_nn=30))
        return pcd

    poses = {VIEWS[0]: np.eye(4)}
    for a, b in zip(VIEWS, VIEWS[1:]):
        X = se3.inverse(prior[a]) @ prior[b]
        for voxel, distance in ((0.004, 0.05), (0.002, 0.02), (0.0, 0.01), (0.0, 0.005), (0.0, 0.002)):
            X = reg.registration_icp(cloud(points[b], voxel), cloud(points[a], voxel), distance, X,
                                     reg.TransformationEstimationPointToPlane(),
                                     reg.ICPConvergenceCriteria(max_iteration=50)).transformation
        poses[b] = poses[a] @ X
    return poses


@pytest.fixture(scope="module")
def bunny():
    """Computed once for the two bunny tests (the shared_data fixture is per test, so its rule is repeated)."""
    from drivers import ply
    from drivers.stanford_conf import read_conf

    folder = Path(os.environ.get("SCANFLOW_DATA", REPO.parent / "shared" / "data")).resolve() / BUNNY
    if not folder.is_dir():
        pytest.skip(f"real data set {BUNNY!r} not found at {folder}: put ../shared/data beside the checkout "
                    "or point SCANFLOW_DATA at a folder that holds it")
    points = {v: ply.read(folder / f"{v}.ply").xyz for v in VIEWS}
    prior = {v: se3.from_axis_angle([0, 1, 0], np.radians(int(v[3:]))) for v in VIEWS}  # config/sites/bunny.yaml
    icp = _bunny_icp(points, prior)
    edges = overlapping_pairs(points, icp, VIEWS, 0.002, 0.10)  # and 10 % of the points overlap at the ICP poses
    params = {"voxel_m": 0.001, "max_pair_distance_m": 0.002, "measurement": "point_to_point"}  # as the bunny site
    poses, report = lum.optimise_scans(points, icp, edges, VIEWS[0], params)
    truth = read_conf(folder / "bun.conf")
    return errors(icp, truth, VIEWS), errors(poses, truth, VIEWS), report, edges


def test_bunny_against_bun_conf(bunny):
    before, after, report, edges = bunny
    print(f"bunny: {len(edges)} edges, {report['iterations']} iterations, {report['seconds']:.1f} s, "
          f"global RMS {report['global_rms_m'] * 1000:.3f} mm")
    for v, (b, a) in zip(VIEWS, zip(before, after)):
        print(f"  {v}: ICP {b[0] * 1000:.3f} mm {b[1]:.3f} deg -> global {a[0] * 1000:.3f} mm {a[1]:.3f} deg")
    assert len(edges) == 12 and report["converged"]
    # Measured: sequential ICP worst 1.43 mm 0.77 deg; global worst 0.46 mm 0.27 deg, medians 0.19 mm 0.15 deg
    assert before[:, 1].max() > 0.5  # the chained ICP alone misses the mark
    assert after[:, 0].max() <= 0.001 and after[:, 1].max() <= 0.3
    assert np.median(after[1:, 0]) <= 0.0005
    assert all(e["status"] == "ok" for e in report["edges"])


@pytest.mark.xfail(strict=True, reason="issue #4's median 0.1 deg against bun.conf is not reached (0.15 deg): "
                   "started at bun.conf itself the optimiser moves the views by a median 0.14 deg, with six views "
                   "or all ten (docs/registration.md): the reference is good to about 0.15 deg")
def test_bunny_median_rotation(bunny):
    _, after, _, _ = bunny
    assert np.median(after[1:, 1]) <= 0.1


# -- the stage ---------------------------------------------------------------------------------------


def _stage(tmp_path, ids, initial, points, edges, params, voxel_m=None):
    """The reduce stage on each scan (its command line), then the global stage on the reduced copies."""
    paths = []
    voxel = params["voxel_m"] if voxel_m is None else voxel_m
    for s in ids:
        write_scan(tmp_path / f"{s}.ply", Scan(xyz=points[s], meta={"scan_id": s}))
        paths.append(tmp_path / f"{s}.npz")
        if not paths[-1].exists():
            reduce = subprocess.run([sys.executable, str(REPO / "stages" / "reduce.py"), "--scan", str(tmp_path / f"{s}.ply"),
                                     "--scan-id", s, "--global-voxel-m", str(voxel), "--graph-voxel-m", "0.1",
                                     "--out", str(paths[-1])], capture_output=True, text=True, cwd=REPO)  # fmt: skip
            assert reduce.returncode == 0, reduce.stderr
    (tmp_path / "icp.json").write_text(json.dumps({s: se3.to_rows(T) for s, T in initial.items()}))
    graph = {"edges": [{"pair": list(e), "kind": "sequential"} for e in edges]}
    (tmp_path / "graph.json").write_text(json.dumps(graph))
    (tmp_path / "P.json").write_text(json.dumps(params))
    cmd = [sys.executable, str(REPO / "stages" / "global_registration.py"), "--reduced", *map(str, paths),
           "--scan-ids", *ids, "--initial", str(tmp_path / "icp.json"), "--graph", str(tmp_path / "graph.json"),
           "--params", str(tmp_path / "P.json"), "--out-poses", str(tmp_path / "global.json"),
           "--out-report", str(tmp_path / "report.json"), "--out-covariance", str(tmp_path / "covariance.json")]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)


def test_stage_command_line(tmp_path):
    rng = np.random.default_rng(13)
    ids, truth, initial, points = synthetic_campaign(rng, 4, per_scan=8000)
    params = {"voxel_m": 0.1, "max_pair_distance_m": 0.3}
    run = _stage(tmp_path, ids, initial, points, [(ids[0], ids[1]), (ids[1], ids[2])], params)
    assert run.returncode == 0, run.stderr
    assert f"left out of the global poses: {ids[3]}" in run.stderr
    poses = {s: np.array(T) for s, T in json.loads((tmp_path / "global.json").read_text()).items()}
    assert sorted(poses) == ids[:3]
    assert errors(poses, truth, ids[:3])[:, 0].max() < 0.01
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["reference"] == ids[0] and report["left_out"] == [ids[3]]
    assert [e["kind"] for e in report["edges"]] == ["sequential", "sequential"]
    covariance = json.loads((tmp_path / "covariance.json").read_text())
    assert sorted(covariance) == ids[:3] and np.array_equal(covariance[ids[0]], np.zeros((6, 6)))
    assert all(np.all(np.linalg.eigvalsh(np.asarray(covariance[s])) > 0) for s in ids[1:3])

    del initial[ids[2]]  # an edge to a scan without an initial pose is refused, and no output survives
    run = _stage(tmp_path, ids, initial, points, [(ids[0], ids[1]), (ids[1], ids[2])], params)
    assert run.returncode == 2
    assert f"graph.json: edges[1].pair: scan '{ids[2]}' has no initial pose" in run.stderr
    assert not (tmp_path / "global.json").exists() and not (tmp_path / "report.json").exists()
    assert not (tmp_path / "covariance.json").exists()


def test_reduced_copies_made_for_other_settings_are_refused(tmp_path):
    """A copy reduced at 5 cm handed to a run asking for 10 cm would change the answer without a word."""
    rng = np.random.default_rng(14)
    ids, truth, initial, points = synthetic_campaign(rng, 2, per_scan=3000)
    run = _stage(tmp_path, ids, initial, points, [(ids[0], ids[1])], {"voxel_m": 0.1}, voxel_m=0.05)
    assert run.returncode == 2
    assert f"{ids[0]}.npz: meta.params.global_voxel_m: the copy was reduced with 0.05, this run asks for 0.1" in run.stderr


def test_the_reduced_copy_is_what_the_optimiser_would_make(tmp_path):
    """Reduced by its own job or inside the optimiser: the same points (the reduction is idempotent)."""
    from scanflow.reduced_copies import read_reduced, reduce_scan, write_reduced

    rng = np.random.default_rng(15)
    _, _, _, points = synthetic_campaign(rng, 1, per_scan=20000)
    xyz = next(iter(points.values()))
    copies = reduce_scan(xyz, 0.1, 6.0, 0.1)
    write_reduced(tmp_path / "s.npz", "s", copies, {"global_voxel_m": 0.1, "global_max_range_m": 6.0, "graph_voxel_m": 0.1}, len(xyz))
    back = read_reduced(tmp_path / "s.npz", "global", {"global_voxel_m": 0.1})
    assert np.array_equal(back, lum.reduce_points(xyz, 0.1, 6.0)) and 500 < len(back) < len(xyz)
    assert np.array_equal(lum.reduce_points(back, 0.1, 6.0), back)
    with pytest.raises(ScanflowError, match="no such reduced copy"):
        np.savez(tmp_path / "bad.npz", meta=np.array("{}"))
        read_reduced(tmp_path / "bad.npz", "graph")


def test_marginal_covariances_match_gtsam():
    """posegraph.marginal_covariances against GTSAM's Marginals on the same graph (its Pose3 order,
    rotation first, a perturbation on the right): the same Laplace approximation."""
    gtsam = pytest.importorskip("gtsam", reason="GTSAM (PyPI gtsam) is the reference of this test")
    rng = np.random.default_rng(7)
    truth, graph = noisy_loop(rng, n=12)
    A = rng.normal(size=(len(graph.edges), 6, 6))
    graph.information = graph.information + 30 * A @ np.swapaxes(A, 1, 2)  # correlated, not diagonal
    graph.poses, _ = posegraph.optimise(graph)
    ours = posegraph.marginal_covariances(graph)
    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k, T in enumerate(graph.poses):
        values.insert(k, gtsam.Pose3(T))
    for (i, j), Z, info in zip(graph.edges, graph.measurements, graph.information):
        noise = gtsam.noiseModel.Gaussian.Information(posegraph.rotation_first(info))
        factors.add(gtsam.BetweenFactorPose3(int(i), int(j), gtsam.Pose3(Z), noise))
    factors.add(gtsam.PriorFactorPose3(0, values.atPose3(0), gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)))
    marginals = gtsam.Marginals(factors, values)
    assert sorted(ours) == list(range(1, 12))
    for k in range(1, 12):
        theirs = marginals.marginalCovariance(k)
        # Measured: 3.4e-4 of the largest entry (the two linearise the rotation error alike to first order)
        assert np.abs(posegraph.rotation_first(ours[k]) - theirs).max() < 2e-3 * np.abs(theirs).max()


def test_scan_covariances_predict_the_errors_of_a_synthetic_campaign():
    """The scans' covariances from the global registration, scaled by the pairs' residual, against the
    true errors: positive definite, the reference zero, and sigmas of the order of the errors."""
    rng = np.random.default_rng(11)
    ids, truth, initial, points = synthetic_campaign(rng, 8)
    edges = list(zip(ids, ids[1:])) + [(ids[-1], ids[0])]
    poses, report = lum.optimise_scans(points, initial, edges, ids[0], {"voxel_m": 0.1, "max_pair_distance_m": 0.3})
    cov = {s: np.asarray(c) for s, c in report["covariance"].items()}
    assert sorted(cov) == sorted(ids) and not cov[ids[0]].any()
    ratios = []
    for s in ids[1:]:
        assert np.all(np.linalg.eigvalsh(cov[s]) > 0)
        E = se3.inverse(truth[ids[0]] @ se3.inverse(poses[ids[0]]) @ poses[s]) @ truth[s]
        err = float(np.linalg.norm(E[:3, 3]))
        sigma = float(np.sqrt(np.trace(cov[s][3:, 3:])))
        ratios.append(err / sigma)
    print(f"position error / sigma per scan: {np.round(ratios, 2)}, residual sigma {report['covariance_sigma_m']:.4f} m")
    assert 0 < report["covariance_sigma_m"] < 0.05
    assert 0.25 < float(np.median(ratios)) < 4  # measured 1.24: neither far too sure nor far too shy
