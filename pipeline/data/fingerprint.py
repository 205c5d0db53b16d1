"""What identifies an input file without reading it all: size, modification time and a hash of its ends.

    file_fingerprint(Path("drive.mp4"))  # -> "sha256 hex"

The disparity cache identifies frame files by (path, size, mtime_ns) (`advo.pipeline.cache.layout.input_fingerprint`);
one video file is a whole sequence, so its fingerprint also hashes the first and last MiB: a file replaced in
place by another of the same size and a restored mtime is still told apart, at the cost of two short reads.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from advo.depth.errors import InputError

CHUNK = 1 << 20  # bytes hashed at each end


def file_fingerprint(path: str | os.PathLike) -> str:
    """sha256 (hex) over ``path``'s size, mtime_ns and its first and last `CHUNK` bytes."""
    path = Path(path)
    try:
        st = path.stat()
        digest = hashlib.sha256(f"{st.st_size}\0{st.st_mtime_ns}\0".encode())
        with open(path, "rb") as f:
            digest.update(f.read(CHUNK))
            if st.st_size > CHUNK:
                f.seek(max(CHUNK, st.st_size - CHUNK))
                digest.update(f.read(CHUNK))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return digest.hexdigest()
