"""Test-wide settings: small thread pools (CI has 2 cores) and the shared KITTI material."""
import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "2")
os.environ.setdefault("MPLBACKEND", "Agg")

from _paths import SHARED  # noqa: E402


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """`../shared` beside the checkout (CI lays a copy there); real KITTI material lives in it."""
    if not (SHARED / "kitti").is_dir():
        pytest.fail(f"{SHARED} is missing: tests need the shared KITTI material beside the checkout")
    return SHARED
