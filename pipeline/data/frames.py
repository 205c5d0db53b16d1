"""The frames of a folder of images, in the order the user meant: the one listing every image input uses.

    files = list_frames(Path("my_drive/"))   # [frame_2.png, frame_10.png, ...]

Rules (KITTI's ``000123.png``, ``frame_7.png``, ``img_0003_left.jpg`` all follow from them):

- image files only (`IMAGE_EXTS`, any case); hidden files (``.thumb.png``, a name starting with a dot) and
  folders are skipped;
- one extension per folder (a sequence reads every frame by one name pattern);
- frames are ordered by the numbers in their names, compared as numbers, not as text: ``frame_2`` before
  ``frame_10``. Every name must follow one pattern, the name with each run of digits replaced by ``#``
  (``frame_#``); names of two patterns (``frame_#`` and ``img_#``) are refused, as are two files with the
  same numbers (``7.png`` and ``007.png``): either would make the order a guess;
- names without any digit are ordered by name (a folder of ``a.png``, ``b.png``).

Refusals are one-line `InputError`s naming the folder and files that exist.
"""
from __future__ import annotations

import re
from pathlib import Path

from advo.depth.errors import InputError

IMAGE_EXTS = (".png", ".jpg", ".jpeg")
_DIGITS = re.compile(r"\d+")

__all__ = ["IMAGE_EXTS", "frame_key", "list_frames", "name_pattern"]


def name_pattern(stem: str) -> str:
    """``frame_0012_left`` -> ``frame_#_left``: the name with each run of digits replaced by ``#``."""
    return _DIGITS.sub("#", stem)


def frame_key(stem: str) -> tuple[int, ...]:
    """``frame_0012_left`` -> (12,): the numbers of a name, in order, as integers."""
    return tuple(int(d) for d in _DIGITS.findall(stem))


def _is_image(path: Path) -> bool:
    return not path.name.startswith(".") and path.suffix.lower() in IMAGE_EXTS and path.is_file()


def _examples(files: list[Path], limit: int = 2) -> str:
    names = [f.name for f in files[:limit]]
    return ", ".join(names) + (", ..." if len(files) > limit else "")


def order_frames(folder: Path, files: list[Path]) -> list[Path]:
    """Image files of one ``folder`` (already filtered) in frame order; `InputError` when the order is ambiguous."""
    if not files:
        return []
    by_ext: dict[str, list[Path]] = {}
    for f in files:
        by_ext.setdefault(f.suffix, []).append(f)
    if len(by_ext) > 1:
        kinds = "; ".join(f"{len(v)} {k} ({_examples(sorted(v))})" for k, v in sorted(by_ext.items()))
        raise InputError(f"{folder}: mixed image types: {kinds}; keep one type per folder")
    if not any(_DIGITS.search(f.stem) for f in files):
        return sorted(files, key=lambda f: f.name)
    patterns: dict[str, list[Path]] = {}
    for f in files:
        patterns.setdefault(name_pattern(f.stem), []).append(f)
    if len(patterns) > 1:
        kinds = "; ".join(f"{p}{files[0].suffix} ({len(v)}: {_examples(sorted(v, key=lambda f: frame_key(f.stem)))})"
                          for p, v in sorted(patterns.items(), key=lambda kv: -len(kv[1])))
        raise InputError(f"{folder}: frame names of {len(patterns)} patterns: {kinds}; "
                         "one sequence per folder, named by one pattern")
    ordered = sorted(files, key=lambda f: (frame_key(f.stem), f.name))
    for a, b in zip(ordered, ordered[1:]):
        if frame_key(a.stem) == frame_key(b.stem):
            raise InputError(f"{folder}: {a.name} and {b.name} carry the same frame number; keep one")
    return ordered


def list_frames(folder: str | Path) -> list[Path]:
    """The image files of ``folder`` in frame order (see the module docstring); [] when it holds none
    or is not a folder."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return order_frames(folder, [p for p in folder.iterdir() if _is_image(p)])
