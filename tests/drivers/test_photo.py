"""Photo driver on a real photo without EXIF and on written JPEGs; damaged photos; the head-angle log."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from PIL import ExifTags, Image, ImageFile

from drivers import head_angles, photo
from simulator import camera as C
from scanflow.errors import DriverError

PJLAB = "pjlab_lidar_camera_pair"


@pytest.fixture
def image():
    rng = np.random.default_rng(4)
    base = np.linspace(0, 255, 160)[None, :, None] * np.ones((120, 1, 3))
    return np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)


@pytest.fixture
def jpeg(tmp_path, image):
    path = tmp_path / "scan000_00.jpg"
    C.write_jpeg(path, image, time_iso="2025-06-14T09:41:07", focal_mm=18.0)
    return path


def _jpeg_with_exif(path, image, **fields):
    """A JPEG whose Exif IFD holds exactly ``fields`` (name -> value), to leave one out."""
    exif = Image.Exif()
    exif[ExifTags.Base.Make] = "Canon"
    sub = exif.get_ifd(ExifTags.IFD.Exif)
    for name, value in fields.items():
        sub[getattr(ExifTags.Base, name)] = value
    Image.fromarray(image).save(path, format="JPEG", exif=exif)
    return path


# -- the real photo ------------------------------------------------------------------------------


def test_real_photo_without_exif(shared_data):
    path = shared_data(PJLAB) / "0.png"
    with pytest.raises(DriverError, match="EXIF DateTimeOriginal: missing") as e:
        photo.read(path)
    assert str(path) in str(e.value) and "require_exif=False" in str(e.value)
    with pytest.raises(DriverError, match="DateTimeOriginal"):
        photo.read_exif(path)
    got = photo.read(path, require_exif=False)
    assert (got["width"], got["height"], got["format"]) == (1920, 1200, "PNG")
    assert got["image"].shape == (1200, 1920, 3) and got["image"].dtype == np.uint8
    assert got["time_iso"] is got["focal_mm"] is got["make"] is None
    with Image.open(path) as im:
        np.testing.assert_array_equal(got["image"], np.asarray(im.convert("RGB")))
    assert 20 < got["image"].mean() < 235  # a real scene, not a blank


# -- EXIF round trip -----------------------------------------------------------------------------


def test_exif_round_trip(jpeg, image):
    got = photo.read(jpeg)
    assert got["time_iso"] == "2025-06-14T09:41:07"
    assert got["focal_mm"] == 18.0
    assert (got["make"], got["model"]) == ("Canon", "Canon EOS 1000D")
    assert (got["width"], got["height"]) == (160, 120) and got["image"].shape == image.shape
    assert np.abs(got["image"].astype(float) - image).mean() < 4
    meta = photo.read_exif(jpeg)
    assert {k: v for k, v in got.items() if k != "image"} == meta


def test_exif_subseconds_offset_and_zoom(tmp_path, image):
    path = tmp_path / "b.jpg"
    C.write_jpeg(path, image, time_iso="2025-06-14T09:41:07.250+02:00", focal_mm=35.5, model="Canon EOS 1000D (sim)")
    got = photo.read_exif(path)
    assert got["time_iso"] == "2025-06-14T09:41:07.25+02:00" and got["focal_mm"] == 35.5
    assert got["model"] == "Canon EOS 1000D (sim)"


def test_write_jpeg_is_deterministic_and_atomic(tmp_path, image):
    a, b = tmp_path / "a.jpg", tmp_path / "b.jpg"
    for p in (a, b):
        C.write_jpeg(p, image, time_iso="2025-06-14T09:41:07", focal_mm=18.0)
    assert a.read_bytes() == b.read_bytes()
    C.write_jpeg(b, image, time_iso="2025-06-14T09:41:08", focal_mm=18.0)
    assert a.read_bytes() != b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.jpg", "b.jpg"]  # no temporary left
    with pytest.raises(ValueError):
        C.write_jpeg(tmp_path / "c.jpg", image.astype(float), time_iso="2025-06-14T09:41:07", focal_mm=18.0)
    assert not (tmp_path / "c.jpg").exists()


def test_read_exif_does_not_decode(jpeg):
    # metadata only: a photo cut in the middle of its pixels still gives its EXIF, read() refuses it
    cut = jpeg.with_name("cut.jpg")
    cut.write_bytes(jpeg.read_bytes()[: jpeg.stat().st_size // 2])
    assert photo.read_exif(cut)["time_iso"] == "2025-06-14T09:41:07"
    with pytest.raises(DriverError, match="truncated"):
        photo.read(cut)


# -- damaged photos ------------------------------------------------------------------------------


def test_not_an_image(tmp_path):
    path = tmp_path / "notes.jpg"
    path.write_text("scan000 photo 1: door open\n")
    with pytest.raises(DriverError, match="not an image") as e:
        photo.read(path)
    assert str(path) in str(e.value)
    with pytest.raises(DriverError, match="not an image"):
        photo.read_exif(path)
    with pytest.raises(DriverError, match="not found"):
        photo.read(tmp_path / "missing.jpg")
    with pytest.raises(DriverError, match="not found"):
        photo.read_exif(tmp_path / "missing.jpg")


@pytest.mark.parametrize("keep", [0.5, 0.9, -50, -2, -1])
def test_truncated_jpeg(jpeg, keep):
    data = jpeg.read_bytes()
    n = int(len(data) * keep) if keep > 0 else len(data) + keep
    path = jpeg.with_name("truncated.jpg")
    path.write_bytes(data[:n])
    with pytest.raises(DriverError, match="truncated") as e:
        photo.read(path)
    assert str(path) in str(e.value)
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False


def test_truncated_header(jpeg):
    path = jpeg.with_name("header.jpg")
    path.write_bytes(jpeg.read_bytes()[:300])  # inside the EXIF segment
    with pytest.raises(DriverError, match="header"):
        photo.read(path)


def test_truncation_seen_even_if_someone_allows_it(jpeg, monkeypatch):
    # Another module may flip Pillow's global switch; the driver must still refuse a padded photo.
    monkeypatch.setattr(ImageFile, "LOAD_TRUNCATED_IMAGES", True)
    path = jpeg.with_name("t.jpg")
    data = jpeg.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DriverError, match="truncated"):
        photo.read(path)
    assert ImageFile.LOAD_TRUNCATED_IMAGES is True  # restored as found


@pytest.mark.parametrize(
    "fields, missing",
    [
        ({"FocalLength": 18.0}, "DateTimeOriginal"),
        ({"DateTimeOriginal": "2025:06:14 09:41:07"}, "FocalLength"),
    ],
)
def test_missing_exif_field(tmp_path, image, fields, missing):
    path = _jpeg_with_exif(tmp_path / "p.jpg", image, **fields)
    with pytest.raises(DriverError, match=f"EXIF {missing}: missing"):
        photo.read(path)
    got = photo.read(path, require_exif=False)
    assert got["image"].shape == image.shape
    assert (got["time_iso"] if missing == "DateTimeOriginal" else got["focal_mm"]) is None


@pytest.mark.parametrize(
    "fields, message",
    [
        (
            {"DateTimeOriginal": "14.06.2025 09:41", "FocalLength": 18.0},
            "DateTimeOriginal: expected 'YYYY:MM:DD HH:MM:SS'",
        ),
        ({"DateTimeOriginal": "2025:13:40 09:41:07", "FocalLength": 18.0}, "DateTimeOriginal: expected"),
        ({"DateTimeOriginal": "2025:06:14 09:41:07", "FocalLength": 0.0}, "FocalLength: 0.0 mm is not a focal length"),
    ],
)
def test_malformed_exif_field(tmp_path, image, fields, message):
    path = _jpeg_with_exif(tmp_path / "p.jpg", image, **fields)
    with pytest.raises(DriverError, match=message):
        photo.read(path)


@pytest.mark.parametrize("field_offset, size", [(5, (160, 0)), (7, (0, 120)), (5, (160, 30000))])
def test_absurd_jpeg_size(jpeg, field_offset, size):
    data = bytearray(jpeg.read_bytes())
    sof = data.index(b"\xff\xc0")  # baseline start of frame: length, precision, height, width
    value = size[1] if field_offset == 5 else size[0]
    data[sof + field_offset : sof + field_offset + 2] = struct.pack(">H", value)
    path = jpeg.with_name("size.jpg")
    path.write_bytes(bytes(data))
    text = f"{size[0]} x {size[1]} px"
    with pytest.raises(DriverError, match=f"size: {text}"):
        photo.read(path)
    with pytest.raises(DriverError, match=f"size: {text}"):
        photo.read_exif(path)


def test_absurd_png_size(tmp_path):
    path = tmp_path / "strip.png"
    Image.new("RGB", (20001, 1)).save(path)
    with pytest.raises(DriverError, match="20001 x 1 px"):
        photo.read(path, require_exif=False)


def test_grey_photo_becomes_rgb(tmp_path):
    path = tmp_path / "grey.png"
    Image.fromarray(np.full((10, 12), 77, np.uint8)).save(path)
    got = photo.read(path, require_exif=False)
    assert got["image"].shape == (10, 12, 3) and (got["image"] == 77).all()


# -- head-angle log ------------------------------------------------------------------------------


def test_head_angle_log_round_trip(tmp_path):
    path = tmp_path / "head_angles.csv"
    angles = np.degrees(C.head_angles(4, offset_deg=15))
    rows = [("scan000", f"scan000_{i:02d}.jpg", a, 100.0 + 5 * i) for i, a in enumerate(angles)]
    rows += [("scan001", "scan001_00.jpg", 400.0, 900.5)]
    C.write_head_angle_log(path, rows)
    lines = path.read_text().splitlines()
    assert lines[:2] == ["# scanflow-head-angles v1", "scan_id,photo,head_angle_deg,t_s"]
    got = head_angles.read(path)
    assert list(got) == ["scan000", "scan001"]
    assert [p for p, _, _ in got["scan000"]] == [f"scan000_{i:02d}.jpg" for i in range(4)]
    np.testing.assert_allclose([a for _, a, _ in got["scan000"]], np.radians(angles), atol=1e-8)
    assert got["scan001"] == [("scan001_00.jpg", pytest.approx(math.radians(400.0)), 900.5)]
    # the same log from a dict of columns
    other = tmp_path / "other.csv"
    C.write_head_angle_log(other, {name: [r[i] for r in rows] for i, name in enumerate(head_angles.COLUMNS)})
    assert other.read_bytes() == path.read_bytes()


def _log(tmp_path, body: str):
    path = tmp_path / "head_angles.csv"
    path.write_text("# scanflow-head-angles v1\nscan_id,photo,head_angle_deg,t_s\n" + body)
    return path


@pytest.mark.parametrize(
    "body, where, what",
    [
        ("s0,a.jpg,0,1\ns0,b.jpg,721,2\n", "line 4", "head_angle_deg': 721.0 outside"),
        ("s0,a.jpg,-361,1\n", "line 3", "outside [-360, 720]"),
        ("s0,a.jpg,0,1\n\ns1,b.jpg,90,2\ns1,a.jpg,180,3\n", "line 6", "'a.jpg' already listed on line 3"),
        ("s0,a.jpg,nan,1\n", "line 3", "not a finite number"),
        ("s0,a.jpg,ten,1\n", "line 3", "expected float"),
        ("s0,a.jpg,0\n", "line 3", "expected 4 fields"),
        ("s0,,0,1\n", "line 3", "empty scan_id or photo"),
    ],
)
def test_head_angle_log_errors(tmp_path, body, where, what):
    path = _log(tmp_path, body)
    with pytest.raises(DriverError, match=f"{where}: .*{what}".replace("[", r"\[").replace("(", r"\(")) as e:
        head_angles.read(path)
    assert str(e.value).startswith(str(path))


def test_head_angle_log_wrong_tag(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("# scanflow-wheels v1\nscan_id,photo,head_angle_deg,t_s\n")
    with pytest.raises(DriverError, match="line 1: expected the format tag"):
        head_angles.read(path)
    with pytest.raises(DriverError, match="line 3: the log holds no rows"):  # csv_log refuses an empty log
        head_angles.read(_log(tmp_path, ""))
