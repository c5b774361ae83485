"""Sensor-log drivers (wheels, imu, scan stops, tracking, markers): round trips and damaged files.

Every damaged file must end in a DriverError naming the file and the line.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers import csv_log, imu, scan_stops, tracking_log, wheels
from scanflow.errors import DriverError

N = 8


def _rows(kind: str, rng: np.random.Generator) -> dict:
    t = 0.5 + np.arange(N) * 0.01
    if kind == "wheels":
        return {
            "t_s": t,
            "left_ticks": np.cumsum(rng.integers(-5, 30, N)),
            "right_ticks": np.cumsum(rng.integers(-5, 30, N)),
        }
    if kind == "imu":
        return {"t_s": t, "yaw_rate_rad_s": rng.normal(0, 0.3, N)}
    if kind == "stops":
        starts = 10.0 + 70.0 * np.arange(N)
        return {"scan_id": [f"scan{k:03d}" for k in range(N)], "t_start_s": starts, "t_end_s": starts + 60.5}
    if kind == "tracking":
        q = Rotation.random(N, random_state=rng.integers(1 << 30)).as_quat()  # x, y, z, w
        xyz = rng.uniform(-20, 20, (N, 3))
        return {
            "t_s": t,
            "x_m": xyz[:, 0],
            "y_m": xyz[:, 1],
            "z_m": xyz[:, 2],
            "qw": q[:, 3],
            "qx": q[:, 0],
            "qy": q[:, 1],
            "qz": q[:, 2],
        }
    if kind == "markers":
        xyz = rng.uniform(-20, 20, (N, 3))
        return {"id": [f"M{k}" for k in range(N)], "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2]}
    raise AssertionError(kind)


LOGS = {  # kind -> (file name, tag, formats, reader)
    "wheels": ("wheels.csv", wheels.TAG, wheels.FORMATS, wheels.read),
    "imu": ("imu.csv", imu.TAG, imu.FORMATS, imu.read),
    "stops": ("scans.csv", scan_stops.TAG, scan_stops.FORMATS, scan_stops.read),
    "tracking": ("tracking.csv", tracking_log.TAG, tracking_log.FORMATS, tracking_log.read),
    "markers": ("markers.csv", tracking_log.MARKERS_TAG, tracking_log.MARKERS_FORMATS, tracking_log.read_markers),
}


def write(tmp_path, kind, seed=0):
    name, tag, formats, _ = LOGS[kind]
    rows = _rows(kind, np.random.default_rng(seed))
    path = tmp_path / name
    csv_log.write_log(path, tag, formats, rows)
    return path, rows


@pytest.mark.parametrize("kind", ["wheels", "imu"])
def test_round_trip_columns(tmp_path, kind):
    path, rows = write(tmp_path, kind)
    got = LOGS[kind][3](path)
    assert list(got) == list(rows)
    for name, col in rows.items():
        np.testing.assert_allclose(got[name], col, atol=1e-9)
    if kind == "wheels":
        assert got["left_ticks"].dtype == np.int64 and got["right_ticks"].dtype == np.int64


def test_round_trip_stops(tmp_path):
    path, rows = write(tmp_path, "stops")
    got = scan_stops.read(path)
    assert list(got) == rows["scan_id"]
    assert got["scan003"] == (pytest.approx(220.0), pytest.approx(280.5))


def test_round_trip_tracking(tmp_path):
    path, rows = write(tmp_path, "tracking")
    got = tracking_log.read(path)
    T = got["T_track_sensor"]
    assert T.shape == (N, 4, 4)
    R = Rotation.from_quat(np.stack([rows["qx"], rows["qy"], rows["qz"], rows["qw"]], axis=1)).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-8)
    np.testing.assert_allclose(T[:, :3, 3], np.stack([rows["x_m"], rows["y_m"], rows["z_m"]], axis=1), atol=1e-6)
    np.testing.assert_array_equal(T[:, 3], np.tile([0, 0, 0, 1.0], (N, 1)))


def test_round_trip_markers(tmp_path):
    path, rows = write(tmp_path, "markers")
    got = tracking_log.read_markers(path)
    assert list(got) == rows["id"]
    np.testing.assert_allclose(got["M5"], [rows["x_m"][5], rows["y_m"][5], rows["z_m"][5]], atol=1e-6)


# ---------------------------------------------------------------------------------------- damaged files


def _edit(lines, number, change):
    """Apply ``change`` to the fields of line ``number`` (1-based)."""
    fields = lines[number - 1].split(",")
    lines[number - 1] = ",".join(change(fields))


def damage(kind: str, how: str, text: str) -> tuple[str, int]:
    """The damaged text and the line the error must name."""
    lines = text.splitlines()
    if how == "wrong tag":
        lines[0] = "# scanflow-something-else v1"
        return "\n".join(lines) + "\n", 1
    if how == "wrong header":
        fields = lines[1].split(",")
        lines[1] = ",".join(fields[1:] + fields[:1])
        return "\n".join(lines) + "\n", 2
    if how == "not a number":
        _edit(lines, 5, lambda f: f[:-1] + ["1.5x"])
        return "\n".join(lines) + "\n", 5
    if how == "short line":
        _edit(lines, 6, lambda f: f[:-1])
        return "\n".join(lines) + "\n", 6
    if how == "time backwards":
        col = 1 if kind == "stops" else 0  # stops: a stop starting before the previous one ended
        earlier = lines[5].split(",")[col]
        _edit(lines, 7, lambda f: f[:col] + [earlier] + f[col + 1 :])
        return "\n".join(lines) + "\n", 7
    if how == "non-unit quaternion":
        _edit(lines, 4, lambda f: f[:4] + [f"{float(f[4]) * 1.001 + 0.001:.9f}"] + f[5:])
        return "\n".join(lines) + "\n", 4
    if how == "duplicate id":
        first = lines[2].split(",")[0]
        _edit(lines, 8, lambda f: [first] + f[1:])
        return "\n".join(lines) + "\n", 8
    if how == "stop ends before it starts":
        _edit(lines, 5, lambda f: [f[0], f[2], f[1]])
        return "\n".join(lines) + "\n", 5
    if how == "truncated":
        return text[: text.rindex(",") + 2], len(lines)  # cut mid-line: one character of the last field
    if how == "empty":
        return "", 1
    if how == "no rows":
        return "\n".join(lines[:2]) + "\n", 3
    raise AssertionError(how)


DAMAGES = [
    "wrong tag",
    "wrong header",
    "not a number",
    "short line",
    "time backwards",
    "non-unit quaternion",
    "duplicate id",
    "stop ends before it starts",
    "truncated",
    "empty",
    "no rows",
]
ONLY = {
    "time backwards": {"wheels", "imu", "stops", "tracking"},
    "non-unit quaternion": {"tracking"},
    "duplicate id": {"stops", "markers"},
    "stop ends before it starts": {"stops"},
}
CASES = [(k, h) for k in LOGS for h in DAMAGES if k in ONLY.get(h, LOGS)]


@pytest.mark.parametrize(("kind", "how"), CASES)
def test_damaged_log(tmp_path, kind, how):
    path, _ = write(tmp_path, kind)
    text, line = damage(kind, how, path.read_text())
    path.write_text(text)
    with pytest.raises(DriverError) as err:
        LOGS[kind][3](path)
    message = str(err.value)
    assert message.startswith(f"{path}: line {line}: "), message
    assert "\n" not in message


def test_truncated_row_that_still_parses(tmp_path):
    """A cut last row can still be three valid numbers: only the missing line end shows the damage."""
    path, _ = write(tmp_path, "wheels")
    text = path.read_text()
    path.write_text(text[:-2])  # drop the line end and the last digit
    with pytest.raises(DriverError, match=rf"{path.name}: line {N + 2}: truncated"):
        wheels.read(path)


def test_missing_file(tmp_path):
    with pytest.raises(DriverError, match="imu.csv: log file not found"):
        imu.read(tmp_path / "imu.csv")
