"""One entry point for every stage script: from Snakemake's ``script:`` or from the command line.

Both routes end in the same function call. A ScanflowError becomes one log line naming the file and
field, the stage's outputs are removed (nothing half-written survives), and the exit code is 2.

Every run pins its thread pools to the rule's ``threads`` (the same count every run, so the same
arithmetic) and ends with one ``compute`` line giving the wall and CPU seconds of the work itself,
imports and interpreter start excluded: bench/campaign.py sets it against Snakemake's benchmark
files to measure what starting jobs costs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Callable

from scanflow.errors import ScanflowError
from scanflow.log import setup


def main(
    name: str,
    func: Callable[..., None],
    build_parser: Callable[[], argparse.ArgumentParser],
    from_cli: Callable[[dict], dict] | None,
    from_snakemake: Callable[[object], dict],
    outputs: tuple[str, ...],
    smk: object | None = None,
) -> None:
    """Run ``func`` with keyword arguments from the ``snakemake`` object ``smk`` or from ``sys.argv``.

    ``from_cli`` turns the parsed arguments into ``func``'s keywords (None: as they are);
    ``outputs`` names the keyword arguments that are output paths (removed on failure).
    """
    if smk is not None:
        log_file = smk.log[0] if len(smk.log) else None
        setup(name, log_file)  # before reading the job, so that even that failure is in the log
        kwargs = from_snakemake(smk)
        threads = int(smk.threads)
    else:
        parser = build_parser()  # only here: under Snakemake the script's docstring is not first
        parser.add_argument("--log", help="also write the log to this file")
        kwargs = vars(parser.parse_args())
        log_file = kwargs.pop("log")
        if from_cli is not None:
            kwargs = from_cli(kwargs)
        threads = int(kwargs.get("threads") or os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1)
    log = setup(name, log_file)
    pin_threads(threads)
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        func(**kwargs)
        log.info(COMPUTE_LINE, time.perf_counter() - wall, time.process_time() - cpu, threads)
    except ScanflowError as e:
        log.error(e.one_line())
        for key in outputs:
            for path in map(Path, _paths(kwargs.get(key))):
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink(missing_ok=True)
        sys.exit(2)


COMPUTE_LINE = "compute %.3f s wall, %.3f s CPU, %d threads"
COMPUTE_PATTERN = r"compute (?P<wall>[0-9.]+) s wall, (?P<cpu>[0-9.]+) s CPU, (?P<threads>[0-9]+) threads"

# The variables OpenMP, OpenBLAS, MKL and numexpr read when they start (Snakemake sets them too for
# each job); libraries loaded later in the job start with the pinned count.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def pin_threads(threads: int) -> None:
    """Hold the job to ``threads``: the environment for libraries not started yet, the BLAS and OpenMP
    pools already loaded (numpy's OpenBLAS reads its variable only when it loads: threadpoolctl sets them
    at run time), and OpenCV's pool, which reads no variable (cv2.setNumThreads; only when the stage has
    imported OpenCV)."""
    from threadpoolctl import threadpool_limits

    threads = max(int(threads), 1)
    os.environ.update({key: str(threads) for key in THREAD_VARIABLES})
    threadpool_limits(threads)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(threads)


def _paths(value) -> list:
    if value is None:
        return []
    return list(value) if isinstance(value, (list, tuple)) else [value]


def day_files(items: list[str]) -> dict[str, str]:
    """``DAY=FILE`` command-line values (e.g. ``--extrinsic day1=...``) as a mapping day -> file."""
    bad = [item for item in items if "=" not in item]
    if bad:
        raise SystemExit(f"expected DAY=FILE, got {bad[0]!r}")
    return dict(item.split("=", 1) for item in items)


def json_arg(text: str) -> dict:
    """A ``--params`` command-line value: a JSON object, or ``@file`` holding one."""
    import json

    value = json.loads(Path(text[1:]).read_text() if text.startswith("@") else text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("expected a JSON object")
    return value
