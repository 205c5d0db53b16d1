"""Open3D, imported with its console quiet: the one way the cloud room imports it.

    o3d = open3d()

Open3D logs through its own C++ logger (warnings and debug lines, the memory manager's statistics when
a process ends with tensors alive, as an interrupted run does); advo's messages go through ``logging``.
Its level is set to errors only, once, on first import.
"""
from __future__ import annotations

_QUIET = False


def open3d():
    """The ``open3d`` module, its verbosity set to ``Error``."""
    global _QUIET
    import open3d as o3d

    if not _QUIET:
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        _QUIET = True
    return o3d
