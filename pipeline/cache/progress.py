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

import os
import time
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_write_bytes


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
    """This rank's bitmap: starts from the union on disk; `add` notes a chunk whose bytes were written,
    `sync` fsyncs the data file and then persists the noted chunks (at most every ``sync_seconds``,
    so a fast GPU does not wait on fsync for every batch; a kill redoes at most that much work)."""

    def __init__(self, partial: Path, cam: int, rank: int, done: np.ndarray, sync_seconds: float = 1.0):
        self.path = partial / f"image_{cam}.rank{rank}.bin"
        self.bits = done.astype(np.uint8).copy()
        self.sync_seconds = float(sync_seconds)
        self.pending: list[int] = []
        self.last = time.monotonic()

    def add(self, index: int) -> None:
        self.pending.append(int(index))

    def due(self) -> bool:
        return bool(self.pending) and time.monotonic() - self.last >= self.sync_seconds

    def sync(self, fd: int) -> None:
        if not self.pending:
            return
        os.fsync(fd)  # the bytes are on disk before their chunks are marked done
        self.bits[self.pending] = 1
        atomic_write_bytes(self.path, self.bits.tobytes())
        self.pending.clear()
        self.last = time.monotonic()
