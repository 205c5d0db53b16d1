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
# later fork (subprocess.run) without a Python traceback. Reproduced by two tests in a row (an in-process int8 cache
# with a DataLoader worker, then a torchrun subprocess: SIGSEGV with si_code SI_KERNEL in the waiting main thread);
# not outside pytest, with the same calls in a script; not root-caused (issue 46's notes).
OPENVINO_MODULES = ("test_int8.py", "test_int8_store.py", "test_bench_int8.py")


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.path.name in OPENVINO_MODULES)  # stable: every other order kept


@pytest.fixture(autouse=True)
def _auto_without_int8(request, monkeypatch):
    """Outside the OpenVINO modules, ``auto`` resolves to the float precision in this process (bf16 or fp32): the
    tests of the other stages compile no OpenVINO net here, whatever the CPU (the crash above). The OpenVINO
    modules test int8 and auto's choice of it; tools and CLIs run as subprocesses keep the real default."""
    if request.node.path.name not in OPENVINO_MODULES:
        import advo.depth.engine.precision as policy

        monkeypatch.setattr(policy, "AUTO_INT8", False)
