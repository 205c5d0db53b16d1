"""A video's frames decoded once into a folder of PNGs, reused while the video is the same file.

    files = decode_video(Path("drive.mp4"), Path("OUT/frames"), max_frames=300)  # [OUT/frames/000000.png, ...]

The folder holds a manifest, ``.advo-frames.json``: the video's path and fingerprint
(`advo.pipeline.data.fingerprint.file_fingerprint`: size, mtime and the hash of its ends), ``max_frames``,
the frame count the container states and the names of the files this decode wrote. A later call with the
same video (same fingerprint) and ``max_frames`` reuses them; any other decodes again. Only files named in
the manifest are ever replaced or removed: a user's file in the folder survives, and a user's file in the
way of a frame (a ``000003.png`` the manifest does not list) is refused before anything moves.

Frames are decoded into a staging folder first; the manifest names the union of old and new files while
they move in, so a decode killed at any moment leaves nothing the next one does not own.
"""
from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path

from advo.depth.engine.atomic import atomic_write_text, remove_stale_temps, temp_prefix
from advo.depth.errors import InputError
from advo.pipeline.data.fingerprint import file_fingerprint

log = logging.getLogger(__name__)

MANIFEST = ".advo-frames.json"
FORMAT = "advo-video-frames"


def read_manifest(out_dir: Path) -> dict:
    """The manifest of ``out_dir`` ({} when absent or unreadable: then the folder owns nothing of ours)."""
    try:
        doc = json.loads((out_dir / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else {}


LEGACY_MARKER = ".complete"  # what earlier releases left beside their frames (no list of the files)
_LEGACY_NAME = re.compile(r"^\d{6}\.png$")


def _owned(manifest: dict, out_dir: Path) -> set[str]:
    """Names of the files an earlier decode wrote into ``out_dir``."""
    names = manifest.get("files", [])
    owned = {n for n in names if isinstance(n, str) and "/" not in n and not n.startswith(".")}
    if not manifest and (out_dir / LEGACY_MARKER).is_file():  # an earlier release's decode: its %06d.png
        owned |= {p.name for p in out_dir.iterdir() if _LEGACY_NAME.match(p.name)}
    return owned


def _reusable(manifest: dict, out_dir: Path, fingerprint: str, max_frames: int | None) -> list[Path] | None:
    if not (manifest.get("complete") and manifest.get("fingerprint") == fingerprint
            and manifest.get("max_frames") == max_frames):
        return None
    files = [out_dir / n for n in manifest.get("files", [])]
    return files if files and all(f.is_file() for f in files) else None


def short_video_warning(video: Path, decoded: int, stated: int | None, max_frames: int | None) -> str | None:
    """One line when the container states more frames than could be decoded (a truncated or damaged
    file), else None."""
    wanted = stated if max_frames is None or stated is None else min(stated, max_frames)
    # many containers state an estimate (duration x rate), off by a frame or two for a healthy file
    if wanted and decoded < wanted - max(2, wanted // 100):
        return (f"{video}: decoded {decoded} of the {stated} frames its container states: the file may be truncated "
                "or damaged; the trajectory covers the decoded frames only")
    return None


def _decode(video: Path, stage: Path, max_frames: int | None) -> tuple[list[str], int | None]:
    """Frames of ``video`` -> ``stage/%06d.png``; (names written, frame count the container states)."""
    import cv2
    from tqdm import tqdm

    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(f"{video}: cannot open video (unreadable or unsupported codec)")
    stated = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    names: list[str] = []
    total = min(stated or 10**9, max_frames or 10**9) if stated else max_frames
    try:
        with tqdm(total=total, desc="decode video", unit="frame", disable=None) as bar:
            while max_frames is None or len(names) < max_frames:
                ok, frame = cap.read()
                if not ok:
                    break
                name = f"{len(names):06d}.png"
                if not cv2.imwrite(str(stage / name), frame):
                    raise OSError(f"{stage / name}: cannot write the decoded frame")
                names.append(name)
                bar.update()
    finally:
        cap.release()
    if not names:
        raise InputError(f"{video}: no frames could be decoded")
    return names, stated


def decode_video(video: Path, out_dir: Path, max_frames: int | None = None) -> list[Path]:
    """The frames of ``video`` (at most ``max_frames``) as PNG files in ``out_dir``, in order; decoded only
    when the manifest does not already hold them for this very file (see the module docstring)."""
    video, out_dir = Path(video), Path(out_dir)
    fingerprint = file_fingerprint(video)
    old = read_manifest(out_dir)
    files = _reusable(old, out_dir, fingerprint, max_frames)
    if files is not None:
        warning = short_video_warning(video, len(files), old.get("container_frames"), max_frames)
        if warning:
            log.warning(warning)
        return files
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(out_dir / "decode")
    stage = out_dir / f"{temp_prefix(out_dir / 'decode')}tmp"
    stage.mkdir()
    try:
        names, stated = _decode(video, stage, max_frames)
        owned = _owned(old, out_dir)
        blocked = sorted(n for n in names if (out_dir / n).exists() and n not in owned)
        if blocked:
            raise InputError(f"{out_dir / blocked[0]}: a file advo did not write is in the way of the decoded frames "
                             f"({len(blocked)} such); move it or choose another --out")
        doc = {"format": FORMAT, "video": str(video.resolve()), "fingerprint": fingerprint, "max_frames": max_frames,
               "container_frames": stated, "complete": False, "files": sorted(owned | set(names))}
        atomic_write_text(out_dir / MANIFEST, json.dumps(doc, indent=1) + "\n")
        for name in names:
            os.replace(stage / name, out_dir / name)
        for name in sorted(owned - set(names)):  # a longer earlier decode's frames: ours to remove
            (out_dir / name).unlink(missing_ok=True)
        atomic_write_text(out_dir / MANIFEST, json.dumps({**doc, "complete": True, "files": names}, indent=1) + "\n")
        (out_dir / LEGACY_MARKER).unlink(missing_ok=True)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    warning = short_video_warning(video, len(names), stated, max_frames)
    if warning:
        log.warning(warning)
    log.info("decoded %d frames of %s", len(names), video)
    return [out_dir / n for n in names]
