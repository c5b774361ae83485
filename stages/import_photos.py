"""import_photos: the photos of one scan position (or calibration capture), checked and listed.

Every photo is decoded once (a truncated JPEG is an error, not a grey stripe), its EXIF read, and its
head angle taken from the day's head-angle log; the list goes to ``import/photos/<id>.json``. The
photos themselves stay where they are: the undistort stage reads them from the raw folder.
"""

import argparse
import logging
from pathlib import Path

from drivers import head_angles, photo
from scanflow.errors import DriverError
from scanflow.files import sha256, write_json
from scanflow.stage import main


def import_photos(
    photos: list[str],
    names: list[str],
    head_angle_log: str | None,
    position_id: str,
    day: str,
    out_summary: str,
    require_exif: bool = True,
) -> None:
    """``photos`` are the files, ``names`` their names relative to raw_dir (recorded instead of paths).

    Without a head-angle log (a fixed camera, e.g. a lidar-camera pair) every head angle is 0.
    """
    log = logging.getLogger("scanflow.import_photos")
    if head_angle_log is None:
        mine = {Path(n).name: 0.0 for n in names}
    else:
        angles = head_angles.read(head_angle_log)
        mine = {photo_name: angle for photo_name, angle, _ in angles.get(position_id, [])}
    entries = []
    for path, name in zip(photos, names):
        image = photo.read(path, require_exif=require_exif)
        key = Path(name).name
        if key not in mine:
            raise DriverError(head_angle_log, None, f"no head angle for photo {key!r} of {position_id}")
        entries.append(
            {
                "file": name,
                "sha256": sha256(path),
                "width": image["width"],
                "height": image["height"],
                "time": image["time_iso"],
                "focal_mm": image["focal_mm"],
                "make": image["make"],
                "model": image["model"],
                "head_angle_rad": float(mine[key]),
            }
        )
    extra = sorted(set(mine) - {Path(n).name for n in names})
    if extra:
        raise DriverError(head_angle_log, None, f"head angles for photos of {position_id} that the config does not list: {extra}")
    log.info("%s: %d photos, %dx%d", position_id, len(entries), entries[0]["width"], entries[0]["height"])
    write_json(out_summary, {"id": position_id, "day": day, "photos": entries, "count": len(entries)})


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/import_photos.py", description=__doc__.splitlines()[0])
    p.add_argument("photos", nargs="+", help="JPEG files of one position")
    p.add_argument("--head-angle-log", help="the day's head-angle log (logs/<day>/head_angles.csv); none: angles 0")
    p.add_argument("--no-exif", dest="require_exif", action="store_false", help="images without EXIF (driver image)")
    p.add_argument("--id", dest="position_id", required=True, help="scan or capture id")
    p.add_argument("--day", required=True)
    p.add_argument("--out-summary", required=True)
    return p


def _from_cli(kwargs: dict) -> dict:
    return dict(kwargs, names=[Path(p).name for p in kwargs["photos"]])


def _from_snakemake(smk) -> dict:
    return dict(
        photos=list(smk.input.photos),
        names=list(smk.params.names),
        head_angle_log=smk.input.get("head_angles"),
        require_exif=smk.params.require_exif,
        position_id=smk.params.position_id,
        day=smk.params.day,
        out_summary=smk.output.summary,
    )


if __name__ == "__main__":
    main("import_photos", import_photos, build_parser, _from_cli, _from_snakemake, ("out_summary",), globals().get("snakemake"))
