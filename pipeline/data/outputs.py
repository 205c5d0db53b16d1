"""Output paths, checked before any work: a stage that cannot write its results says so first.

Every command calls `check_writable_dir` / `check_writable_file` on the paths it will write, right
after its config is resolved, so an ``--out`` that is an existing regular file, lies under a file, or
is in a folder the user cannot write fails in one line (`InputError`) before anything is computed or
written. What cannot be known in advance (a full disk, permissions changed mid-run) is not checked
here; the atomic writes of `advo.depth.engine.atomic` keep a file either old or complete then.
"""
from __future__ import annotations

import os
from pathlib import Path

from advo.depth.errors import InputError


def _dir_problem(p: Path, me: str = "it") -> str | None:
    """Why folder ``p`` (called ``me`` in the text) cannot be used or created, or None."""
    chain = [*reversed(p.parents), p]  # from the top ("." or "/") down to p itself
    existing = chain[0]
    for part in chain:
        if not part.exists():
            if os.path.lexists(part):
                return f"{part} is a dangling link"
            break
        if not part.is_dir():
            return f"{me} is an existing file, not a folder" if part == p else f"{part} is a file, not a folder"
        existing = part
    if not os.access(existing, os.W_OK | os.X_OK):  # note: root may write anyway
        return f"{me} is not writable" if existing == p else f"{existing} is not writable"
    return None


def _require(path, what: str) -> Path:
    if path is None or str(path) == "":
        raise InputError(f"{what}: no path given")
    return Path(path)


def check_writable_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """``path`` is a folder that exists and is writable, or one that can be created; returns it.

    Refused with `InputError` naming ``path``: it (or a component above it) is an existing non-folder
    or a dangling link, or the nearest existing folder is not writable by this user.
    """
    p = _require(path, what)
    problem = _dir_problem(p)
    if problem:
        raise InputError(f"{p}: cannot write the {what}: {problem}")
    return p


def check_writable_file(path: str | os.PathLike, what: str = "output file") -> Path:
    """``path`` can be (re)written atomically: it is not a folder nor a dangling link, and its folder
    passes `check_writable_dir`; returns it."""
    p = _require(path, what)
    if p.is_dir():
        problem = "it is a folder"
    elif os.path.lexists(p) and not p.exists():
        problem = "it is a dangling link"
    else:
        problem = _dir_problem(p.parent, me=str(p.parent))
    if problem:
        raise InputError(f"{p}: cannot write the {what}: {problem}")
    return p
