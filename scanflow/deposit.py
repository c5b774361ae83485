"""The archive deposit: a BagIt bag (RFC 8493, the Library of Congress ``bagit`` library) built in a
temporary sibling folder and put in place by rename, so a deposit is either the old complete bag or the new
complete one.

Payload files are copied byte for byte (hashed while copied; the bag's SHA-256 manifest must agree). A
source is read only where its real path (every symbolic link resolved) lies inside one of the allowed
folders, so a link in the site's results cannot pull a file from elsewhere on the host into the deposit.
Everything in the bag is a function of the payload and ``bag_info``: the manifests are sorted, the
tag manifests are rewritten sorted (bagit lists tag files in directory order), and the one date is
bag-info's ``Bagging-Date`` (today unless the caller gives it).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path, PurePosixPath
from typing import Callable, Union

import bagit

from scanflow.errors import ScanflowError

CHECKSUMS = ("sha256", "sha512")
Generated = Union[bytes, Callable[[dict], bytes]]
_BAD_NAME = re.compile(r"[\x00-\x1f\x7f\\]|%0[ad]", re.IGNORECASE)


@contextlib.contextmanager
def _quiet_bagit():
    """bagit logs every file it moves and hashes at INFO; the stage log keeps only its warnings."""
    logger = logging.getLogger("bagit")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(level)


def check_dest(dest: str) -> str:
    """A payload path relative to data/ in POSIX form; a path that could escape data/, that bagit's
    manifests cannot carry (control characters, %0A/%0D, which bagit decodes to line breaks) or that
    is not portable (backslashes, blank or padded names) raises a ScanflowError naming it."""
    text = str(dest)
    parts = PurePosixPath(text).parts
    if (not text or text.startswith("/") or _BAD_NAME.search(text) or not parts
            or any(p in (".", "..") or p != p.strip() or not p.strip() for p in parts)
            or len(text.split("/")) != len(parts)):
        raise ScanflowError(dest, "destination", "not a plain relative path inside data/ (no '..', '.', "
                            "leading '/', empty or padded names, backslashes or control characters)")
    return "/".join(parts)


def _inside(path: str, roots: list[str]) -> bool:
    return any(path == r or path.startswith(r.rstrip(os.sep) + os.sep) for r in roots)


def _expand(source: Path, dest: str, roots: list[str], forbidden: list[str], out: list, seen: set) -> None:
    """Append (real file path, dest, given path) for a file or every file below a folder."""
    real = os.path.realpath(source)
    if os.path.islink(source) and not os.path.exists(real):
        raise ScanflowError(source, None, f"dangling symbolic link (to {os.readlink(source)})")
    if not os.path.lexists(source):
        raise ScanflowError(source, None, "file not found")
    if not _inside(real, roots):
        what = "symbolic link resolves to" if real != os.path.abspath(source) else "lies at"
        raise ScanflowError(source, None, f"{what} {real}, outside the folders the deposit may read "
                            f"({', '.join(roots)}): refused")
    if _inside(real, forbidden):
        raise ScanflowError(source, None, "lies inside the deposit being built")
    mode = os.stat(real).st_mode
    if stat.S_ISDIR(mode):
        if real in seen:
            raise ScanflowError(source, None, "symbolic links form a loop")
        seen = seen | {real}
        for name in sorted(os.listdir(real)):
            _expand(source / name, f"{dest}/{name}", roots, forbidden, out, seen)
    elif stat.S_ISREG(mode):
        out.append((real, dest, str(source)))
    else:
        raise ScanflowError(source, None, "neither a regular file nor a folder (device, socket or pipe): refused")


def _check_dests(dests: list[str]) -> None:
    """No duplicate destinations, none that differ only in case, no file where another needs a folder."""
    seen: dict[str, str] = {}
    for d in dests:
        key = d.casefold()
        if key in seen:
            what = "given twice" if seen[key] == d else f"differs from {seen[key]} only in case"
            raise ScanflowError(d, "destination", what)
        seen[key] = d
    folders = {"/".join(PurePosixPath(d).parts[:i]).casefold(): d for d in dests
               for i in range(1, len(PurePosixPath(d).parts))}
    for d in dests:
        if d.casefold() in folders:
            raise ScanflowError(d, "destination", f"is a file, but {folders[d.casefold()]} needs it to be a folder")


def _copy(src: str, dst: Path) -> dict:
    """Copy the bytes of ``src`` to a new file ``dst``, returning their SHA-256 and size."""
    h, size = hashlib.sha256(), 0
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fin, open(dst, "xb") as fout:
        for block in iter(lambda: fin.read(1 << 20), b""):
            h.update(block)
            size += len(block)
            fout.write(block)
    return {"sha256": h.hexdigest(), "size": size}


def _write(data: bytes, dst: Path, dest: str) -> dict:
    if not isinstance(data, (bytes, bytearray)):
        raise ScanflowError(dest, "generated", f"expected bytes, got {type(data).__name__}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "xb") as f:
        f.write(data)
    return {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _sort_tagmanifests(bag_dir: Path) -> None:
    for alg in CHECKSUMS:
        path = bag_dir / f"tagmanifest-{alg}.txt"
        if path.exists():
            lines = path.read_text(encoding="utf-8").splitlines()
            path.write_text("".join(f"{line}\n" for line in sorted(lines, key=lambda s: s.split(" ", 1)[-1])),
                            encoding="utf-8")


def source_roots(results: str | Path, raw_root: str | Path, config_file: str | Path,
                 code_files: list[str | Path]) -> list[str | Path]:
    """What a site's deposit may read: its results folder, its raw folder, its config file and the
    workflow's code files one by one. Not the checkout as a whole, so that a link in results/ to another
    file of it (another site's results, a private file) is refused."""
    return [results, raw_root, config_file, *code_files]


def build_bag(bag_dir: str | Path, entries: list[tuple[str | Path, str]], generated: dict[str, Generated],
              bag_info: dict, *, allowed_roots: list[str | Path]) -> dict:
    """Build the BagIt bag ``bag_dir`` (sha256 and sha512 manifests) and return ``{"files", "bytes",
    "oxum" ("<bytes>.<files>", bag-info's Payload-Oxum), "payload": {dest: {"sha256", "size", "source"}}}``.

    ``entries``: (source, dest) pairs: a file, or a folder copied with everything below it, to
    ``data/<dest>``. ``generated``: dest -> bytes, or a function called with the payload so far (the dict
    above, for every entry and every bytes value; its ``source`` is the source path as given, None for
    generated bytes) that returns bytes: this is how ro-crate-metadata.json gets the checksums of the
    files it describes without hashing them twice. ``bag_info``: bag-info.txt fields (pass
    ``Bagging-Date`` for a bag that is byte-identical on another day). ``allowed_roots``: folders whose
    files may be read; a source (or a symbolic link met below a folder) whose real path lies outside
    them raises a ScanflowError naming it, as do escaping, duplicate or clashing destinations.

    The bag is staged in a sibling ``.<name>.*.part`` folder and renamed into place; an existing bag is
    removed only after the new one is complete. One build per ``bag_dir`` at a time (Snakemake locks
    its outputs); stale staging folders of a killed build are removed first.
    """
    bag_dir = Path(bag_dir).absolute()
    if os.path.lexists(bag_dir) and (os.path.islink(bag_dir) or not bag_dir.is_dir()):
        raise ScanflowError(bag_dir, None, "exists and is not a folder: refusing to replace it")
    roots = [os.path.realpath(r) for r in allowed_roots]
    if not roots:
        raise ScanflowError(bag_dir, "allowed_roots", "no folder is allowed as a source")
    parent = bag_dir.parent
    parent.mkdir(parents=True, exist_ok=True)
    for stale in list(parent.glob(f".{bag_dir.name}.*.part")) + list(parent.glob(f".{bag_dir.name}.*.old")):
        shutil.rmtree(stale, ignore_errors=True)
    forbidden = [os.path.realpath(bag_dir)]

    files: list[tuple[str, str, str]] = []
    for source, dest in entries:
        _expand(Path(source), check_dest(dest), roots, forbidden, files, set())
    gen = {check_dest(d): v for d, v in generated.items()}
    if len(gen) != len(generated):
        raise ScanflowError(bag_dir, "generated", "two generated destinations name the same path")
    _check_dests([d for _, d, _ in files] + list(gen))

    tmp = Path(tempfile.mkdtemp(prefix=f".{bag_dir.name}.", suffix=".part", dir=parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # make_bag gives data/ the mode of this folder
        payload: dict[str, dict] = {}
        for real, dest, given in files:
            payload[dest] = dict(_copy(real, tmp / dest), source=given)
        for dest, value in sorted(gen.items()):
            if not callable(value):
                payload[dest] = dict(_write(value, tmp / dest, dest), source=None)
        so_far = {k: dict(v) for k, v in payload.items()}
        for dest, value in sorted(gen.items()):
            if callable(value):
                payload[dest] = dict(_write(value(so_far), tmp / dest, dest), source=None)
        with _quiet_bagit():
            bag = bagit.make_bag(str(tmp), dict(bag_info), processes=1, checksums=list(CHECKSUMS))
        manifest = {k[len("data/"):]: v.get("sha256") for k, v in bag.payload_entries().items()}
        if manifest != {k: v["sha256"] for k, v in payload.items()}:
            raise ScanflowError(bag_dir, "manifest-sha256.txt", "the bag's checksums differ from the bytes copied")
        _sort_tagmanifests(tmp)
        _replace(tmp, bag_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    total = sum(v["size"] for v in payload.values())
    return {"files": len(payload), "bytes": total, "oxum": f"{total}.{len(payload)}",
            "payload": dict(sorted(payload.items()))}


def _replace(new: Path, target: Path) -> None:
    """Put the complete folder ``new`` at ``target``; the old ``target`` is removed only afterwards."""
    if not os.path.lexists(target):
        os.rename(new, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
    os.rename(target, old)  # onto the empty folder mkdtemp made
    try:
        os.rename(new, target)
    except OSError:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _missing_or_extra(bag) -> list[str]:
    """Name the files behind a Payload-Oxum failure (bagit reports only the counts)."""
    listed = set(bag.payload_entries())
    present = {p.relative_to(bag.path).as_posix() for p in Path(bag.path, "data").rglob("*") if p.is_file()}
    return ([f"{p} is listed in the manifest but missing" for p in sorted(listed - present)]
            + [f"{p} is in the payload but in no manifest" for p in sorted(present - listed)])


def validate_bag(bag_dir: str | Path, algorithms: tuple[str, ...] = CHECKSUMS) -> None:
    """Validate the bag fully (structure, Payload-Oxum, every payload and tag checksum); a bag that is
    not valid, or lacks a manifest for one of ``algorithms``, raises a ScanflowError with bagit's reason."""
    try:
        with _quiet_bagit():
            bag = bagit.Bag(str(bag_dir))
            missing = [a for a in algorithms if a not in bag.algorithms]
            if missing:
                raise ScanflowError(bag_dir, None, f"no manifest-{missing[0]}.txt: the deposit promises "
                                    + " and ".join(algorithms))
            try:
                bag.validate(processes=1)
            except bagit.BagValidationError as e:
                raise bagit.BagValidationError(e.message, e.details + _missing_or_extra(bag)) from None
    except bagit.BagError as e:
        raise ScanflowError(bag_dir, None, f"not a valid BagIt bag: {e}") from None
    except (OSError, UnicodeError, ValueError) as e:
        raise ScanflowError(bag_dir, None, f"not a valid BagIt bag: {e}") from None
