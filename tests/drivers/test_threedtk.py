"""3DTK driver on the real example scans and the reference numbers of REFERENCE_slam6d.md."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import read_scan_file, threedtk
from scanflow import se3
from scanflow.errors import DriverError

# Raw last lines of slam6d's .frames (run A) and the right-handed matrices printed beside them.
FRAMES_RAW = {
    "scan001": "0.999901 -0.0102071 0.00966317 0 0.01056 0.999252 -0.0372061 0 -0.00927618 0.0373045 "
    "0.999261 0 -4.43691 -14.7883 154.437 1 2",
    "scan002": "0.999877 -0.00722709 0.0139374 0 0.00785894 0.998919 -0.0458262 0 -0.0135912 0.0459301 "
    "0.998852 0 -2.73424 -14 335.629 1 1",
}
FRAMES_RH = {
    "scan001": [
        [0.999261, -0.009663, -0.037206, 1.5444],
        [0.009276, 0.999901, -0.010560, 0.0444],
        [0.037304, 0.010207, 0.999252, -0.1479],
    ],
    "scan002": [
        [0.998852, -0.013937, -0.045826, 3.3563],
        [0.013591, 0.999877, -0.007859, 0.0273],
        [0.045930, 0.007227, 0.998919, -0.1400],
    ],
}
# Odometry (.pose) as printed there: t (m) and yaw/pitch/roll (ZYX, degrees).
ODOMETRY = {
    "scan001": ((1.5692, 0.0311, -0.0751), (0.853, 1.357, 0.582)),
    "scan002": ((3.3797, 0.0800, -0.1535), (0.471, 1.113, 0.488)),
}


@pytest.mark.parametrize("scan_id", sorted(FRAMES_RAW))
def test_frames_line_converts_to_printed_right_handed_matrix(tmp_path, scan_id):
    path = tmp_path / f"{scan_id}.frames"
    path.write_text(FRAMES_RAW[scan_id] + "\n")
    (T, code), = threedtk.read_frames(path)
    want = np.array(FRAMES_RH[scan_id])
    assert code in (1, 2)
    assert np.abs(T[:3, 3] - want[:, 3]).max() <= 5e-5
    assert np.abs(T[:3, :3] - want[:, :3]).max() <= 1e-6
    assert se3.is_rigid(T, tol=1e-5)


def test_frames_round_trip(tmp_path):
    frames = [(se3.from_axis_angle([0.2, 1, 0.1], 0.3, [1.0, -2.0, 0.5]), 1), (np.eye(4), 3)]
    path = tmp_path / "x.frames"
    threedtk.write_frames(path, frames)
    back = threedtk.read_frames(path)
    assert [c for _, c in back] == [1, 3]
    for (T, _), (U, _) in zip(frames, back):
        assert np.abs(T - U).max() < 1e-7


@pytest.mark.parametrize("scan_id", sorted(ODOMETRY))
def test_pose_file_matches_printed_odometry(shared_data, scan_id):
    T = threedtk.read_pose(shared_data("3dtk_dat") / f"{scan_id}.pose")
    t_want, ypr_want = ODOMETRY[scan_id]
    from scipy.spatial.transform import Rotation

    ypr = Rotation.from_matrix(T[:3, :3]).as_euler("ZYX", degrees=True)
    assert np.abs(T[:3, 3] - t_want).max() <= 5e-5
    assert np.abs(ypr - ypr_want).max() <= 1e-3


def test_pose_round_trip(tmp_path):
    T = se3.from_axis_angle([0.3, -0.2, 1.0], 0.7, [1.25, -0.5, 0.125])
    threedtk.write_pose(tmp_path / "a.pose", T)
    assert np.abs(threedtk.read_pose(tmp_path / "a.pose") - T).max() < 1e-6


def test_reference_scan_pose_is_identity(shared_data):
    assert np.allclose(threedtk.read_pose(shared_data("3dtk_dat") / "scan000.pose"), np.eye(4))


def test_uos_scans_real_counts_and_frame(shared_data):
    folder = shared_data("3dtk_dat")
    for name in ("scan000", "scan001", "scan002"):
        scan = read_scan_file(folder / f"{name}.3d", "3dtk-uos")
        assert len(scan) == 81360
        assert scan.fields == ["x", "y", "z"]
    # First line of scan000.3d is "10.1 0 0" (cm, x right): 0.101 m to the scanner's right = -y.
    assert np.allclose(scan_first := read_scan_file(folder / "scan000.3d", "3dtk-uos").xyz[0], [0.0, -0.101, 0.0])
    assert scan_first.dtype == np.float64


def test_uos_xyz_round_trip_and_handedness(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-10, 10, size=(50, 3))
    from scanflow.scan import Scan

    threedtk.write_uos(tmp_path / "s.3d", Scan(xyz=pts, reflectance=np.linspace(0, 1, 50)))
    back = read_scan_file(tmp_path / "s.3d", "3dtk-uosr")
    assert np.abs(back.xyz - pts).max() < 1e-5 * 10
    assert np.allclose(back.reflectance, np.linspace(0, 1, 50), atol=1e-6)
    # A flips handedness (det -1), yet a 3DTK rotation stays a proper rotation in the scanner frame.
    assert np.isclose(np.linalg.det(threedtk.A), -1.0)
    R_lh = se3.from_axis_angle([1, 2, 3], 0.4)
    assert se3.is_rigid(threedtk.pose_from_3dtk(R_lh))
    np.savetxt(tmp_path / "m.xyz", pts)
    assert np.allclose(read_scan_file(tmp_path / "m.xyz", "3dtk-xyz").xyz, pts)


def test_grid_header_is_skipped(tmp_path):
    (tmp_path / "g.3d").write_text("2 x 1\n100 0 0\n0 100 0\n")
    scan = read_scan_file(tmp_path / "g.3d", "3dtk-uos")
    assert np.allclose(scan.xyz, [[0, -1, 0], [0, 0, 1]])


@pytest.mark.parametrize(
    "body, where",
    [
        ("1 2 3\n4 5 6\n7 x 9\n", "line 3"),
        ("1 2 3\n4 5\n", "line 2"),
        ("1 2 3\n4 5 6 7\n", "line 2"),
        ("1 2\n", "line 1"),
    ],
)
def test_malformed_scan_names_file_and_line(tmp_path, body, where):
    path = tmp_path / "bad.3d"
    path.write_text(body)
    with pytest.raises(DriverError) as err:
        read_scan_file(path, "3dtk-uos")
    assert "bad.3d" in str(err.value) and where in str(err.value)


def test_nan_and_empty_and_truncated(tmp_path, shared_data):
    (tmp_path / "nan.3d").write_text("1 2 3\nnan 0 0\n")
    with pytest.raises(DriverError, match="point 1.*NaN"):
        read_scan_file(tmp_path / "nan.3d", "3dtk-uos")
    (tmp_path / "empty.3d").write_text("")
    with pytest.raises(DriverError, match="empty"):
        read_scan_file(tmp_path / "empty.3d", "3dtk-uos")
    (tmp_path / "blank.3d").write_text("\n\n")
    with pytest.raises(DriverError, match="no points"):
        read_scan_file(tmp_path / "blank.3d", "3dtk-uos")
    raw = (shared_data("3dtk_dat") / "scan001.3d").read_bytes()
    (tmp_path / "cut.3d").write_bytes(raw[: len(raw) // 2 + 3])  # cut inside a line
    with pytest.raises(DriverError, match=r"cut\.3d: line \d+"):
        read_scan_file(tmp_path / "cut.3d", "3dtk-uos")


@pytest.mark.parametrize("body, where", [("1 2 3\n", None), ("1 2 3\n4 5\n", "line 2"), ("a b c\n1 2 3\n", "line 1")])
def test_malformed_pose(tmp_path, body, where):
    (tmp_path / "p.pose").write_text(body)
    with pytest.raises(DriverError) as err:
        threedtk.read_pose(tmp_path / "p.pose")
    assert "p.pose" in str(err.value)
    if where:
        assert where in str(err.value)
