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


# Modules that compile OpenVINO nets run last: a process holding compiled OpenVINO nets was seen to segfault at a
# later fork (subprocess.run) in 4 of 5 full runs, without a Python traceback; not root-caused (issue 46's notes).
OPENVINO_MODULES = ("test_int8.py", "test_int8_store.py", "test_bench_int8.py")


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.path.name in OPENVINO_MODULES)  # stable: every other order kept
