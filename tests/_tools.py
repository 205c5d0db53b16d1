"""The one way tests import `tools/` scripts (tools/ is not installed): `tools_module` puts tools/ on sys.path
for one test, imports the scripts (or `vobench.*` modules) the test names, and afterwards restores sys.path
and forgets every module loaded from tools/, so no test sees another's copy of a script."""
from __future__ import annotations

import contextlib
import importlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Callable, Iterator

import pytest

from _paths import REPO

TOOLS = REPO / "tools"


def tool_scripts() -> list[str]:
    """Module names of every Python script in tools/ (the benchmarks and the weight recipe), sorted."""
    return sorted(p.stem for p in TOOLS.glob("*.py"))


def _from_tools(module: ModuleType) -> bool:
    path = getattr(module, "__file__", None)
    return path is not None and Path(path).resolve().is_relative_to(TOOLS)


@contextlib.contextmanager
def tools_on_path() -> Iterator[Callable[[str], ModuleType]]:
    """Yield ``load(name) -> module`` (``name``: a tools/ script's stem or ``vobench.MODULE``) with tools/ first
    on sys.path; on exit sys.path is as before and the modules loaded from tools/ are gone from sys.modules."""
    saved = list(sys.path)
    sys.path.insert(0, str(TOOLS))
    try:
        yield importlib.import_module
    finally:
        sys.path[:] = saved
        for name in [n for n, m in list(sys.modules.items()) if m is not None and _from_tools(m)]:
            del sys.modules[name]


@pytest.fixture
def tools_module() -> Iterator[Callable[[str], ModuleType]]:
    """`tools_on_path` for one test: ``tools_module("bench_shipped")`` is the script as a module."""
    with tools_on_path() as load:
        yield load
