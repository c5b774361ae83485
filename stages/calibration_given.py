"""calibration_given: a camera calibration the site gives as files (e.g. a lidar-camera pair's
intrinsic and extrinsic JSON), converted to scanflow's camera/intrinsics.json and
camera/extrinsics/<day>.json, so the colour stage reads the same files whatever their origin.
"""

import argparse

from drivers import pjlab_calib
from scanflow.files import write_json
from scanflow.stage import main


def convert_intrinsics(calibration: str, driver: str, photo: str, out_camera: str) -> None:
    """``driver`` pjlab-intrinsic; the image size comes from ``photo`` (the file's own size can disagree).
    Writes a camera in Camera.to_dict() form, which the intrinsics stage then takes as given."""
    write_json(out_camera, {"pjlab-intrinsic": pjlab_calib.read_intrinsics}[driver](calibration, photo))


def convert_extrinsic(calibration: str, driver: str, day: str, out_extrinsic: str) -> None:
    """``driver`` pjlab-extrinsic (T_camera_lidar in the file; the lidar is the scanner)."""
    T = {"pjlab-extrinsic": pjlab_calib.read_extrinsic}[driver](calibration)["T_scan_camera"]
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
    p.add_argument("--driver", required=True, choices=["pjlab-intrinsic", "pjlab-extrinsic"])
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
