"""`tools/` is not installed: the tests of its scripts import `vobench` with tools/ on sys.path for one
test module, and forget it (and the script) afterwards."""
from __future__ import annotations

import contextlib
import importlib
import sys

from _paths import REPO


@contextlib.contextmanager
def vobench_on_path(modules: tuple[str, ...], script: str):
    """Yield the `vobench` package with ``modules`` imported; ``script`` (a tools/*.py module name) may be
    imported meanwhile. sys.path and sys.modules are restored on exit."""
    saved = list(sys.path)
    sys.path.insert(0, str(REPO / "tools"))
    try:
        package = importlib.import_module("vobench")
        for module in modules:
            importlib.import_module(f"vobench.{module}")
        yield package
    finally:
        sys.path[:] = saved
        for name in [n for n in sys.modules if n.split(".")[0] in ("vobench", script)]:
            del sys.modules[name]
