"""Determinism (issue #8): two clean runs of the tiny site on the same machine give the same outputs.

What may differ is only what embeds a measured time; tests/reliability/_runs.py names those files and
how they are compared (JSON with the duration keys removed, manifests line by line).
"""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _runs import MANIFESTS, TIMED_FILES, compare_runs, files, run_tiny  # noqa: E402

pytestmark = [pytest.mark.workflow, pytest.mark.slow]


def test_two_clean_runs_of_tiny_give_the_same_outputs(clean_tiny, tmp_path):
    second = run_tiny(tmp_path / "second")
    differ, unexplained = compare_runs(clean_tiny, second)
    assert unexplained == [], unexplained
    n = len(files(clean_tiny))
    print(f"{n} files, {n - len(differ)} identical; differing only in measured times: "
          f"{sorted(set(differ) & (TIMED_FILES | MANIFESTS)) + sorted(set(differ) - TIMED_FILES - MANIFESTS)}")
