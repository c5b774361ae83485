"""Shared fixtures: where the real data sets are (and a skip with a clear message where they are not), and
the tiny simulated site run once per session for the tests that need it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """``$SCANFLOW_DATA``, default ``../shared/data`` beside the checkout (CONTRACT.md)."""
    return Path(os.environ.get("SCANFLOW_DATA", REPO.parent / "shared" / "data")).resolve()


@pytest.fixture
def shared_data():
    """Return a function ``shared_data('3dtk_dat')`` giving that data set's folder, or skipping."""

    def get(name: str) -> Path:
        folder = data_root() / name
        if not folder.is_dir():
            pytest.skip(
                f"real data set {name!r} not found at {folder}: put ../shared/data beside the checkout "
                "or point SCANFLOW_DATA at a folder that holds it"
            )
        return folder

    return get


# -- the tiny simulated site, run once per session -------------------------------------------------------
TINY_SITE = REPO / "config" / "sites" / "tiny.yaml"
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))


def tiny_command(work: Path, *extra: str) -> list[str]:
    """The plain run of the tiny site in the working directory ``work`` (two cores, the repo's Snakefile)."""
    return [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--configfile", str(TINY_SITE),
            "--cores", "2", *extra]  # fmt: skip


@dataclass(frozen=True)
class TinyRun:
    work: Path  # the working directory (.snakemake/ is there)
    results: Path  # work/results/tiny
    log: str  # what Snakemake printed
    seconds: float

    def command(self, *extra: str) -> list[str]:
        """The same Snakemake call in the same working directory, with ``extra`` arguments."""
        return tiny_command(self.work, *extra)


@pytest.fixture(scope="session")
def tiny_reference(tmp_path_factory) -> TinyRun:
    """One clean, uninterrupted run of the whole tiny site, shared by every test that compares another
    way of running it (a second run, kill-and-resume, SLURM, the stage image) with the plain one, and
    by the end-to-end checks on its outputs: about a minute, paid once. Tests only read it."""
    work = tmp_path_factory.mktemp("tiny-reference")
    start = time.monotonic()
    proc = subprocess.run(tiny_command(work), capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return TinyRun(work, work / "results" / "tiny", proc.stdout + proc.stderr, time.monotonic() - start)


def tiny_import_targets() -> list[str]:
    """What the camera tests read from results/tiny/ in the repo, beside the simulated raw files and truth:
    the imported scans and calibration captures and every photo summary. Made by the simulate and import jobs
    alone (about 20 s), not the whole site; a full `make run SITE=tiny` leaves the same files."""
    from scanflow import config as site_config

    cfg = site_config.load_site(TINY_SITE)
    results = f"results/{cfg['site']['id']}/import"
    captures, scans = [c["id"] for c in site_config.captures(cfg)], [s["id"] for s in site_config.scans(cfg)]
    return ([f"{results}/{s}.ply" for s in scans] + [f"{results}/calibration/{c}.ply" for c in captures]
            + [f"{results}/photos/{i}.json" for i in captures + scans])  # fmt: skip


@pytest.fixture(scope="session")
def tiny_imported() -> Path:
    """results/tiny/ in the repo with its raw files, truth and imported calibration captures and photos."""
    results = REPO / "results" / "tiny"
    targets = tiny_import_targets()
    if not (results / "truth" / "calibration.json").exists() or not all((REPO / t).exists() for t in targets):
        proc = subprocess.run(tiny_command(REPO, *targets, "-q"), cwd=REPO, capture_output=True, text=True,
                              timeout=900)  # fmt: skip
        if proc.returncode != 0:
            pytest.fail(f"generating results/tiny up to its imports failed:\n{(proc.stdout + proc.stderr)[-3000:]}")
    return results
