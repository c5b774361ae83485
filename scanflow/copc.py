"""COPC: the merged model as cloud-optimised LAZ (copc.io, COPC 1.0), which QGIS, Potree and PDAL open
and stream by region and level of detail.

A COPC file is a LAS 1.4 file of point format 6-8 whose points are stored one LAZ chunk per node of an
octree over a cube, with a COPC info VLR first after the header and a hierarchy EVLR that maps every node
(level, x, y, z) to its chunk. The header, the VLRs (extra bytes, WKT, scanflow's scan table) and the LAZ
chunks are written with laspy and lazrs, the libraries the plain LAZ is written with; copclib and PDAL
cannot carry our extra-byte descriptions and VLRs (copclib's extra-byte fields are opaque; PDAL has no
wheel). The octree is built here.

Level of detail: each node samples its points on a grid of ``GRID`` cells per axis; in each cell the
point of smallest hash priority (a hash of its integer coordinates and scan: no random state, the same
whatever order scans arrive in) stays at this level, the rest go down. A node whose subtree holds at most
``leaf_points`` points keeps them all. Every cell at every level lies inside one node of level
``bucket_level``, so points are spilled to one file per such node and each is built on its own: memory is
bounded by the largest bucket, not the model.
"""

import logging
import struct
from pathlib import Path

import numpy as np

from scanflow.errors import ScanflowError

log = logging.getLogger("scanflow.copc")

GRID = 128  # sample cells per node axis: the root's spacing is its edge / GRID (untwine's choice too)
LEAF_POINTS = 100_000  # a node with no more points below it keeps them all (COPC's advice: nodes of <= ~100k)
BUCKET_POINTS = 4_000_000  # aim for buckets of at most this many points (about 200 bytes each while built)
MAX_LEVEL = 13  # 128 << 13 cells per axis still fit a 64-bit cell index
HEADER_SIZE = 375  # LAS 1.4; the COPC info VLR must start right here
COPC_INFO_SIZE = 160


def priority(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, source: np.ndarray) -> np.ndarray:
    """A well-mixed 64-bit hash of each point's integer coordinates and scan (splitmix64's finaliser)."""
    with np.errstate(over="ignore"):
        h = (X.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (Y.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F))
        h ^= Z.astype(np.uint64) * np.uint64(0x165667B19E3779F9) ^ source.astype(np.uint64) * np.uint64(0xD6E8FEB86659FD93)
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
    return h


_SPREAD = ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F), (4, 0x10C30C30C30C30C3),
           (2, 0x1249249249249249))  # fmt: skip


def morton(cells: np.ndarray) -> np.ndarray:
    """Interleave the bits of (x, y, z) (up to 21 bits each; x highest): points sorted by this code are
    sorted by cell at every coarser level too, so each level's cells and nodes are contiguous runs."""
    code = np.zeros(len(cells), np.uint64)
    for axis in range(3):
        v = cells[:, axis].astype(np.uint64) & np.uint64(0x1FFFFF)
        for shift, mask in _SPREAD:
            v = (v | (v << np.uint64(shift))) & np.uint64(mask)
        code |= v << np.uint64(2 - axis)
    return code


def unmorton(code: np.ndarray) -> np.ndarray:
    """The (x, y, z) that ``morton`` interleaved."""
    out = np.zeros((len(code), 3), np.int64)
    compact = ((2, 0x10C30C30C30C30C3), (4, 0x100F00F00F00F00F), (8, 0x1F0000FF0000FF), (16, 0x1F00000000FFFF),
               (32, 0x1FFFFF))  # fmt: skip
    for axis in range(3):
        v = (np.asarray(code, np.uint64) >> np.uint64(2 - axis)) & np.uint64(0x1249249249249249)
        for shift, mask in compact:
            v = (v ^ (v >> np.uint64(shift))) & np.uint64(mask)
        out[:, axis] = v.astype(np.int64)
    return out


def octree_nodes(cells: np.ndarray, prio: np.ndarray, min_leaf_level: int, max_level: int,
                 leaf_points: int = LEAF_POINTS, grid: int = GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Each point's octree level and node. ``cells``: integer (x, y, z) of each point's cell at the finest
    level (``grid << max_level`` cells per axis); nodes above ``min_leaf_level`` always pass points down
    (they span buckets), nodes at ``max_level`` keep all that reach them.

    Returns ``order`` (the points in Morton order), and in that order each point's ``level`` and finest
    Morton ``code`` (its node at level L: ``code >> 3 * (finest bits - L)``). One sort in all: at every
    level the cells and the nodes are contiguous runs of the sorted codes."""
    finest = (int(grid).bit_length() - 1) + max_level  # bits per axis
    code = morton(cells)
    order = np.argsort(code, kind="stable")
    code, prio = code[order], prio[order]
    level = np.full(len(code), -1, np.int8)
    alive = np.arange(len(code))
    for d in range(max_level + 1):
        if not len(alive):
            break
        keep = np.zeros(len(alive), bool)
        if d == max_level:
            keep[:] = True
        else:
            c = code[alive]
            cell = c >> np.uint64(3 * (max_level - d))
            starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
            counts = np.diff(np.r_[starts, len(c)])
            p = prio[alive]
            lowest = np.flatnonzero(p == np.repeat(np.minimum.reduceat(p, starts), counts))
            group = np.searchsorted(starts, lowest, side="right") - 1
            keep[lowest[np.r_[True, group[1:] != group[:-1]]]] = True  # each cell's smallest priority stays here
            if d >= min_leaf_level:  # a node with few points below it keeps them all
                at = c >> np.uint64(3 * (finest - d))
                starts = np.flatnonzero(np.r_[True, at[1:] != at[:-1]])
                counts = np.diff(np.r_[starts, len(c)])
                keep |= np.repeat(counts <= leaf_points, counts)
        level[alive[keep]] = d
        alive = alive[~keep]
    return order, level, code


class CopcWriter:
    """The merged model as COPC, fed scan by scan with the same point records as the plain LAZ.

    ``header``: the plain LAZ's laspy header (point format, scales, offsets, extra bytes, CRS, VLRs);
    ``low``/``high``: a box that holds every point (the site's bounds from the import summaries);
    ``total``: the number of points to come, which sets the bucket level; ``spill``: a folder for the
    buckets (removed by the caller)."""

    def __init__(self, path, header, low, high, total: int, spill, leaf_points: int = LEAF_POINTS,
                 bucket_points: int = BUCKET_POINTS):  # fmt: skip
        import copy

        self.path, self.spill = Path(path), Path(spill)
        self.header = copy.deepcopy(header)
        self.header.partial_reset()
        self.dtype = self.header.point_format.dtype()
        low, high = np.asarray(low, float), np.asarray(high, float)
        self.halfsize = float(max((high - low).max(), 1e-3)) / 2 * 1.0001 + 2 * float(self.header.scales.max())
        self.center = (low + high) / 2
        self.leaf_points = leaf_points
        # Surfaces fill about 4^level of the 8^level nodes at a level: the level whose buckets hold about
        # bucket_points each.
        self.bucket_level = 0 if total <= bucket_points else min(4, int(np.ceil(np.log(total / bucket_points) / np.log(4))) + 1)
        cells = 2 * self.halfsize / (GRID * float(self.header.scales.min()))
        self.max_level = int(np.clip(np.floor(np.log2(max(cells, 1.0))), self.bucket_level, MAX_LEVEL))
        self.spill.mkdir(parents=True, exist_ok=True)
        self.buckets: set[int] = set()
        self.written = 0

    def add(self, points) -> None:
        """One scan's point record (laspy's ScaleAwarePointRecord of the plain LAZ's header)."""
        array = points.array
        if not len(array):
            return
        self.header.grow(points)
        bucket = morton(self._cells(array)) >> np.uint64(3 * (self.finest - self.bucket_level))
        order = np.argsort(bucket, kind="stable")
        bounds = np.flatnonzero(np.diff(bucket[order])) + 1
        for part in np.split(order, bounds):
            k = int(bucket[part[0]])
            with open(self.spill / f"{k}.bin", "ab") as f:
                array[part].tofile(f)
            self.buckets.add(k)
        self.written += len(array)

    @property
    def finest(self) -> int:
        return (GRID.bit_length() - 1) + self.max_level  # bits per axis of a cell at the finest level

    def _cells(self, array) -> np.ndarray:
        """Each point's cell at the finest level, from its stored integer coordinates."""
        h = self.header
        xyz = np.column_stack([array[a] * h.scales[i] + h.offsets[i] for i, a in enumerate("XYZ")])
        rel = (xyz - (self.center - self.halfsize)) / (2 * self.halfsize)
        if (rel < 0).any() or (rel >= 1).any():
            raise ScanflowError(self.path, "x y z", "a point lies outside the octree cube made from the site's bounds")
        side = 1 << self.finest
        return np.minimum((rel * side).astype(np.int64), side - 1)

    def close(self) -> dict:
        """Build each bucket's nodes, write the file; returns the node count, levels and points."""
        import laspy
        import lazrs

        if not self.written:
            raise ScanflowError(self.path, "points", "no points to write")
        eb = self.header.point_format.num_extra_bytes
        laz_vlr = lazrs.LazVlr.new_for_compression(self.header.point_format.id, eb, True)
        header = self.header
        header.are_points_compressed = True
        header.vlrs = [v for v in header.vlrs if v.user_id not in ("copc", "laszip encoded")]
        header.vlrs.insert(0, laspy.VLR("copc", 1, "COPC info", bytes(COPC_INFO_SIZE)))
        header.vlrs.append(laspy.VLR("laszip encoded", 22204, "lazrs variable chunks", laz_vlr.record_data()))
        header.number_of_evlrs = 1
        nodes: list[tuple[tuple[int, int, int, int], int]] = []  # (key, points) in chunk order
        upper: set[tuple] = set()  # nodes above the bucket level: their points gather in spill files
        with open(self.path, "w+b") as f:
            header.write_to(f)
            if f.tell() != header.offset_to_point_data:
                raise ScanflowError(self.path, "header", "laspy's header size differs from its offset to the points")
            # One LAZ chunk per node, a bucket's nodes compressed together on every core (lazrs's parallel
            # compressor takes chunks of any size): 1.9x faster than one chunk after another on 2 cores.
            compressor = lazrs.ParLasZipCompressor(f, laz_vlr)

            def chunks(batch: list) -> None:
                if batch:
                    compressor.compress_chunks([records.tobytes() for _, records in batch])
                    nodes.extend((key, len(records)) for key, records in batch)

            for k in sorted(self.buckets):
                records = np.fromfile(self.spill / f"{k}.bin", dtype=self.dtype)
                (self.spill / f"{k}.bin").unlink()
                prio = priority(records["X"], records["Y"], records["Z"], records["point_source_id"])
                order, level, code = octree_nodes(self._cells(records), prio, self.bucket_level, self.max_level,
                                                  self.leaf_points)  # fmt: skip
                by_level = np.argsort(level, kind="stable")  # Morton order within each level: nodes are runs
                order, level, code = order[by_level], level[by_level], code[by_level]
                node = code >> (np.uint64(3) * (np.uint64(self.finest) - level.astype(np.uint64)))
                starts = np.flatnonzero(np.r_[True, (level[1:] != level[:-1]) | (node[1:] != node[:-1])])
                # Within a node, the scans' own order: neighbours in the scanner's grid compress far better
                # (range, row, column change slowly) than neighbours in Morton order.
                run = np.zeros(len(order), np.int64)
                run[starts] = 1
                run = np.cumsum(run)
                records = records[order[np.lexsort((order, run))]]
                xyz = unmorton(node[starts])
                batch = []
                for j, (a, b) in enumerate(zip(starts, np.r_[starts[1:], len(records)])):
                    key = (int(level[a]), *(int(v) for v in xyz[j]))
                    if key[0] < self.bucket_level:  # on disk: about 3 % of all points, which grows with the campaign
                        with open(self._upper_file(key), "ab") as spilled:
                            records[a:b].tofile(spilled)
                        upper.add(key)
                    else:
                        batch.append((key, records[a:b]))
                chunks(batch)
                del records, level, code, node, order, prio, batch
            for key in sorted(upper):  # one node in memory at a time
                chunks([(key, np.fromfile(self._upper_file(key), dtype=self.dtype))])
                self._upper_file(key).unlink()
            compressor.done()
            evlr_start = f.tell()
            f.seek(header.offset_to_point_data)
            table = lazrs.read_chunk_table(f, laz_vlr)
            hierarchy = self._hierarchy(nodes, table, header.offset_to_point_data + 8)
            f.seek(evlr_start)
            f.write(struct.pack("<H16sHQ32s", 0, b"copc", 1000, len(hierarchy), b"EPT hierarchy"))
            f.write(hierarchy)
            header.start_of_first_evlr = evlr_start
            f.seek(0)
            header.write_to(f, ensure_same_size=True)
            f.seek(HEADER_SIZE + 54)  # the COPC info VLR's data, after its 54-byte VLR header
            f.write(self._info(evlr_start + 60, len(hierarchy)))
        levels = sorted({k[0] for k, _ in nodes})
        return {"nodes": len(nodes), "levels": [levels[0], levels[-1]], "points": int(sum(n for _, n in nodes)),
                "bucket_level": self.bucket_level, "buckets": len(self.buckets)}  # fmt: skip

    def _upper_file(self, key: tuple) -> Path:
        return self.spill / ("upper-" + "-".join(str(v) for v in key) + ".bin")

    def _hierarchy(self, nodes, table, first_chunk: int) -> bytes:
        if len(table) != len(nodes):
            raise ScanflowError(self.path, "chunk table", f"{len(table)} chunks for {len(nodes)} nodes")
        offset, entries = first_chunk, []
        for (key, count), (chunk_points, chunk_bytes) in zip(nodes, table):
            if int(chunk_points) != count:
                raise ScanflowError(self.path, "chunk table", f"node {key}: {chunk_points} points in its chunk, {count} given")
            entries.append(struct.pack("<iiiiQii", *key, offset, int(chunk_bytes), count))
            offset += int(chunk_bytes)
        return b"".join(entries)

    def _info(self, hierarchy_offset: int, hierarchy_size: int) -> bytes:
        h = self.header
        return struct.pack("<3dddQQdd11Q", *self.center, self.halfsize, 2 * self.halfsize / GRID, hierarchy_offset,
                           hierarchy_size, float(h.min_gps_time), float(h.max_gps_time), *([0] * 11))  # fmt: skip
