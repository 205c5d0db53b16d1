"""Reading a disparity cache: `DisparityCache(path).sequence("08")[i] -> float32 (H, W)`.

Memory-mapped, so opening a sequence reads a header, not the frames. The float16 -> float32 widening
goes through torch (F16C-vectorised, 2-5x numpy's ``astype``), imported on the first read only.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.cache import layout as L


class CachedSequence:
    """One camera of one cached sequence. ``seq[i]`` -> float32 (H, W) fraction of width; a slice, an
    integer array or a list gives float32 (n, H, W). ``seq.raw`` is the float16 (N, H, W) memmap."""

    def __init__(self, name: str, cam: int, path: Path, manifest: dict[str, Any]):
        self.name, self.cam, self.path, self.manifest = name, cam, path, manifest
        try:
            raw = np.load(path, mmap_mode="r")
        except FileNotFoundError:
            raise InputError(f"{path}: cached disparities missing (manifest lists image_{cam})") from None
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: not a readable NPY file ({exc})") from None
        expected = (int(manifest["frames"]), *(int(v) for v in manifest["shape"]))
        if raw.shape != expected or raw.dtype != np.dtype(manifest["dtype"]):
            raise InputError(f"{path}: holds {raw.dtype} {raw.shape}, manifest says {manifest['dtype']} {expected}")
        self.raw: np.memmap = raw

    def __getstate__(self):
        # pickled into spawned DataLoader workers: send the path, not the mapped frames
        return {"name": self.name, "cam": self.cam, "path": self.path, "manifest": self.manifest}

    def __setstate__(self, state):
        self.__init__(state["name"], state["cam"], state["path"], state["manifest"])

    def __len__(self) -> int:
        return self.raw.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of one frame."""
        return self.raw.shape[1], self.raw.shape[2]

    def __getitem__(self, index) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            i = int(index)
            if not -len(self) <= i < len(self):
                raise IndexError(f"frame {i} out of range for sequence {self.name} ({len(self)} frames)")
            return self._finite(_widen(np.array(self.raw[i])), i)
        if isinstance(index, slice):
            return self._finite(_widen(np.array(self.raw[index])), index)
        index = np.asarray(index)
        if index.dtype == bool or not np.issubdtype(index.dtype, np.integer) or index.ndim != 1:
            raise TypeError(f"index frames by int, slice or a 1-D integer array, got {index.dtype} {index.shape}")
        # fancy indexing copies only these frames out of the map
        return self._finite(_widen(self.raw[index]), index)

    def _finite(self, frames: np.ndarray, index) -> np.ndarray:
        """``frames`` (read with ``index``) unless one holds NaN/inf: then `InputError` naming file and frame.

        Every consumer (VO, point clouds, the classical VO's disparity scale) reads through here, so a damaged cache
        stops with one line instead of a traceback, a dropped frame or a silently held motion.
        """
        if np.isfinite(frames).all():  # numpy: one thread, like `_widen`
            return frames
        if frames.ndim == 2:
            frame = int(index) % len(self)
        else:
            numbers = range(len(self))[index] if isinstance(index, slice) else [int(i) % len(self) for i in index]
            frame = numbers[int(np.flatnonzero(~np.isfinite(frames.reshape(len(frames), -1)).all(axis=1))[0])]
        raise InputError(f"{self.path}: frame {frame} holds NaN or infinite disparities "
                         "(a damaged cache: delete its sequence folder and run `advo cache` again)")

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def release_pages(self) -> None:
        """Drop the mapped frames read so far from this process's resident memory (the page cache keeps them and a
        later read maps them again): a long drive's maps that one stage read all of are not counted through the next
        stage's peak."""
        import mmap

        mapped = getattr(self.raw, "_mmap", None)
        if mapped is not None and hasattr(mmap, "MADV_DONTNEED"):
            mapped.madvise(mmap.MADV_DONTNEED)

    def __repr__(self) -> str:
        return f"CachedSequence({self.name!r}, cam={self.cam}, frames={len(self)}, shape={self.shape})"


_SERIAL = 32768  # torch runs an elementwise copy of at most this many elements on one thread


def _widen(half: np.ndarray) -> np.ndarray:
    """float16 array (a private copy) -> float32.

    In pieces below torch's parallel grain: one thread per read, so reads from many DataLoader
    workers, or beside a training step that holds every core, do not fight over OpenMP threads
    (a whole-frame copy was 0.5k-18k frames/s on a loaded 2-core machine, pieces a steady ~9k).
    """
    import torch

    src = torch.from_numpy(np.ascontiguousarray(half)).view(-1)
    out = torch.empty(src.shape, dtype=torch.float32)
    for dst_piece, src_piece in zip(out.split(_SERIAL), src.split(_SERIAL)):
        dst_piece.copy_(src_piece)
    return out.view(half.shape).numpy()


class DisparityCache:
    """A complete cache folder written by ``advo cache`` (or the ``--out`` parent holding exactly one).

    Only sequences with a manifest are visible: a sequence still being filled, or one whose run was
    killed, raises InputError on `sequence` until ``advo cache`` has resumed and finished it.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = L.resolve_cache_dir(path)
        ident_path = self.path / L.IDENTITY_FILE
        self.identity = L.read_json(ident_path, "cache identity")
        L.check_format(self.identity, ident_path)

    @property
    def sequences(self) -> list[str]:
        """Names of the complete sequences."""
        return sorted(p.parent.name for p in self.path.glob(f"*/{L.MANIFEST_FILE}"))

    @property
    def training_rig(self) -> dict[str, Any] | None:
        """``{"baseline_m", "fx_over_width"}`` of the rig the depth net was trained on (the baseline its
        disparities encode, `advo.depth.rig`), or None when the checkpoint did not record it."""
        rig = self.identity.get("training_rig")
        return dict(rig) if isinstance(rig, dict) else None

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of every stored frame."""
        width, height = self.identity["output_size"]
        return int(height), int(width)

    def manifest(self, name: str) -> dict[str, Any]:
        path = self.path / str(name) / L.MANIFEST_FILE
        if not path.is_file():
            state = "incomplete (run `advo cache` again to resume)" if (self.path / str(name)).is_dir() else "not cached"
            raise InputError(f"{self.path}: sequence {name} is {state}; complete: {', '.join(self.sequences) or 'none'}")
        manifest = L.read_json(path, "sequence manifest")
        L.check_identity(manifest, self.identity, path)
        return manifest

    def sequence(self, name: str, cam: int = 2) -> CachedSequence:
        manifest = self.manifest(name)
        if int(cam) not in manifest.get("cams", []):
            raise InputError(f"{self.path / str(name)}: camera {cam} not cached (cams {manifest.get('cams')})")
        return CachedSequence(str(name), int(cam), self.path / str(name) / L.cam_file(int(cam)), manifest)

    def __contains__(self, name: str) -> bool:
        return (self.path / str(name) / L.MANIFEST_FILE).is_file()

    def __repr__(self) -> str:
        return f"DisparityCache({str(self.path)!r}, sequences={self.sequences})"
