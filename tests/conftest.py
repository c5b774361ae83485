"""Shared fixtures: where the real data sets are, and a skip with a clear message where they are not."""

from __future__ import annotations

import os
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
