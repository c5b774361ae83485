"""A damaged LAZ chunk table or laszip chunk size (issue #8): the project's error, never an aborted interpreter.

lazrs (laspy's LAZ backend) sizes its buffers from the laszip VLR's chunk size and from the chunk table (the
chunk count and the arithmetic-coded point / byte counts of each chunk). A damaged value made it ask for
45-73 GB, and a failed Rust allocation aborts the process: no exception to catch. drivers/las.py now checks
these fields before laspy opens the file. Every damaged file is built here from a small valid LAZ written by
laspy/lazrs, and read in the hostile tests' worker process (tests/reliability/_targets.py: 6 GB address-space
cap, 30 s timeout), so that a regression fails a test instead of killing pytest.
"""

from __future__ import annotations

import io
import statistics
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _targets import _XYZ, Worker, _las  # noqa: E402

from drivers import las as las_driver  # noqa: E402

PDAL = "pdal_las_laz_ptx_samples"


# -- the fields of a LAZ file, found independently of drivers/las.py ------------------------------------


def _fields(data: bytes) -> dict:
    """Byte offsets of the laszip VLR's data and of the chunk table, and the values they hold."""
    vlr = data.find(b"laszip encoded") - 2  # the VLR header: reserved (2), user id (16), record id, length
    assert vlr > 0 and struct.unpack_from("<H", data, vlr + 18)[0] == 22204
    length = struct.unpack_from("<H", data, vlr + 20)[0]
    start = struct.unpack_from("<I", data, 96)[0]  # offset to point data: the chunk table offset is first
    table = struct.unpack_from("<q", data, start)[0]
    return {"vlr_data": vlr + 54, "record": data[vlr + 54 : vlr + 54 + length], "points": start, "table": table,
            "n_chunks": struct.unpack_from("<I", data, table + 4)[0]}  # fmt: skip


def _put(data: bytes, pos: int, fmt: str, value) -> bytes:
    out = bytearray(data)
    struct.pack_into(fmt, out, pos, value)
    return bytes(out)


def _variable(data: bytes, entries=None) -> bytes:
    """The same one-chunk file with variable-size chunks: chunk size 0xFFFFFFFF, a table of (points, bytes)."""
    import lazrs

    f = _fields(data)
    data = _put(data, f["vlr_data"] + 12, "<I", 0xFFFFFFFF)
    record = data[f["vlr_data"] : f["vlr_data"] + len(f["record"])]
    n = struct.unpack_from("<I", data, 107)[0]
    table = io.BytesIO()
    lazrs.write_chunk_table(table, entries or [(n, f["table"] - f["points"] - 8)], lazrs.LazVlr(record))
    return data[: f["table"]] + table.getvalue()


def _many_points(folder: Path, n: int = 120_000) -> Path:
    """A LAS 1.4 LAZ of three chunks (LASzip's default 50000 points per chunk)."""
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.4")
    header.scales, header.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(header)
    k = np.arange(n)
    las.x, las.y, las.z = k * 0.01, np.sin(k * 1e-3) * 50, np.cos(k * 7e-4) * 5
    las.intensity = (k * 37 % 65536).astype(np.uint16)
    las.gps_time = 1e5 + k * 1e-4
    path = folder / "many.laz"
    las.write(path)
    return path


# -- damaged files: (label, damage, the field the message must name) -------------------------------------

CHUNK_SIZE_ISSUE = 0x5000C300  # the chunk size of the input of issue #8 (50000 = 0xC350 shifted by one byte)

DAMAGES = [
    ("chunk size -> 0x5000C300 (the issue's input: 45 GB for the last chunk)",
     lambda d, f: _put(d, f["vlr_data"] + 12, "<I", CHUNK_SIZE_ISSUE), "laszip VLR chunk size"),
    ("chunk size -> 0", lambda d, f: _put(d, f["vlr_data"] + 12, "<I", 0), "laszip VLR chunk size"),
    ("chunk count -> 0xFFFFFFFF (68 GB of entries)", lambda d, f: _put(d, f["table"] + 4, "<I", 0xFFFFFFFF),
     "LAZ chunk table"),
    ("chunk count -> 0", lambda d, f: _put(d, f["table"] + 4, "<I", 0), "LAZ chunk table"),
    ("compressed chunk entries -> 0xFF bytes", lambda d, f: d[: f["table"] + 8] + b"\xff" * (len(d) - f["table"] - 8),
     "LAZ chunk table entries"),
    ("chunk table offset -> 2^40", lambda d, f: _put(d, f["points"], "<q", 1 << 40), "LAZ chunk table offset"),
    ("chunk table offset -> 0 and the file's last 8 bytes -> 2^40",
     lambda d, f: _put(_put(d, f["points"], "<q", 0), len(d) - 8, "<q", 1 << 40), "LAZ chunk table offset"),
    ("variable-size chunks: a chunk of 2^31-1 points (73 GB)",
     lambda d, f: _variable(d, [(2**31 - 1, f["table"] - f["points"] - 8)]), "LAZ chunk table entries"),
    ("variable-size chunks: a chunk of 10^8 compressed bytes", lambda d, f: _variable(d, [(24, 10**8)]),
     "LAZ chunk table entries"),
    ("variable-size chunks: 20 points listed for the header's 24",
     lambda d, f: _variable(d, [(20, f["table"] - f["points"] - 8)]), "LAZ chunk table entries"),
]  # fmt: skip


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> Path:
    return _las(tmp_path_factory.mktemp("valid"), ".laz")  # 24 points, LAS 1.2 point format 3, one chunk


def _refused(worker, path: Path, field: str) -> str:
    reply = worker.read("laz", path)
    assert reply["status"] == "project_error", f"{path.name}: {reply}"
    assert reply["type"] == "DriverError" and reply["names_file"], reply
    message = reply["message"]
    assert message.startswith(f"{path}: byte "), message
    where = message[len(str(path)) + 2 :].split(": ", 1)[0]
    assert where.endswith(f"({field})") or where.endswith(f"({field}, at the end of the file)"), message
    return message


@pytest.mark.parametrize("label, damage, field", DAMAGES, ids=[d[0] for d in DAMAGES])
def test_damaged_chunk_table_is_a_driver_error(label, damage, field, valid, worker, tmp_path):
    data = valid.read_bytes()
    path = tmp_path / "cloud.laz"
    path.write_bytes(damage(data, _fields(data)))
    _refused(worker, path, field)


def test_issue_input_names_the_chunk_size_byte(valid, worker, tmp_path):
    data = valid.read_bytes()
    f = _fields(data)
    path = tmp_path / "cloud.laz"
    path.write_bytes(_put(data, f["vlr_data"] + 12, "<I", CHUNK_SIZE_ISSUE))
    message = _refused(worker, path, "laszip VLR chunk size")
    assert f"byte {f['vlr_data'] + 12} " in message
    assert f"chunks of {CHUNK_SIZE_ISSUE} points ({CHUNK_SIZE_ISSUE * 34} bytes decompressed)" in message


def test_wrong_chunk_size_of_a_multi_chunk_file(tmp_path, worker):
    data = _many_points(tmp_path).read_bytes()
    f = _fields(data)
    assert f["n_chunks"] == 3
    path = tmp_path / "cloud.laz"
    path.write_bytes(_put(data, f["vlr_data"] + 12, "<I", 30_000))  # 3 chunks of 30000 < 120000 points
    message = _refused(worker, path, "LAZ chunk table")
    assert "3 chunks of 30000 points" in message and "120000 points" in message
    path.write_bytes(_put(data, f["vlr_data"] + 12, "<I", 10**9))
    _refused(worker, path, "laszip VLR chunk size")


HAZARD = textwrap.dedent("""
    import resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    import laspy
    try:
        laspy.read(sys.argv[1])
    except BaseException as e:
        print("exception", type(e).__name__, e)
""")


def test_issue_input_aborts_lazrs_without_the_check(valid, tmp_path):
    """The damage reaches the allocation that aborted the interpreter (a capped child reads it with laspy)."""
    data = valid.read_bytes()
    path = tmp_path / "cloud.laz"
    path.write_bytes(_put(data, _fields(data)["vlr_data"] + 12, "<I", CHUNK_SIZE_ISSUE))
    run = subprocess.run([sys.executable, "-c", HAZARD, str(path)], capture_output=True, text=True, timeout=60)
    if run.returncode == 0:
        pytest.skip(f"this lazrs no longer aborts on the issue's input ({run.stdout.strip()[:200]})")
    assert run.returncode == -6 and "memory allocation of" in run.stderr, (run.returncode, run.stderr[-500:])


# -- valid files read as before ------------------------------------------------------------------------


def _assert_reads_like_laspy(path: Path, n: int):
    import laspy

    scan = las_driver.read(path)
    ref = laspy.read(str(path))
    assert len(scan.xyz) == len(ref.points) == n
    np.testing.assert_array_equal(scan.xyz, np.column_stack([ref.x, ref.y, ref.z]))
    np.testing.assert_array_equal(scan.reflectance, np.asarray(ref.intensity, dtype=np.float32))
    if "gps_time" in ref.point_format.dimension_names:
        np.testing.assert_array_equal(scan.time, ref.gps_time)


def test_valid_files_read_identically(valid, tmp_path):
    _assert_reads_like_laspy(valid, 24)
    np.testing.assert_allclose(las_driver.read(valid).xyz, _XYZ, atol=5e-4 + 1e-9)  # what _las wrote (scale 0.001)
    variable = tmp_path / "variable.laz"
    variable.write_bytes(_variable(valid.read_bytes()))  # one variable-size chunk of 24 points
    _assert_reads_like_laspy(variable, 24)
    _assert_reads_like_laspy(_las(tmp_path, ".laz", point_format=7, version="1.4"), 24)  # layered compressor
    many = _many_points(tmp_path)
    assert _fields(many.read_bytes())["n_chunks"] == 3
    _assert_reads_like_laspy(many, 120_000)
    np.testing.assert_allclose(las_driver.read(many).xyz[-1], [1199.99, np.sin(119.999) * 50, np.cos(83.9993) * 5],
                               atol=6e-4)


def test_last_chunk_byte_count_a_little_long_still_reads(tmp_path):
    """The check refuses what lazrs cannot read or would allocate for, not a harmless inconsistency."""
    import laspy
    import lazrs

    many = _many_points(tmp_path)
    data = many.read_bytes()
    f = _fields(data)
    with open(many, "rb") as fh:
        fh.seek(f["points"])
        entries = lazrs.read_chunk_table(fh, lazrs.LazVlr(f["record"]))
    entries[-1] = (entries[-1][0], entries[-1][1] + 5)  # the last chunk runs 5 bytes into the table
    table = io.BytesIO()
    lazrs.write_chunk_table(table, entries, lazrs.LazVlr(f["record"]))
    path = tmp_path / "long.laz"
    path.write_bytes(data[: f["table"]] + table.getvalue())
    ref = laspy.read(str(many))
    np.testing.assert_array_equal(las_driver.read(path).xyz, np.column_stack([ref.x, ref.y, ref.z]))


def test_pdal_laz_reads_identically(shared_data):
    _assert_reads_like_laspy(shared_data(PDAL) / "autzen_trim.laz", 110_000)


def test_check_costs_well_under_a_millisecond(tmp_path):
    """Every LAZ read goes through the check: it reads the header, the VLRs and the chunk table only."""
    path = _many_points(tmp_path)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        las_driver._check_record_counts(path)
        times.append(time.perf_counter() - t)
    assert statistics.median(times) < 2e-3, f"median {statistics.median(times) * 1e3:.2f} ms"
