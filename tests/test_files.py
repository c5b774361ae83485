"""scanflow.files: outputs appear under their final name only when complete; killed writers leave no debris."""

import os
import subprocess
import sys

import pytest

from scanflow.files import atomic_dir, atomic_path, read_json, remove_stale_temporaries, write_json


def test_a_failed_write_leaves_neither_output_nor_temporary(tmp_path):
    target = tmp_path / "scan000.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "scan000") as tmp:
            (tmp / "a.npz").write_bytes(b"x")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_a_folder_replaces_the_old_one_whole(tmp_path):
    target = tmp_path / "panoramas"
    target.mkdir()
    (target / "old.png").write_bytes(b"old")
    with atomic_dir(target) as tmp:
        (tmp / "new.png").write_bytes(b"new")
        assert sorted(p.name for p in target.iterdir()) == ["old.png"]  # the old one until complete
    assert sorted(p.name for p in target.iterdir()) == ["new.png"]
    assert oct(target.stat().st_mode & 0o777) == oct(0o777 & ~_umask())


def test_the_next_writer_removes_what_a_killed_writer_left(tmp_path):
    # a writer killed with SIGKILL: its temporary file and folder stay behind
    code = ("import os, sys\nfrom scanflow.files import atomic_path, atomic_dir\n"
            "with atomic_path(sys.argv[1] + '/scan001.json') as t:\n    t.write_text('{')\n"
            "    with atomic_dir(sys.argv[1] + '/scan001') as d:\n        (d / 'x.npz').write_bytes(b'x')\n"
            "        os.kill(os.getpid(), 9)\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)])
    assert proc.returncode == -9
    left = sorted(p.name for p in tmp_path.iterdir())
    assert len(left) == 2 and all(name.endswith(".part") for name in left), left
    other = tmp_path / ".scan001.json.x.part"  # not a temporary of either output: kept
    other.write_text("keep")
    write_json(tmp_path / "scan001.json", {"ok": 1})
    with atomic_dir(tmp_path / "scan001") as d:
        (d / "x.npz").write_bytes(b"y")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".scan001.json.x.part", "scan001", "scan001.json"]
    assert read_json(tmp_path / "scan001.json") == {"ok": 1}
    assert remove_stale_temporaries(tmp_path / "scan001") == []


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
