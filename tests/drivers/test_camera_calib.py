"""Calibration drivers (drivers/camera_calib.py) on real files where the shared data has them (OpenCV's
left_intrinsics.yml) and on files written to each format's published definition: OpenCV FileStorage
XML written by OpenCV itself, ROS camera_info as camera_calibration_parsers writes it, COLMAP's
cameras.txt, KITTI's object calib with the devkit's first frame, a 4x4 text matrix. Each convention
is checked by projecting points both ways (the format's own formula against scanflow's camera)."""

import textwrap

import cv2
import numpy as np
import pytest

from drivers import camera_calib as cc
from scanflow import se3
from scanflow.errors import DriverError

# KITTI object devkit, training/calib/000000.txt (the published first frame)
KITTI_000000 = """\
P0: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 0.000000000000e+00 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 -3.797842000000e+02 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 4.575831000000e+01 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 -3.454157000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.981016000000e-03
P3: 7.070493000000e+02 0.000000000000e+00 6.040814000000e+02 -3.341081000000e+02 0.000000000000e+00 7.070493000000e+02 1.805066000000e+02 2.330660000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.201153000000e-03
R0_rect: 9.999128000000e-01 1.009263000000e-02 -8.511932000000e-03 -1.012729000000e-02 9.999406000000e-01 -4.037671000000e-03 8.470675000000e-03 4.123522000000e-03 9.999556000000e-01
Tr_velo_to_cam: 6.927964000000e-03 -9.999722000000e-01 -2.757829000000e-03 -2.457729000000e-02 -1.162982000000e-03 2.749836000000e-03 -9.999955000000e-01 -6.127237000000e-02 9.999753000000e-01 6.931141000000e-03 -1.143899000000e-03 -3.321029000000e-01
Tr_imu_to_velo: 9.999976000000e-01 7.553071000000e-04 -2.035826000000e-03 -8.086759000000e-01 -7.854027000000e-04 9.998898000000e-01 -1.482298000000e-02 3.195559000000e-01 2.024406000000e-03 1.482454000000e-02 9.998881000000e-01 -7.997231000000e-01
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def project(cam: dict, points_cam: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points through scanflow's camera (OpenCV's model and convention)."""
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    px, _ = cv2.projectPoints(points_cam, np.zeros(3), np.zeros(3), K, np.array(cam["dist"]))
    return px.reshape(-1, 2)


def points_in_front(n=50, seed=4):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1, 1, n), rng.uniform(4, 20, n)])


def test_opencv_yaml_real_reference_calibration(shared_data):
    """OpenCV's own calibration of its left sample camera (left_intrinsics.yml), numbers as printed."""
    cam = cc.read_opencv_intrinsics(shared_data("opencv_chessboard_stereo") / "left_intrinsics.yml")
    assert (cam["width"], cam["height"]) == (640, 480)
    assert cam["fx"] == cam["fy"] == pytest.approx(535.91573396163199, abs=1e-12)
    assert (cam["cx"], cam["cy"]) == pytest.approx((342.28315473308373, 235.57082909788173), abs=1e-12)
    assert cam["dist"] == pytest.approx([-0.26637260909660682, -0.038588898922304653, 0.0017831947042852964,
                                         -0.00028122100441115472, 0.23839153080878486], abs=1e-15)  # fmt: skip
    assert cam["source"]["format"] == "opencv FileStorage" and cam["source"]["size_from"] == "file"


def test_opencv_xml_written_by_opencv_reads_like_the_yaml(shared_data, tmp_path):
    yml = cc.read_opencv_intrinsics(shared_data("opencv_chessboard_stereo") / "left_intrinsics.yml")
    K = np.array([[yml["fx"], 0, yml["cx"]], [0, yml["fy"], yml["cy"]], [0, 0, 1]])
    fs = cv2.FileStorage(str(tmp_path / "left.xml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("cameraMatrix", K)
    fs.write("distCoeffs", np.array(yml["dist"] + [0.0, 0.0, 0.0]).reshape(1, 8))  # 8 terms, the rest 0
    fs.release()
    assert (tmp_path / "left.xml").read_text().startswith("<?xml")
    xml = cc.read_opencv_intrinsics(tmp_path / "left.xml")
    for key in ("width", "height", "fx", "fy", "cx", "cy", "dist"):
        assert xml[key] == pytest.approx(yml[key], abs=1e-12), key


def test_ros_camera_info(tmp_path):
    path = write(tmp_path, "head_camera.yaml", """\
        image_width: 1280
        image_height: 960
        camera_name: head_camera
        camera_matrix:
          rows: 3
          cols: 3
          data: [1100.5, 0, 641.2, 0, 1101.25, 479.8, 0, 0, 1]
        distortion_model: plumb_bob
        distortion_coefficients:
          rows: 1
          cols: 5
          data: [-0.12, 0.05, 0.001, -0.0005, 0.0]
        rectification_matrix:
          rows: 3
          cols: 3
          data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
        projection_matrix:
          rows: 3
          cols: 4
          data: [1050, 0, 640, 0, 0, 1050, 480, 0, 0, 0, 1, 0]
        """)
    cam = cc.read_ros_camera_info(path)
    assert (cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == (1280, 960, 1100.5, 1101.25, 641.2, 479.8)
    assert cam["dist"] == [-0.12, 0.05, 0.001, -0.0005, 0.0]  # K and D: the unrectified camera, not P
    assert cam["source"]["camera_name"] == "head_camera"


def test_colmap_models_in_colmap_pixels_give_the_same_projection(tmp_path):
    """COLMAP's cx, cy put the top-left pixel's centre at 0.5: pycolmap's own projection of the file's
    camera lands where scanflow's (OpenCV) camera does, 0.5 px apart in both axes."""
    import pycolmap

    lines = {
        "SIMPLE_PINHOLE": "1 SIMPLE_PINHOLE 640 480 500 320.5 240.5",
        "PINHOLE": "1 PINHOLE 640 480 500 510 320.5 240.5",
        "OPENCV": "1 OPENCV 1920 1280 1500 1502 960.2 640.9 -0.1 0.02 0.001 -0.002",
        "FULL_OPENCV": "1 FULL_OPENCV 1920 1280 1500 1502 960.2 640.9 -0.1 0.02 0.001 -0.002 0.003 0 0 0",
    }
    points = points_in_front()
    for model, line in lines.items():
        path = write(tmp_path, f"{model}.txt", f"# Camera list with one line of data per camera:\n"
                     f"#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: 1\n{line}\n")  # fmt: skip
        cam = cc.read_colmap_intrinsics(path)
        fields = line.split()
        reference = pycolmap.Camera(model=model, width=int(fields[2]), height=int(fields[3]),
                                    params=[float(v) for v in fields[4:]])  # fmt: skip
        assert reference.verify_params()
        colmap_px = np.asarray(reference.img_from_cam(points))
        assert np.abs(project(cam, points) + 0.5 - colmap_px).max() < 1e-6, model
        assert cam["source"]["model"] == model


def test_kitti_calib_projects_like_the_devkit(tmp_path):
    """The devkit's formula x = P2 R0_rect Tr_velo_to_cam X_velo against scanflow's camera and T_scan_camera."""
    path = write(tmp_path, "000000.txt", KITTI_000000)
    with pytest.raises(DriverError, match="gives no image size"):
        cc.read_kitti_intrinsics(path)
    photo = tmp_path / "000000.png"
    cv2.imwrite(str(photo), np.zeros((375, 1242, 3), np.uint8))
    cam = cc.read_kitti_intrinsics(path, photo)
    assert (cam["width"], cam["height"], cam["dist"]) == (1242, 375, [0.0] * 5)
    T_scan_camera = np.array(cc.read_kitti_extrinsic(path)["T_scan_camera"])
    rng = np.random.default_rng(1)
    velo = np.column_stack([rng.uniform(5, 40, 200), rng.uniform(-8, 8, 200), rng.uniform(-1.5, 1.0, 200)])
    table = {ln.split(":")[0]: np.array(ln.split(":")[1].split(), float) for ln in KITTI_000000.splitlines()}
    R0 = np.eye(4)
    R0[:3, :3] = table["R0_rect"].reshape(3, 3)
    Tr = np.vstack([table["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    x = table["P2"].reshape(3, 4) @ R0 @ Tr @ np.column_stack([velo, np.ones(len(velo))]).T
    devkit = (x[:2] / x[2]).T
    ours = project(cam, se3.transform_points(se3.inverse(T_scan_camera), velo))
    assert np.abs(ours - devkit).max() < 0.01  # px; the rotations' re-orthonormalisation moves them by less


def test_matrix_text_either_direction(tmp_path):
    T = se3.make(se3.from_axis_angle([0.3, -0.2, 0.9], 1.1)[:3, :3], [0.1, -0.05, 0.2])
    text = "# camera from scanner\n" + "\n".join(", ".join(f"{v:.12f}" for v in row) for row in T) + "\n"
    path = write(tmp_path, "T.txt", text)
    a = cc.read_matrix(path, "T_camera_scan")
    b = cc.read_matrix(path, "T_scan_camera")
    assert np.allclose(a["T_scan_camera"], se3.inverse(T), atol=1e-9)
    assert np.allclose(b["T_scan_camera"], T, atol=1e-9)


@pytest.mark.parametrize(("name", "text", "read", "match"), [
    ("a.yml", "%YAML:1.0\n---\nimage_width: 640\n", cc.read_opencv_intrinsics, "camera_matrix: missing"),
    ("a.yml", "just words\n", cc.read_opencv_intrinsics, "line 1: not an OpenCV FileStorage"),
    ("a.yml", "%YAML:1.0\n---\ncamera_matrix: 3\n", cc.read_opencv_intrinsics, "camera_matrix: expected an !!opencv-matrix"),
    ("a.yml", "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [1, 0, 1, 0, 1, 1, 0, 0, 1]\n"
     "distortion_coefficients: !!opencv-matrix\n  rows: 1\n  cols: 3\n  dt: d\n  data: [0, 0, 0]\n",
     cc.read_opencv_intrinsics, "distortion_coefficients: expected 4 or 5 or 8 finite numbers"),
    ("r.yaml", "image_width: 10\nimage_height: 10\ncamera_matrix: {rows: 3, cols: 3, data: [1,0,5,0,1,5,0,0,1]}\n"
     "distortion_model: equidistant\n", cc.read_ros_camera_info, "distortion_model: expected plumb_bob"),
    ("r.yaml", "image_width: -5\n", cc.read_ros_camera_info, "image_width: expected a positive whole number"),
    ("r.yaml", "a: [\n", cc.read_ros_camera_info, "invalid YAML"),
    ("c.txt", "1 RADIAL 640 480 500 320 240 0.1 0.2\n", cc.read_colmap_intrinsics, "line 1 MODEL: expected one of"),
    ("c.txt", "1 PINHOLE 640 480 500 320 240\n", cc.read_colmap_intrinsics, r"PARAMS \(PINHOLE: fx fy cx cy\): expected 4"),
    ("c.txt", "1 PINHOLE 640 480 500 500 320 240\n2 PINHOLE 640 480 500 500 320 240\n", cc.read_colmap_intrinsics,
     "line 2: 2 cameras"),
    ("c.txt", "1 FULL_OPENCV 640 480 500 500 320 240 0 0 0 0 0 0.1 0 0\n", cc.read_colmap_intrinsics,
     "terms beyond k1 k2 p1 p2 k3 must be 0"),
    ("c.txt", "1 PINHOLE 640 480 -500 500 320 240\n", cc.read_colmap_intrinsics, "focal lengths must be positive"),
    ("k.txt", "R0_rect: 1 0 0 0 1 0 0 0 1\n", cc.read_kitti_extrinsic, "P2: missing"),
    ("k.txt", "P2: 1 2 3\n", cc.read_kitti_extrinsic, r"line 1 \(P2\): expected 12 finite numbers"),
    ("k.txt", "P2 1 2 3\n", cc.read_kitti_extrinsic, "line 1: expected 'NAME: numbers'"),
])  # fmt: skip
def test_bad_files_get_one_line_naming_file_and_field(tmp_path, name, text, read, match):
    path = write(tmp_path, name, text)
    with pytest.raises(DriverError, match=match) as e:
        read(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_bad_matrices(tmp_path):
    with pytest.raises(DriverError, match="expected 16 finite numbers"):
        cc.read_matrix(write(tmp_path, "m.txt", " ".join(["1"] * 15)), "T_scan_camera")
    with pytest.raises(DriverError, match="found 'x'"):
        cc.read_matrix(write(tmp_path, "m.txt", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 x"), "T_scan_camera")
    with pytest.raises(DriverError, match="T_scan_camera: not a rotation"):
        cc.read_matrix(write(tmp_path, "m.txt", "2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"), "T_scan_camera")
    with pytest.raises(DriverError, match="the last row must be 0 0 0 1"):
        cc.read_matrix(write(tmp_path, "m.txt", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1"), "T_camera_scan")
    with pytest.raises(DriverError, match="not a text file"):
        (tmp_path / "b.txt").write_bytes(b"\xff\xfe\x00garbage")
        cc.read_matrix(tmp_path / "b.txt", "T_camera_scan")


def test_the_stage_and_the_config_know_the_same_drivers():
    import importlib.util

    from scanflow import config

    spec = importlib.util.spec_from_file_location("calibration_given", config.REPO / "stages" / "calibration_given.py")
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    assert sorted(stage.INTRINSIC_DRIVERS) == sorted(config.INTRINSIC_CALIBRATION_DRIVERS)
    assert sorted(stage.EXTRINSIC_DRIVERS) == sorted(config.EXTRINSIC_CALIBRATION_DRIVERS)
