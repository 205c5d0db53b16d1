"""Output paths, checked before any work, and the files a run owns there.

Every command calls `check_writable_dir` / `check_writable_file` on the paths it will write, right
after its config is resolved, so an ``--out`` that is an existing regular file, lies under a file, or
is in a folder the user cannot write fails in one line (`InputError`) before anything is computed or
written. What cannot be known in advance (a full disk, permissions changed mid-run) is not checked
here; the atomic writes of `advo.depth.engine.atomic` keep a file either old or complete then.

`check_outside_inputs` refuses an output folder that is (or lies inside) an input image folder.
`publish_outputs` moves a run's staged outputs into its folder and removes only what the previous run
there wrote (listed in its summary.json): a user's file in ``--out`` survives every run.
"""
from __future__ import annotations

import json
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


def check_outside_inputs(out: str | os.PathLike, folders, what: str = "--out") -> Path:
    """``out`` is neither one of the input image ``folders`` nor inside one: a run's pictures and caches
    among the frames would become frames (or refusals) of the next run. Returns ``out``; `InputError` naming
    both otherwise."""
    o = Path(out).resolve()
    for folder in folders:
        f = Path(folder).resolve()
        if o == f or f in o.parents:
            where = "is" if o == f else "lies inside"
            raise InputError(f"{out}: {what} {where} the input image folder {folder}: its outputs would mix with the "
                             "frames; choose a folder outside it")
    return Path(out)


def previous_outputs(out: str | os.PathLike, summary: str = "summary.json",
                     also: tuple[str, ...] = ("run_config.yaml", "summary.json")) -> set[str]:
    """Names of the files at the top of ``out`` that the previous run there wrote: those its ``summary``
    (JSON with an ``outputs`` list of paths) lists in ``out``, plus ``also`` (written beside every such summary).
    Empty when there is no such summary: then nothing in ``out`` is known to be advo's."""
    out = Path(out)
    try:
        doc = json.loads((out / summary).read_text())
    except (OSError, ValueError):
        return set()
    listed = doc.get("outputs") if isinstance(doc, dict) else None
    if not isinstance(listed, list) or not all(isinstance(p, str) for p in listed):
        return set()
    here = out.resolve()
    # only entries in ``out`` itself: a summary copied from another folder does not make same-named files advo's
    return {Path(p).name for p in listed if Path(p).parent == Path(".") or Path(p).parent.resolve() == here} | set(also)


def publish_outputs(stage: str | os.PathLike, out: str | os.PathLike, names, last: str = "summary.json") -> list[Path]:
    """Move the files ``names`` that exist in the staging folder ``stage`` into ``out`` (renames within one
    file system; ``last`` moved last, as it marks a complete set) and remove those of ``names`` that the
    previous run in ``out`` wrote (`previous_outputs`) and this one did not. A file of the user's, one no
    earlier run listed (a ``metrics.json`` or ``mesh.ply`` of their own), is never removed. Returns the
    published paths."""
    stage, out = Path(stage), Path(out)
    owned = previous_outputs(out, last)
    staged = [n for n in names if (stage / n).is_file()]
    for name in sorted(set(names) - set(staged)):
        if name in owned:
            (out / name).unlink(missing_ok=True)
    order = sorted(n for n in staged if n != last) + [n for n in staged if n == last]
    for name in order:
        os.replace(stage / name, out / name)
    return [out / n for n in order]
