"""Resume state of one sequence while it is being filled: which chunks of frames are on disk.

A chunk is ``batch_size`` consecutive frames (the last one may be shorter); the chunk size is fixed in
``.partial/layout.json`` when a sequence is started, so every run, resumed or sharded, computes the
same frames in the same batches. Each rank owns one bitmap file per camera
(``.partial/image_2.rank<r>.bin``, one byte per chunk) and rewrites it atomically only after the
chunk's bytes were written and fsync'ed: a chunk marked done is always really on disk, whatever
moment the process was killed at. The union of all ranks' bitmaps is the progress, so a resumed run
may use another number of ranks.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from depth.engine.atomic import atomic_write_bytes


def n_chunks(frames: int, chunk: int) -> int:
    return -(-frames // chunk)


def chunk_range(index: int, chunk: int, frames: int) -> tuple[int, int]:
    """Frames [start, stop) of chunk ``index``."""
    start = index * chunk
    return start, min(start + chunk, frames)


def _rank_files(partial: Path, cam: int) -> list[Path]:
    return sorted(partial.glob(f"image_{cam}.rank*.bin"))


def load_done(partial: Path, cam: int, chunks: int) -> np.ndarray:
    """(chunks,) bool: union of every rank's bitmap (a file of another length is ignored: stale)."""
    done = np.zeros(chunks, dtype=bool)
    for path in _rank_files(partial, cam):
        bits = np.frombuffer(path.read_bytes(), dtype=np.uint8)
        if bits.shape == (chunks,):
            done |= bits.astype(bool)
    return done


class RankProgress:
    """This rank's bitmap: starts from the union on disk, `mark` persists one more finished chunk."""

    def __init__(self, partial: Path, cam: int, rank: int, done: np.ndarray):
        self.path = partial / f"image_{cam}.rank{rank}.bin"
        self.bits = done.astype(np.uint8).copy()

    def mark(self, index: int) -> None:
        self.bits[index] = 1
        atomic_write_bytes(self.path, self.bits.tobytes())
