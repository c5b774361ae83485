"""ASCII point driver: the real PJLab LiDAR sweep (ASCII PCD body) and small damaged exports."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import ascii_points
from scanflow.errors import DriverError

XYZR = ["x", "y", "z", "reflectance"]


def test_pjlab_pcd_body(shared_data):
    path = shared_data("pjlab_lidar_camera_pair") / "0.pcd"
    scan = ascii_points.read(path, columns=XYZR, skip_lines=11)  # 11 PCD header lines
    assert len(scan) == 78238
    assert scan.fields == XYZR
    assert scan.xyz.dtype == np.float64 and scan.reflectance.dtype == np.float32
    assert scan.xyz[0].tolist() == [21.647913, 0.19822195, -1.8524752]
    assert (scan.reflectance.min(), scan.reflectance.max()) == (0.0, 254.0)  # SOURCE.txt: intensity 0..254
    assert scan.meta == {"source_format": "ascii", "columns": XYZR}
    assert scan.validated(str(path)) is scan


def _write(tmp_path, text: str):
    path = tmp_path / "points.txt"
    path.write_text(text)
    return path


def test_bad_token_names_line_7(tmp_path):
    # Line 1-2 are skipped, line 3 is a comment, line 5 is blank: the file's own numbering is kept.
    path = _write(tmp_path, "Leica export\nunits mm\n# x y z i\n1 2 3 10\n\n4 5 6 20\n7 8 nine 30\n1 1 1 1\n")
    with pytest.raises(DriverError) as err:
        ascii_points.read(path, columns=XYZR, skip_lines=2)
    assert err.value.file == str(path) and err.value.where == "line 7"
    assert "line 7" in str(err.value) and "'nine'" in str(err.value) and "column 3 (z)" in str(err.value)


@pytest.mark.parametrize("bad, found", [("4 5 6", 3), ("4 5 6 20 99", 5)])
def test_wrong_count_of_columns_names_its_line(tmp_path, bad, found):
    path = _write(tmp_path, f"1 2 3 10\n# comment\n{bad}\n7 8 9 30\n")
    with pytest.raises(DriverError) as err:
        ascii_points.read(path, columns=XYZR)
    assert err.value.where == "line 3" and f"expected 4 values (x y z reflectance), found {found}" in str(err.value)


def test_scale_delimiter_and_ignored_text_column(tmp_path):
    path = _write(
        tmp_path,
        "X,Y,Z,R,G,B,date\n1000,-2500,300,255,0,17,2024-05-02\n12,34,56,1,2,3,2024-05-03 # inline comment\n",
    )
    scan = ascii_points.read(
        path, columns=["x", "y", "z", "red", "green", "blue", "ignore"], delimiter=",", skip_lines=1, scale=0.001
    )
    assert np.allclose(scan.xyz, [[1.0, -2.5, 0.3], [0.012, 0.034, 0.056]], rtol=0, atol=1e-15)
    assert scan.rgb.tolist() == [[255, 0, 17], [1, 2, 3]] and scan.rgb.dtype == np.uint8
    assert scan.reflectance is None


def test_grid_and_time_columns(tmp_path):
    path = _write(tmp_path, "0 7 1.5 2.5 3.5 0.25 17\n1 7 4.5 5.5 6.5 0.5 18\n")
    scan = ascii_points.read(path, columns=["row", "column", "x", "y", "z", "time", "reflectance"])
    assert scan.row.tolist() == [0, 1] and scan.column.tolist() == [7, 7] and scan.grid_shape() == (2, 8)
    assert scan.time.tolist() == [0.25, 0.5] and scan.reflectance.tolist() == [17.0, 18.0]


@pytest.mark.parametrize(
    "columns, text",
    [
        (["x", "y", "reflectance", "ignore"], "missing ['z']"),
        (["x", "y", "z", "colour"], "unknown column names ['colour']"),
        (["x", "y", "z", "x"], "named more than once: ['x']"),
        (["x", "y", "z", "red"], "name all of ['red', 'green', 'blue']"),
    ],
)
def test_bad_columns_option(tmp_path, columns, text):
    path = _write(tmp_path, "1 2 3 4\n")
    with pytest.raises(DriverError) as err:
        ascii_points.read(path, columns=columns)
    assert err.value.where == "columns" and text in str(err.value)


def test_empty_and_out_of_range_colour(tmp_path):
    with pytest.raises(DriverError, match="no point lines"):
        ascii_points.read(_write(tmp_path, "# only a comment\n\n"), columns=XYZR)
    with pytest.raises(DriverError) as err:
        ascii_points.read(
            _write(tmp_path, "1 2 3 0 0 0\n1 2 3 300 0 0\n"), columns=["x", "y", "z", "red", "green", "blue"]
        )
    assert err.value.where == "red" and "point 1 has 300.0" in str(err.value)
