"""Shared fixtures. Tests that need real data use ``shared_data`` and skip cleanly when ``../shared/data`` is absent."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("IGLNAV_SHARED_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Root of the real recorded RGB-D data (7-Scenes, Replica, 3DMatch, Open3D TestData)."""
    if not SHARED_DATA.is_dir():
        pytest.skip("shared data not found")
    return SHARED_DATA


def shared_path(*parts: str) -> Path:
    """A path under the shared data; skips the test when it is missing."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared data not found: {p}")
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
