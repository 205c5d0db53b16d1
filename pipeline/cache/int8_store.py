"""Where the int8 depth net's calibration ranges and converted graph are kept between runs (`advo.depth.quantize`).

One file per entry, ``<root>/<name>``, named after what made it (the weights' sha, the calibration frames' sha,
the input size, the quantizer's and OpenVINO's versions: `advo.depth.quantize.quantize_depth_net` names them):

    advo-int8 1\\n
    {"identity": {...}, "bytes": N, "sha256": "..."}\\n
    N bytes of payload

Written atomically (`advo.depth.engine.atomic`), so a reader never sees half a file. An entry that is cut short,
altered, or made by something else (another identity under the same name) is reported in one log line and treated
as missing, so the caller rebuilds it and writes it again; a cache folder that cannot be written costs the reuse,
never the run.

The root is user-wide, not inside a run's output: the converted graph does not depend on the drive, so every run,
drive and output folder of the same weights reuses it (a run's own disparity cache, once complete, needs no net at
all). ``ADVO_CACHE_DIR`` overrides it (empty: no store); else ``$XDG_CACHE_HOME/advo``, else ``~/.cache/advo``;
entries go under ``int8/``. Deleting the folder is always safe.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
from pathlib import Path

from advo.depth.engine.atomic import atomic_write_bytes

log = logging.getLogger(__name__)

MAGIC = b"advo-int8 1\n"
ENV = "ADVO_CACHE_DIR"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def default_root() -> Path | None:
    """The store's folder: ``$ADVO_CACHE_DIR/int8`` (None when set empty), else under ``$XDG_CACHE_HOME`` or
    ``~/.cache``."""
    if ENV in os.environ:
        value = os.environ[ENV]
        return Path(value).expanduser() / "int8" if value else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "advo" / "int8"


class Int8Store:
    """`advo.depth.quantize.Store` on files under ``root``."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self._unwritable = False

    @classmethod
    def default(cls) -> "Int8Store | None":
        """The store at `default_root`, or None where the environment turns it off."""
        root = default_root()
        return cls(root) if root is not None else None

    def path(self, name: str) -> Path:
        if not _NAME.fullmatch(name):
            raise ValueError(f"int8 store: entry name {name!r} is not a plain file name")
        return self.root / name

    def load(self, name: str, identity: dict) -> bytes | None:
        """The payload of entry ``name`` when it is whole and of ``identity``; else None (one log line unless the
        entry is simply missing)."""
        path = self.path(name)
        try:
            with open(path, "rb") as handle:
                data = handle.read()
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("%s: int8 cache entry unreadable (%s); rebuilding it", path, exc.strerror or exc)
            return None
        problem, payload = _parse(data, identity)
        if problem:
            log.warning("%s: int8 cache entry %s; rebuilding it", path, problem)
            return None
        return payload

    def save(self, name: str, identity: dict, data: bytes) -> None:
        """Write entry ``name`` atomically; a folder that cannot be written is reported once and skipped."""
        if self._unwritable:
            return
        header = json.dumps({"identity": identity, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()},
                            sort_keys=True).encode()
        try:
            atomic_write_bytes(self.path(name), MAGIC + header + b"\n" + data)
        except OSError as exc:
            self._unwritable = True
            log.warning("%s: int8 cache not writable (%s); the net is quantized again next run", self.root,
                        exc.strerror or exc)


def _parse(data: bytes, identity: dict) -> tuple[str | None, bytes | None]:
    """(None, payload) for an entry of ``identity`` whose payload is whole; else (what is wrong, None)."""
    if not data.startswith(MAGIC):
        return "is not an advo int8 entry", None
    end = data.find(b"\n", len(MAGIC))
    try:
        header = json.loads(data[len(MAGIC):end]) if end > 0 else None
    except ValueError:
        header = None
    if not isinstance(header, dict):
        return "has no readable header", None
    if header.get("identity") != json.loads(json.dumps(identity)):  # compared as stored (tuples become lists)
        return "was made by something else (its identity differs)", None
    payload = data[end + 1:]
    if len(payload) != header.get("bytes") or hashlib.sha256(payload).hexdigest() != header.get("sha256"):
        return f"is damaged ({len(payload)} bytes, the header says {header.get('bytes')}, or its sha256 differs)", None
    return None, payload
