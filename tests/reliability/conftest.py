"""One clean run of the tiny site per test session: the reference of the determinism and kill-resume tests."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _runs import run_tiny  # noqa: E402


@pytest.fixture(scope="session")
def clean_tiny(tmp_path_factory) -> Path:
    """results/tiny/ of an uninterrupted run in a scratch directory."""
    return run_tiny(tmp_path_factory.mktemp("clean-tiny"))
