"""Photo driver: JPEG (or PNG, TIFF) photos of the camera on the scanner head, with their EXIF.

``read`` decodes the pixels (RGB uint8) and the metadata the camera chain needs; ``read_exif`` only
the metadata (Pillow parses the header lazily, no pixel is decoded). The acquisition time comes from
EXIF DateTimeOriginal (with SubSecTimeOriginal / OffsetTimeOriginal when present) and is returned
as ISO 8601, ``YYYY-MM-DDTHH:MM:SS``; the focal length from EXIF FocalLength, in millimetres.

A damaged photo ends in a DriverError naming the file and what is wrong: not an image, a truncated
file (never silently padded: Pillow's LOAD_TRUNCATED_IMAGES stays False), a missing or malformed EXIF
field (named), an absurd size.
"""

from __future__ import annotations

import io
import math
import warnings
from datetime import datetime
from pathlib import Path

import numpy as np
from PIL import ExifTags, Image, ImageFile, UnidentifiedImageError

from scanflow.errors import DriverError

MAX_SIDE_PX = 20000
EXIF_TIME_FORMAT = "%Y:%m:%d %H:%M:%S"
JPEG_EOI = b"\xff\xd9"


def read_exif(path: str | Path, *, require_exif: bool = True) -> dict:
    """Metadata of a photo without decoding its pixels: width, height, format, time_iso, focal_mm, make, model.

    With ``require_exif=False`` a photo without EXIF (or without one of the fields) gives None there.
    """
    path = Path(path)
    try:
        with _open(path, path) as im:
            return _metadata(path, im, require_exif)
    except FileNotFoundError:
        raise DriverError(path, None, "photo not found") from None


def read(path: str | Path, *, require_exif: bool = True) -> dict:
    """The photo's pixels as ``image`` ((H, W, 3) uint8 RGB) plus everything :func:`read_exif` gives."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DriverError(path, None, "photo not found") from None
    with _open(path, io.BytesIO(data)) as im:
        meta = _metadata(path, im, require_exif)
        if im.format == "JPEG" and not data.rstrip(b"\x00").endswith(JPEG_EOI):
            # libjpeg decodes a file cut just before its end marker without complaint; the file is still damaged.
            raise DriverError(
                path, f"byte {len(data)}", "truncated JPEG: the file does not end with the end-of-image marker"
            )
        pixels = _load(path, im)
    return {"image": pixels, **meta}


def _open(path: Path, source):
    """Image.open with its failures as DriverError (the header only: Pillow decodes lazily)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)  # refuse, don't just warn
            return Image.open(source)
    except FileNotFoundError:
        raise
    except UnidentifiedImageError:
        size = _declared_size(path)
        if size is not None:  # Pillow refuses a 0-px JPEG/PNG as "unidentified": say what is wrong
            raise DriverError(
                path, "size", f"{size[0]} x {size[1]} px: expected 1 to {MAX_SIDE_PX} px per side"
            ) from None
        raise DriverError(path, None, "not an image (no format Pillow knows: JPEG, PNG, TIFF, ...)") from None
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise DriverError(path, "size", f"absurd image size: {e}") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise DriverError(path, None, f"unreadable image header: {e}") from None


def _declared_size(path: Path) -> tuple[int, int] | None:
    """(width, height) a JPEG's SOF or a PNG's IHDR declares, read by hand; None if not found."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 18)  # SOF follows the APP segments (EXIF at most 64 KB each)
    except OSError:
        return None
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if not head.startswith(b"\xff\xd8"):
        return None
    pos = 2
    while pos + 9 <= len(head) and head[pos] == 0xFF:
        marker, length = head[pos + 1], int.from_bytes(head[pos + 2 : pos + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            return int.from_bytes(head[pos + 7 : pos + 9], "big"), int.from_bytes(head[pos + 5 : pos + 7], "big")
        pos += 2 + length
    return None


def _metadata(path: Path, im: Image.Image, require_exif: bool) -> dict:
    width, height = im.size
    if not (0 < width <= MAX_SIDE_PX and 0 < height <= MAX_SIDE_PX):
        raise DriverError(path, "size", f"{width} x {height} px: expected 1 to {MAX_SIDE_PX} px per side")
    try:
        exif = im.getexif()
        sub = exif.get_ifd(ExifTags.IFD.Exif)
    except Exception as e:  # Pillow raises many kinds on a corrupt EXIF block
        raise DriverError(path, "EXIF", f"unreadable EXIF block: {e}") from None
    return {
        "width": int(width),
        "height": int(height),
        "format": im.format,
        "time_iso": _time(path, sub, require_exif),
        "focal_mm": _focal(path, sub, require_exif),
        "make": _text(exif.get(ExifTags.Base.Make)),
        "model": _text(exif.get(ExifTags.Base.Model)),
    }


def _missing(path: Path, field: str, why: str, require_exif: bool):
    if require_exif:
        raise DriverError(
            path, f"EXIF {field}", f"missing ({why}); read with require_exif=False to take the pixels alone"
        )
    return None


def _time(path: Path, sub, require_exif: bool) -> str | None:
    raw = _text(sub.get(ExifTags.Base.DateTimeOriginal))
    if raw is None:
        return _missing(path, "DateTimeOriginal", "the photo's acquisition time", require_exif)
    try:
        when = datetime.strptime(raw, EXIF_TIME_FORMAT)
    except ValueError:
        raise DriverError(
            path, "EXIF DateTimeOriginal", f"expected 'YYYY:MM:DD HH:MM:SS', found {raw[:40]!r}"
        ) from None
    text = when.isoformat()
    subsec = _text(sub.get(ExifTags.Base.SubsecTimeOriginal))
    if subsec and subsec.isdigit():
        text += "." + subsec
    offset = _text(sub.get(ExifTags.Base.OffsetTimeOriginal))
    if offset:
        try:
            datetime.fromisoformat("2000-01-01T00:00:00" + offset)
        except ValueError:
            raise DriverError(path, "EXIF OffsetTimeOriginal", f"expected '+HH:MM', found {offset[:20]!r}") from None
        text += offset
    return text


def _focal(path: Path, sub, require_exif: bool) -> float | None:
    raw = sub.get(ExifTags.Base.FocalLength)
    if raw is None:
        return _missing(path, "FocalLength", "the lens focal length", require_exif)
    try:
        focal = float(raw)
    except (TypeError, ValueError, ZeroDivisionError):
        raise DriverError(path, "EXIF FocalLength", f"not a number: {raw!r}") from None
    if not (math.isfinite(focal) and 0 < focal < 10000):
        raise DriverError(path, "EXIF FocalLength", f"{focal} mm is not a focal length")
    return focal


def _text(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode("latin-1")
    value = str(value).strip("\x00 ").strip()
    return value or None


def _load(path: Path, im: Image.Image) -> np.ndarray:
    """Decode the pixels; a truncated or corrupt stream is an error, never padded with grey."""
    previous = ImageFile.LOAD_TRUNCATED_IMAGES
    ImageFile.LOAD_TRUNCATED_IMAGES = False  # whatever another module set: we must see truncation
    try:
        im.load()
    except (OSError, SyntaxError, ValueError) as e:
        raise DriverError(path, None, f"truncated or corrupt image data: {e}") from None
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = previous
    rgb = im if im.mode == "RGB" else im.convert("RGB")
    return np.asarray(rgb, dtype=np.uint8).copy()
