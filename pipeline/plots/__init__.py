"""Pictures of results (matplotlib Agg or OpenCV, imported only when drawing).

- `odometry`: x-z trajectories and devkit error curves (``advo eval --plots``, ``advo run``'s
  ``trajectory.png``).
- `attention`: AD-VO's attention maps as coloured overlays (``advo vo run --attention``).
"""
from __future__ import annotations

import threading


def import_ahead() -> threading.Thread:
    """Start importing matplotlib's figure module in a thread; returns it (a later import waits for it and does not
    repeat it). The import is pure Python under the interpreter's lock for most of its half second: begun while the
    caller waits on native work, it is not paid later beside its own Python-bound work."""
    import importlib

    thread = threading.Thread(target=importlib.import_module, args=("matplotlib.figure",), name="import-matplotlib")
    thread.start()
    return thread
