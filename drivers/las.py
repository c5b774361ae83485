"""LAS / LAZ reader (laspy + lazrs), versions 1.0-1.4, all point formats.

Coordinates are the scaled float64 values in the file's own CRS and units (no axis swap, no unit change:
``meta['crs_linear_unit']`` says whether they are metres or, for many US surveys, feet).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanflow.errors import DriverError
from scanflow.scan import Scan

MAX_LISTED_SOURCE_IDS = 64
MAX_LAZ_RATIO = 1000  # decompressed / compressed size: real LAZ files stay below ~20
# A decompressed LAZ chunk may exceed the points themselves (a one-chunk file) up to this: LASzip's default
# chunk of 50000 points is 3.4 MB for the largest standard record (67 bytes), 256 MB allows ~5000-byte records.
MAX_LAZ_CHUNK_BYTES = 256 << 20


def _crs(header) -> dict:
    """``crs_wkt`` (and its linear unit) from the WKT or GeoTIFF VLRs; pyproj is optional."""
    try:
        crs = header.parse_crs()
    except ImportError:  # no pyproj: a WKT VLR can still be passed on verbatim
        wkt = [v.string for v in list(header.vlrs) + list(header.evlrs or []) if getattr(v, "string", "")]
        return {"crs_wkt": wkt[0]} if wkt else {}
    except Exception:  # unparsable GeoKeys: report no CRS rather than refuse the points
        return {}
    if crs is None:
        return {}
    out = {"crs_wkt": crs.to_wkt()}
    if crs.axis_info:
        out["crs_linear_unit"] = crs.axis_info[0].unit_name
    return out


# lazrs turns a Rust panic (e.g. "remainder with a divisor of zero" on a damaged LAZ) into pyo3's
# PanicException, which derives from BaseException: ``except Exception`` lets it through.
_LIBRARY_ERRORS = (Exception, BaseException)


def _reraise_interrupt(exc: BaseException) -> None:
    if isinstance(exc, (KeyboardInterrupt, SystemExit, GeneratorExit)):
        raise exc


def _laszip_vlr(f, head: bytes, size: int) -> tuple[int, bytes] | None:
    """(file offset of its data, data) of the first laszip VLR (user "laszip encoded", record 22204)."""
    pos = int.from_bytes(head[94:96], "little")
    end = min(int.from_bytes(head[96:100], "little"), size)  # VLRs lie between the header and the points
    for _ in range(int.from_bytes(head[100:104], "little")):
        if pos + 54 > end:
            return None
        f.seek(pos)
        vlr = f.read(54)
        length = int.from_bytes(vlr[20:22], "little")
        if vlr[2:18].rstrip(b"\0") == b"laszip encoded" and int.from_bytes(vlr[18:20], "little") == 22204:
            return pos + 54, f.read(length)
        pos += 54 + length
    return None


def _chunks(k: int) -> str:
    return "1 chunk" if k == 1 else f"{k} chunks"


def _check_laz_chunk_table(path: Path, head: bytes, size: int) -> None:
    """The chunk table and the laszip VLR's chunk size, checked before lazrs sizes its buffers from them.

    lazrs allocates ``chunk points x point size`` bytes for the last chunk it decodes and reads the compressed
    bytes of the chunks into one buffer: a damaged chunk size, chunk count or (compressed) chunk table entry
    made it ask for tens of GB, and a failed Rust allocation aborts the interpreter (no exception).
    """
    import lazrs

    with open(path, "rb") as f:
        found = _laszip_vlr(f, head, size)
        if found is None or len(found[1]) < 34:
            return  # laspy / lazrs name a missing or short laszip VLR themselves
        vlr_at, record = found
        if int.from_bytes(record[0:2], "little") not in (2, 3):
            return  # not a chunked compressor: lazrs refuses it without reading a chunk table
        chunk_size = int.from_bytes(record[12:16], "little")
        variable = chunk_size == 0xFFFFFFFF
        n_items = int.from_bytes(record[32:34], "little")
        point_size = sum(int.from_bytes(record[36 + 6 * k : 38 + 6 * k], "little") for k in range(n_items))
        n = int.from_bytes(head[107:111], "little")
        if head[24:26] >= bytes([1, 4]) and len(head) >= 255:
            n = int.from_bytes(head[247:255], "little")
        # What lazrs may decompress into one chunk buffer: never more than the points themselves (a file of
        # several chunks has chunks smaller than its point count), or a floor for the one-chunk files of
        # LASzip's default 50000-point chunks.
        budget = max(min(n, MAX_LAZ_RATIO * size // max(point_size, 1)) * point_size, MAX_LAZ_CHUNK_BYTES)
        where = f"byte {vlr_at + 12} (laszip VLR chunk size)"
        if chunk_size == 0:
            raise DriverError(path, where, "chunk size 0 points (corrupt laszip VLR)")
        if not variable and chunk_size * point_size > budget:
            raise DriverError(path, where, f"chunks of {chunk_size} points ({chunk_size * point_size} bytes "
                              f"decompressed) for {n} points in a {size}-byte file (corrupt laszip VLR)")

        data_start = int.from_bytes(head[96:100], "little")
        if data_start + 8 > size:
            return  # laspy / lazrs report the missing point data
        f.seek(data_start)
        table_at = int.from_bytes(f.read(8), "little", signed=True)
        where = f"byte {data_start} (LAZ chunk table offset)"
        if table_at <= data_start:  # as lazrs: the writer could not seek back, the offset ends the file
            f.seek(size - 8)
            table_at = int.from_bytes(f.read(8), "little", signed=True)
            where = f"byte {size - 8} (LAZ chunk table offset, at the end of the file)"
            if table_at <= data_start:
                return  # no chunk table: lazrs says so
        if table_at < data_start + 8 or table_at + 8 > size:
            raise DriverError(path, where, f"the chunk table offset {table_at} is outside the point data "
                              f"(bytes {data_start + 8}..{size - 8} of the {size}-byte file)")
        f.seek(table_at + 4)
        n_chunks = int.from_bytes(f.read(4), "little")
        region = table_at - data_start - 8  # the compressed chunks lie between the offset and the table
        where = f"byte {table_at + 4} (LAZ chunk table)"
        if n_chunks > region:  # lazrs allocates 16 bytes per chunk before reading them (29 GB for 0xFFFFFFFF)
            raise DriverError(path, where, f"{n_chunks} chunks cannot fit in the {region} bytes of compressed "
                              f"points of a {size}-byte file (corrupt chunk table)")
        if n_chunks == 0:
            if n:
                raise DriverError(path, where, f"no chunks listed for the {n} points the header declares "
                                  "(corrupt chunk table)")
            return
        if not variable and n_chunks * chunk_size < n:
            raise DriverError(path, where, f"{_chunks(n_chunks)} of {chunk_size} points (the laszip VLR's chunk "
                              f"size) cannot hold the {n} points the header declares (corrupt chunk table or VLR)")
        try:  # the entries are arithmetic-coded: only lazrs reads them (at most n_chunks entries, bounded above)
            f.seek(data_start)
            entries = lazrs.read_chunk_table(f, lazrs.LazVlr(record))
        except _LIBRARY_ERRORS as exc:
            _reraise_interrupt(exc)
            raise DriverError(path, f"byte {table_at + 8} (LAZ chunk table entries)",
                              f"cannot decode the entries of {_chunks(n_chunks)}: {exc}") from None
    where = f"byte {table_at + 8} (LAZ chunk table entries)"
    # lazrs reads the compressed chunks into one buffer. A last chunk that runs a few bytes into the table still
    # decodes to the right points, so the bound is the end of the file, not the table.
    total, have = sum(byte_count for _, byte_count in entries), size - data_start - 8
    if total > have:
        raise DriverError(path, where, f"{total} compressed bytes listed for {_chunks(n_chunks)}, but the file "
                          f"holds {have} after the chunk table offset (corrupt chunk table)")
    if variable:
        counts = [point_count for point_count, _ in entries]
        k = max(range(len(counts)), key=counts.__getitem__)
        if counts[k] * point_size > budget:
            raise DriverError(path, where, f"chunk {k} declares {counts[k]} points ({counts[k] * point_size} bytes "
                              f"decompressed) for {n} points in a {size}-byte file (corrupt chunk table)")
        if sum(counts) < n:
            raise DriverError(path, where, f"{sum(counts)} points listed for {_chunks(n_chunks)}, fewer than the {n} "
                              "the header declares (corrupt chunk table)")


def _check_record_counts(path: Path) -> None:
    """VLR / EVLR counts that cannot fit in the file: laspy would loop over billions of empty records."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(375)
    if not head.startswith(b"LASF") or len(head) < 104:
        return  # laspy names a wrong signature or a short header itself
    header_size = int.from_bytes(head[94:96], "little")
    n_vlrs = int.from_bytes(head[100:104], "little")
    if header_size + 54 * n_vlrs > size:
        raise DriverError(path, "header byte 100 (number of VLRs)", f"{n_vlrs} variable-length records of at least "
                          f"54 bytes each cannot fit in a {size}-byte file (corrupt header)")
    if len(head) > 104 and head[104] & 0x80:  # LAZ: lazrs sizes its buffers from the chunk table
        _check_laz_chunk_table(path, head, size)
    if head[24:26] >= bytes([1, 4]) and len(head) >= 247:
        start, n_evlrs = int.from_bytes(head[235:243], "little"), int.from_bytes(head[243:247], "little")
        if n_evlrs and start + 60 * n_evlrs > size:
            raise DriverError(path, "header byte 243 (number of EVLRs)", f"{n_evlrs} extended records from byte "
                              f"{start} cannot fit in a {size}-byte file (corrupt header)")


def read(path: str | Path) -> Scan:
    """Read every point of a LAS or LAZ file."""
    import laspy

    path = Path(path)
    _check_record_counts(path)
    try:
        reader = laspy.open(str(path))
    except _LIBRARY_ERRORS as exc:  # bad signature, short header, unknown version
        _reraise_interrupt(exc)
        raise DriverError(path, "header", f"not a readable LAS/LAZ file: {exc}") from None
    with reader:
        header = reader.header
        for name, values in (("scale", header.scales), ("offset", header.offsets)):
            values = np.asarray(values, dtype=float)
            if not np.isfinite(values).all() or (name == "scale" and (values == 0).any()):
                raise DriverError(path, f"header {name}s", f"x y z {name}s {values.tolist()}: expected finite "
                                  + ("non-zero numbers" if name == "scale" else "numbers"))
        n = int(header.point_count)
        fmt = header.point_format
        if header.are_points_compressed and n * fmt.size > MAX_LAZ_RATIO * max(path.stat().st_size, 1):
            # lazrs decompresses into a buffer of n * size bytes: a damaged count would take all the memory
            raise DriverError(path, "header point count", f"the header declares {n} points ({n * fmt.size} bytes "
                              f"decompressed), more than {MAX_LAZ_RATIO}x the {path.stat().st_size}-byte file "
                              "(corrupt header?)")
        if not header.are_points_compressed:
            # laspy's own message for a short file is only "buffer size must be a multiple of element size"
            need = header.offset_to_point_data + n * fmt.size
            have = path.stat().st_size
            if have < need:
                whole = max(0, (have - header.offset_to_point_data) // fmt.size)
                raise DriverError(path, f"byte {have}", f"truncated: the header declares {n} points of {fmt.size} "
                                  f"bytes ({need} bytes in all) but the file ends after {whole} whole points")
        try:
            las = reader.read()
        except _LIBRARY_ERRORS as exc:  # lazrs: "failed to fill whole buffer" on a cut LAZ; a Rust panic
            _reraise_interrupt(exc)
            raise DriverError(path, "point data", f"cannot decode the {n} points the header declares "
                              f"(truncated or corrupt?): {exc}") from None

    dims = set(fmt.dimension_names)
    meta = {
        "source_format": "las",
        "las_version": f"{header.version.major}.{header.version.minor}",
        "point_format": int(fmt.id),
        "reflectance_range": [0, 65535],  # LAS intensity is an unsigned 16-bit integer
        **_crs(header),
    }
    ids = np.unique(np.asarray(las.point_source_id))
    if len(ids) <= MAX_LISTED_SOURCE_IDS:
        meta["point_source_ids"] = [int(i) for i in ids]

    scan = Scan(xyz=np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]), meta=meta)
    scan.reflectance = np.asarray(las.intensity, dtype=np.float32)
    if {"red", "green", "blue"} <= dims:
        rgb = np.column_stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)])
        # LAS asks for 16-bit colour, but many writers store 8-bit values as they are
        eight_bit = n == 0 or int(rgb.max()) <= 255
        meta["rgb_source_bits"] = 8 if eight_bit else 16
        scan.rgb = (rgb if eight_bit else rgb >> 8).astype(np.uint8)
    if "gps_time" in dims:
        scan.time = np.asarray(las.gps_time, dtype=np.float64)
        # global encoding bit 0: seconds of the GPS week, or adjusted standard GPS time (GPS s - 1e9)
        meta["gps_time_type"] = "adjusted_standard" if int(header.global_encoding.value) & 1 else "week_seconds"
    return scan
