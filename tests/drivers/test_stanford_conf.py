"""Stanford .conf ground truth: the pose convention checked on the real bunny scans by overlap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from drivers import ply
from drivers.stanford_conf import read_conf
from scanflow import se3
from scanflow.errors import DriverError

BUNNY = "stanford_bunny_range_scans"
STEMS = ["bun000", "bun045", "bun090", "bun180", "bun270", "top2", "top3", "bun315", "chin", "ear_back"]


def test_bun_conf_poses(shared_data):
    poses = read_conf(shared_data(BUNNY) / "bun.conf")
    assert list(poses) == STEMS
    assert np.array_equal(poses["bun000"], np.eye(4))
    assert all(se3.is_rigid(T) for T in poses.values())
    # bmesh bun045.ply -0.0520211 -0.000383981 -0.0109223 0.00548449 -0.294635 -0.0038555 0.955586
    T = poses["bun045"]
    assert T[:3, 3].tolist() == [-0.0520211, -0.000383981, -0.0109223]
    R = Rotation.from_quat([0.00548449, -0.294635, -0.0038555, 0.955586]).as_matrix()
    assert np.allclose(T[:3, :3], R.T, atol=1e-12)
    # Not 45 degrees as the name says: 34.28 degrees with a 5 cm shift (bun090 is 90.18, bun315 45.21).
    assert np.degrees(se3.rotation_angle(T[:3, :3])) == pytest.approx(34.28, abs=0.01)


def _overlap(shared_data, poses, name: str, transposed: bool) -> float:
    """Fraction of ``name``'s points within 1 mm of a bun000 point, both in the world frame."""
    folder = shared_data(BUNNY)

    def world(stem):
        T = poses[stem]
        if transposed:  # the wrong reading: X_world = R(q) X_scan + t
            T = se3.make(T[:3, :3].T, T[:3, 3])
        return se3.transform_points(T, ply.read(folder / f"{stem}.ply").xyz)

    distance, _ = cKDTree(world("bun000")).query(world(name), distance_upper_bound=0.001)
    return float(np.mean(distance < 0.001))


@pytest.mark.parametrize("name, at_least", [("bun045", 0.85), ("bun315", 0.75)])
def test_convention_by_overlap(shared_data, name, at_least):
    poses = read_conf(shared_data(BUNNY) / "bun.conf")
    right = _overlap(shared_data, poses, name, transposed=False)
    wrong = _overlap(shared_data, poses, name, transposed=True)
    # Measured: bun045 91.4 % vs 0.3 %, bun315 79.6 % vs 1.6 % (SOURCE.txt: 91 % and 80 %).
    assert right >= at_least, f"{name}: only {right:.1%} of the points overlap bun000"
    assert wrong < 0.10, f"{name}: the transposed convention overlaps {wrong:.1%}"


@pytest.mark.parametrize(
    "line, text",
    [
        ("bmesh bun045.ply 0 0 zero 0 0 0 1", "not a number"),
        ("bmesh bun045.ply 0 0 0 0 0 1", "expected 'bmesh <file> tx ty tz qx qy qz qw'"),
        ("mesh bun045.ply 0 0 0 0 0 0 1", "expected a 'camera' or 'bmesh' line"),
        ("bmesh bun045.ply 0 0 0 0 0 0 2", "not a finite unit quaternion"),
        ("bmesh bun000.ply 0 0 0 0 0 0 1", "listed twice"),
    ],
)
def test_malformed_line_names_its_number(tmp_path, line, text):
    path = tmp_path / "bad.conf"
    path.write_text(f"camera 0 0 0 0 0 0 1\nbmesh bun000.ply 0 0 0 0 0 0 1\n\n{line}\n")
    with pytest.raises(DriverError) as err:
        read_conf(path)
    assert err.value.file == str(path) and err.value.where == "line 4" and text in str(err.value)


def test_stem_without_extension_and_empty_file(tmp_path):
    path = tmp_path / "a.conf"
    path.write_text("bmesh scans/bun270 1 2 3 0 0 0 1\n")
    assert np.array_equal(read_conf(path)["bun270"], se3.make(np.eye(3), [1, 2, 3]))
    path.write_text("camera 0 0 0 0 0 0 1\n")
    with pytest.raises(DriverError, match="no 'bmesh' lines"):
        read_conf(path)
