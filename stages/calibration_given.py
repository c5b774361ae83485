"""calibration_given: a camera calibration the site gives as files (e.g. a lidar-camera pair's
intrinsic and extrinsic JSON), converted to scanflow's camera/intrinsics.json and
camera/extrinsics/<day>.json, so the colour stage reads the same files whatever their origin.
"""

import argparse

from drivers import camera_calib, pjlab_calib
from scanflow.files import write_json
from scanflow.stage import main

# The calibration drivers (docs/formats.md): the camera's intrinsics, and T_scan_camera.
INTRINSIC_DRIVERS = {
    "pjlab-intrinsic": pjlab_calib.read_intrinsics,
    "opencv-yaml": camera_calib.read_opencv_intrinsics,
    "ros-camera-info": camera_calib.read_ros_camera_info,
    "colmap-cameras": camera_calib.read_colmap_intrinsics,
    "kitti-calib": camera_calib.read_kitti_intrinsics,
}
EXTRINSIC_DRIVERS = {
    "pjlab-extrinsic": pjlab_calib.read_extrinsic,
    "kitti-calib": camera_calib.read_kitti_extrinsic,
    "matrix-T_camera_scan": lambda path: camera_calib.read_matrix(path, "T_camera_scan"),
    "matrix-T_scan_camera": lambda path: camera_calib.read_matrix(path, "T_scan_camera"),
}


def convert_intrinsics(calibration: str, driver: str, photo: str, out_camera: str) -> None:
    """The image size comes from ``photo`` (the file's own size can disagree). Writes a camera in
    Camera.to_dict() form, which the intrinsics stage then takes as given."""
    write_json(out_camera, INTRINSIC_DRIVERS[driver](calibration, photo))


def convert_extrinsic(calibration: str, driver: str, day: str, out_extrinsic: str) -> None:
    """T_scan_camera from the file, whichever way it maps (the driver knows: e.g. T_camera_lidar)."""
    T = EXTRINSIC_DRIVERS[driver](calibration)["T_scan_camera"]
    write_json(out_extrinsic, {"day": day, "T_scan_camera": T, "reprojection_px": None, "captures_used": 0, "source": "given", "method": f"given by {calibration.split('/')[-1]}"})


def convert(kind: str, calibration: str, driver: str, out: str, photo: str | None = None, day: str | None = None) -> None:
    if kind == "intrinsics":
        convert_intrinsics(calibration, driver, photo, out)
    else:
        convert_extrinsic(calibration, driver, day, out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/calibration_given.py", description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["intrinsics", "extrinsic"])
    p.add_argument("calibration", help="the given calibration file")
    p.add_argument("--driver", required=True, choices=sorted(set(INTRINSIC_DRIVERS) | set(EXTRINSIC_DRIVERS)))
    p.add_argument("--photo", help="a photo of the camera (intrinsics: its size)")
    p.add_argument("--day", help="extrinsic: the day it applies to")
    p.add_argument("--out", required=True)
    return p


def _from_snakemake(smk) -> dict:
    out = smk.output.get("camera") or smk.output.get("extrinsic")
    return dict(
        kind=smk.params.kind,
        calibration=smk.input.calibration,
        driver=smk.params.driver,
        out=out,
        photo=smk.input.get("photo"),
        day=smk.params.get("day"),
    )


if __name__ == "__main__":
    main("calibration_given", convert, build_parser, None, _from_snakemake, ("out",), globals().get("snakemake"))
