"""g2o pose graphs: the reader's checks, a write/read round trip, and the real parking garage optimised by
scanflow.posegraph and by GTSAM (the reference solver) to the same objective."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers import g2o
from scanflow import posegraph, se3
from scanflow.errors import DriverError

GARAGE = "g2o_parking_garage"
INFO = " ".join(["1 0 0 0 0 0", "1 0 0 0 0", "1 0 0 0", "4 0 0", "4 0", "4"])
V0 = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1"
V1 = "VERTEX_SE3:QUAT 1 1 0 0 0 0 0.7071068 0.7071068"
E01 = f"EDGE_SE3:QUAT 0 1 1 0 0 0 0 0.7071068 0.7071068 {INFO}"


def test_parking_garage_matches_gtsam(shared_data):
    gtsam = pytest.importorskip("gtsam", reason="GTSAM (PyPI gtsam) is the reference solver of this test")
    path = shared_data(GARAGE) / "parking-garage.g2o"
    graph = g2o.read(path)
    assert (len(graph.ids), len(graph.edges)) == (1661, 6275)
    assert posegraph.objective(graph) == pytest.approx(16725.44, rel=1e-4)  # the file's initial estimates

    ours, result = posegraph.optimise(graph)
    assert result.converged, result.message

    factors, initial = gtsam.readG2o(str(path), True)
    factors.add(gtsam.PriorFactorPose3(graph.ids[0], initial.atPose3(graph.ids[0]),
                                       gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))  # the same gauge: vertex 0 fixed
    lm = gtsam.LevenbergMarquardtParams()
    lm.setRelativeErrorTol(1e-10)  # its default 1e-5 stops while the flattest directions still move by ~1 cm
    lm.setAbsoluteErrorTol(1e-10)
    start = time.perf_counter()
    solved = gtsam.LevenbergMarquardtOptimizer(factors, initial, lm).optimize()
    gtsam_seconds = time.perf_counter() - start
    theirs = np.array([solved.atPose3(v).matrix() for v in graph.ids])

    f_ours, f_theirs = posegraph.objective(graph, ours), posegraph.objective(graph, theirs)
    print(f"parking garage: F {result.initial_objective:.6g} -> ours {f_ours:.10g} in {result.iterations} iterations "
          f"{result.seconds:.2f} s; GTSAM LM {f_theirs:.10g} (its own error {factors.error(solved):.10g} = F/2) "
          f"in {gtsam_seconds:.2f} s")
    # Measured: both 1.26838440 (GTSAM's own 0.634192), ours 5 iterations ~0.7-1 s, GTSAM ~0.2 s.
    assert abs(f_ours - f_theirs) <= 0.01 * f_theirs
    assert 2 * factors.error(solved) == pytest.approx(f_theirs, rel=1e-3)  # the two error definitions agree
    worst = max(se3.pose_error(a, b)[0] for a, b in zip(ours, theirs))
    assert worst < 1e-3, f"a vertex differs by {worst} m from GTSAM's"


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    poses = np.array([se3.make(se3.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 10) for _ in range(4)])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    meas = se3.inverse_many(poses[edges[:, 0]]) @ poses[edges[:, 1]]
    A = rng.normal(size=(4, 6, 6))
    info = A @ np.swapaxes(A, 1, 2) + 6 * np.eye(6)
    graph = posegraph.PoseGraph([10, 11, 12, 13], poses, edges, meas, info, fixed=[12])
    g2o.write(tmp_path / "g.g2o", graph)
    back = g2o.read(tmp_path / "g.g2o")
    assert back.ids == [10, 11, 12, 13] and back.fixed == [12]
    assert np.array_equal(back.edges, edges)
    assert np.abs(back.poses - poses).max() < 1e-9
    assert np.abs(back.measurements - meas).max() < 1e-9
    assert np.abs(back.information - info).max() < 1e-9
    assert posegraph.objective(back) < 1e-15  # consistent measurements


@pytest.mark.parametrize(
    "lines, where, text",
    [
        ([V0, "VERTEX_SE2 1 0 0 0"], "line 2", "unknown tag 'VERTEX_SE2'"),
        ([V0, "VERTEX_SE3:QUAT 1 0 0 0 0 0 1"], "line 2", "(8 values), found 7"),
        ([V0, "VERTEX_SE3:QUAT 1 0 0 x 0 0 0 1"], "line 2", "not a number"),
        ([V0, "VERTEX_SE3:QUAT 1 0 0 0 0 0 0 1.1"], "line 2", "is not unit"),
        ([V0, "VERTEX_SE3:QUAT 0 1 0 0 0 0 0 1"], "line 2", "already defined on line 1"),
        ([V0, "VERTEX_SE3:QUAT 1.5 0 0 0 0 0 0 1"], "line 2", "not a whole number"),
        ([V0, E01], "line 2", "names vertex 1, which the file does not define"),
        ([V0, V1, E01.replace(" 4 0 0 4 0 4", " 4 0 0 4 0 -4")], "line 3", "not positive definite"),
        ([V0, V1, E01.replace(INFO, INFO[:-2])], "line 3", "(30 values), found 29"),
        ([V0, V1, "FIX 2"], "line 3", "FIX names vertex 2"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path, lines, where, text):
    path = tmp_path / "bad.g2o"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DriverError) as err:
        g2o.read(path)
    assert err.value.file == str(path) and err.value.where == where and text in str(err.value)


def test_empty_and_missing_files(tmp_path):
    (tmp_path / "empty.g2o").write_text("# nothing\n\n")
    with pytest.raises(DriverError, match="holds no pose graph"):
        g2o.read(tmp_path / "empty.g2o")
    with pytest.raises(DriverError, match="file not found"):
        g2o.read(tmp_path / "absent.g2o")
