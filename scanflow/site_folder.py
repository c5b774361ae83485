"""A site file from a folder of raw files (`make site FROM=<folder> SITE=<id>`): what a team's campaign
arrives as, turned into `config/sites/<id>.yaml` that validates, with every archive field a marked blank.

Found (sorted by path, one scan entry each): every scan of an E57 or PTX file (``index: k``), LAS/LAZ,
PLY, PCD, 3DTK ``scanNNN.3d`` (format ``uos`` unless the folder's ``config.ini`` says ``format=xyz``;
its ``scanNNN.pose`` becomes the prior), and ASCII point files whose columns are evident (a header line
naming them, or three numbers a line). E57 and PTX poses are the drivers' priors already. Photos
(JPEG, PNG) go with a scan when they sit in a folder named like it or their name starts with its file's
stem. Everything else is listed as not used, with why. Nothing is written unless the result validates.
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from scanflow.config import DATA_PREFIX, REPO, data_root, load_site
from scanflow.errors import ConfigError, ScanflowError

SCAN_SUFFIXES = {".e57": "e57", ".ptx": "ptx", ".las": "las", ".laz": "las", ".ply": "ply", ".pcd": "pcd"}
ASCII_SUFFIXES = (".xyz", ".pts", ".asc", ".txt", ".csv")
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")
ASCII_NAMES = {"x": "x", "y": "y", "z": "z", "intensity": "reflectance", "reflectance": "reflectance", "i": "reflectance",
               "r": "red", "g": "green", "b": "blue", "red": "red", "green": "green", "blue": "blue"}  # fmt: skip
BLANK = "FILL IN"  # the marker of an archive field the folder cannot tell


@dataclass
class Found:
    scans: list[dict] = field(default_factory=list)
    unused: list[tuple[str, str]] = field(default_factory=list)  # (relative path, why)


def scan_id(text: str, taken: set[str]) -> str:
    """A site-unique id from a file stem: letters, digits, _ and - only, starting with a letter or digit."""
    base = re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-_") or "scan"
    if not base[0].isalnum():
        base = f"s{base}"
    sid, k = base, 2
    while sid in taken:
        sid, k = f"{base}-{k}", k + 1
    taken.add(sid)
    return sid


def ascii_columns(path: Path) -> list[str] | None:
    """The columns of an ASCII point file when they are evident, else None."""
    with open(path, "rb") as f:
        lines = [ln.decode("utf-8", "replace").strip() for ln in (f.readline() for _ in range(6)) if ln.strip()]
    if not lines:
        return None
    split = [re.split(r"[\s,;]+", ln.lstrip("/#").strip()) for ln in lines]
    names = [w.lower() for w in split[0]]
    if all(w in ASCII_NAMES for w in names) and {"x", "y", "z"} <= set(names):
        return [ASCII_NAMES[w] for w in names]
    numeric = [all(_number(w) for w in row) for row in split]
    if all(numeric) and {len(row) for row in split} == {3}:
        return ["x", "y", "z"]
    return None


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _number(word: str) -> bool:
    return NUMBER.fullmatch(word) is not None


@functools.lru_cache(maxsize=None)  # one config.ini read per folder, not per scan
def threedtk_format(folder: Path) -> str:
    """``3dtk-uos`` (3DTK's default) unless a config.ini beside the scans says ``format=xyz``."""
    ini = folder / "config.ini"
    if ini.is_file() and re.search(r"^\s*format\s*=\s*xyzr?\b", ini.read_text(errors="replace"), flags=re.M):
        return "3dtk-xyz"
    return "3dtk-uos"


def find(folder: Path) -> Found:
    """Every usable scan below ``folder`` and the photos that go with them; the rest, with why not."""
    from drivers import e57, ptx

    found, taken = Found(), set()
    files = sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))
    photos = [p for p in files if p.suffix.lower() in PHOTO_SUFFIXES]
    claimed: set[Path] = set()
    for path in files:
        rel = path.relative_to(folder).as_posix()
        suffix = path.suffix.lower()
        entries = []
        try:
            if suffix in (".e57", ".ptx"):
                n = (e57 if suffix == ".e57" else ptx).count_scans(path)
                for k in range(n):
                    entries.append({"scan": {"file": rel, "driver": suffix[1:], "index": k},
                                    "name": path.stem if n == 1 else f"{path.stem}-{k:02d}"})  # fmt: skip
                if n == 0:
                    found.unused.append((rel, "holds no scan"))
            elif suffix in SCAN_SUFFIXES:
                entries.append({"scan": {"file": rel, "driver": SCAN_SUFFIXES[suffix]}, "name": path.stem})
            elif suffix == ".3d":
                entry = {"scan": {"file": rel, "driver": threedtk_format(path.parent)}, "name": path.stem}
                pose = path.with_suffix(".pose")
                if pose.is_file():
                    entry["pose"] = {"file": pose.relative_to(folder).as_posix(), "driver": "3dtk-pose"}
                    claimed.add(pose)
                entries.append(entry)
            elif suffix in ASCII_SUFFIXES:
                columns = ascii_columns(path)
                if columns is None:
                    found.unused.append((rel, "ASCII, but its columns are not evident: add it by hand with `columns`"))
                    continue
                skip = 0 if columns == ["x", "y", "z"] and _number(path.read_text(errors="replace").split()[0]) else 1
                entries.append({"scan": {"file": rel, "driver": "ascii", "columns": columns, "skip_lines": skip},
                                "name": path.stem})  # fmt: skip
        except ScanflowError as e:
            found.unused.append((rel, f"cannot be read: {e.one_line()}"))
            continue
        for entry in entries:
            name = entry.pop("name")
            entry = {"id": scan_id(name, taken), **entry}
            mine = [p for p in photos if p.parent.name == entry["id"] or p.parent.name == path.stem
                    or p.stem.startswith(path.stem)]  # fmt: skip
            if mine and len(entries) == 1:  # a multi-scan file's photos cannot be told apart by name
                entry["photos"] = {"files": [p.relative_to(folder).as_posix() for p in mine]}
                claimed.update(mine)
            found.scans.append(entry)
    used = {s["scan"]["file"] for s in found.scans} | {rel for rel, _ in found.unused}
    for path in files:
        rel = path.relative_to(folder).as_posix()
        if rel in used or path in claimed:
            continue
        why = "a photo with no scan to go with (name it <scan>_*.jpg or put it in a folder named like the scan)" \
            if path in photos else "not a format scanflow reads"  # fmt: skip
        found.unused.append((rel, why))
    return found


def raw_dir_text(folder: Path) -> str:
    folder = folder.resolve()
    try:
        return f"{DATA_PREFIX}/{folder.relative_to(data_root()).as_posix()}"
    except ValueError:
        return str(folder)


def site_text(site_id: str, folder: Path, found: Found) -> str:
    """The site file: YAML with a comment beside every field the archive needs and the folder cannot tell."""
    def q(value) -> str:
        return yaml.safe_dump(value, default_flow_style=True, width=10_000).strip().removesuffix("\n...")

    scanners = sorted({s["scan"]["driver"] for s in found.scans})
    lines = [
        f"# Written by `make site FROM={folder}` from what the folder holds ({len(found.scans)} scan{'s' if len(found.scans) != 1 else ''}).",
        f"# Every '{BLANK}' is a field an archive deposit needs (ADS, Historic England): fill it in before",
        "# the deposit goes out. Check the scan list, the days and the CRS, then `make run CONFIG=<this file>`.",
        "site:",
        f"  id: {site_id}",
        f"  name: {q(folder.name)}  # {BLANK}: the project's name",
        f'  monument: ""  # {BLANK}: the monument or building',
        f'  location: ""  # {BLANK}: place, region, country',
        f"  crs: null  # {BLANK} when georeferenced: EPSG:<code> or WKT (the LAS/LAZ files' own CRS is in import/<scan>.json)",
        f'  operator: ""  # {BLANK}: who scanned',
        f'  organisation: ""  # {BLANK}',
        f'  licence: ""  # {BLANK}: the licence of the raw data',
        f"  description: {q(f'{len(found.scans)} scans read from ' + ', '.join(scanners) + ' files')}",
        "  instruments:",
        "    scanner:",
        f'      model: "{BLANK}: make and model"',
        f"      serial: null  # {BLANK}",
    ]
    if any("photos" in s for s in found.scans):
        lines += ["    camera:", f'      model: "{BLANK}: make and model"', f"      serial: null  # {BLANK}"]
    lines += [f"raw_dir: {q(raw_dir_text(folder))}", "days:", "  - id: day1",
              f"    # date: YYYY-MM-DD  # {BLANK}: the survey day (split the scans into days if there were several)",
              "    scans:"]  # fmt: skip
    for s in found.scans:
        lines.append(f"      - id: {s['id']}")
        lines.append(f"        scan: {q(s['scan'])}")
        for key in ("pose", "photos"):
            if key in s:
                lines.append(f"        {key}: {q(s[key])}")
    return "\n".join(lines) + "\n"


def write_site(folder: str | Path, site_id: str, out: str | Path | None = None, force: bool = False) -> tuple[Path, Found]:
    """Find the scans, write the site file (validated first; nothing written when it does not validate)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScanflowError(folder, None, "not a folder")
    out = Path(out) if out else REPO / "config" / "sites" / f"{site_id}.yaml"
    if out.exists() and not force:
        raise ScanflowError(out, None, "exists already: choose another SITE, or remove the file first")
    found = find(folder)
    if not found.scans:
        raise ScanflowError(folder, None, "no scan scanflow can read (E57, PTX, LAS/LAZ, PLY, PCD, 3DTK, ASCII)")
    text = site_text(site_id, folder, found)
    # The loader checks that a site file's name is its id: validate a copy so named, then write.
    with tempfile.TemporaryDirectory() as scratch:
        probe = Path(scratch) / out.name
        probe.write_text(text)
        load_site(probe)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.part")
    tmp.write_text(text)
    tmp.replace(out)
    return out, found


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m scanflow.site_folder", description=__doc__.splitlines()[0])
    p.add_argument("folder", help="the folder of raw files")
    p.add_argument("--site", required=True, help="the site id (names config/sites/<id>.yaml and results/<id>/)")
    p.add_argument("--out", help="where to write the site file (default config/sites/<id>.yaml)")
    p.add_argument("--force", action="store_true", help="replace an existing site file")
    a = p.parse_args(argv)
    try:
        out, found = write_site(a.folder, a.site, a.out, a.force)
    except ScanflowError as e:
        print(f"scanflow: {e.one_line()}", file=sys.stderr)
        return 2
    print(f"{out}: {len(found.scans)} scan{'s' if len(found.scans) != 1 else ''}")
    for s in found.scans:
        extra = [k for k in ("pose", "photos") if k in s]
        photos = f", {len(s['photos']['files'])} photos" if "photos" in s else ""
        print(f"  {s['id']}: {s['scan']['file']} ({s['scan']['driver']}"
              f"{', index ' + str(s['scan']['index']) if 'index' in s['scan'] else ''}"
              f"{', prior from ' + s['pose']['file'] if 'pose' in extra else ''}{photos})")  # fmt: skip
    if found.unused:
        print(f"not used ({len(found.unused)}):")
        for rel, why in found.unused:
            print(f"  {rel}: {why}")
    print(f"next: fill in every '{BLANK}' in {out}, then `make run CONFIG={out}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
