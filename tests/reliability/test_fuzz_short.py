"""A short coverage-guided fuzzing run (atheris, bench/fuzz.py) of the readers with native decoders.

The targets whose damaged input once crashed or could crash the interpreter from native code (lazrs,
libE57, libjpeg) and the PTX text reader, 5 s each with a fixed libFuzzer seed, two at a time. Passing
means: the fuzzer ran (executions counted), found nothing (every input gave a valid object or the
project's error naming the file) and no native crash ended it. The long run is a command:
``python bench/fuzz.py <target> --seconds 600`` (docs/reliability.md, Fuzzing).
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris", reason="atheris is a dev dependency (pip install -e .[dev])")
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
TARGETS = ("laz", "e57", "photo-jpeg", "ptx")
SECONDS = 5


def start(target: str, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(REPO / "bench" / "fuzz.py"), target, "--seconds", str(SECONDS),
                             "--out", str(out), "-seed=1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip


def test_short_fuzzing_of_the_native_readers_finds_nothing(tmp_path):
    results = {}
    for pair in (TARGETS[:2], TARGETS[2:]):
        procs = {t: start(t, tmp_path / t) for t in pair}
        for target, proc in procs.items():
            out, _ = proc.communicate(timeout=300)
            totals = [line for line in out.splitlines() if line.startswith("FUZZ_TOTALS ")]
            assert proc.returncode == 0 and totals, f"{target}: exit {proc.returncode}\n{out[-3000:]}"
            results[target] = json.loads(totals[-1].split(" ", 1)[1])
    for target, stats in results.items():
        print(f"{target}: {stats['executions']} executions, {stats['valid']} valid, "
              f"{stats['project_errors']} refused, {stats['findings']} findings")
        assert stats["findings"] == 0, (target, stats["kinds"], sorted((tmp_path / target / "findings").iterdir()))
        assert stats["executions"] >= 100, (target, stats)
        assert stats["executions"] == stats["valid"] + stats["project_errors"]
