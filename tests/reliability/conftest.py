"""The reference of the determinism and kill-resume tests: the session's clean run of the tiny site."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def clean_tiny(tiny_reference) -> Path:
    """results/tiny/ of an uninterrupted run in a scratch directory (tests/conftest.py's tiny_reference)."""
    return tiny_reference.results
