"""Training checkpoints: atomic saves of the full state, safe loads (``weights_only=True``).

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts, so it loads without
unpickling code. Layout used by both trainers::

    {"format": "advo-ckpt", "version": 1, "kind": "depth" | "vo",
     "config": {...}, "model": state_dict, "optimizer": ..., "scheduler": ...,
     "scaler": ... | None, "epoch": int, "step": int, "rng": rng_state(), "metrics": {...}}
"""
from __future__ import annotations

import hashlib
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from advo.depth.engine.atomic import atomic_open
from advo.depth.errors import InputError

CHECKPOINT_FORMAT = "advo-ckpt"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write ``state`` to ``path`` atomically (temp file + rename) and return the path."""
    state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state}
    with atomic_open(path, "wb") as handle:
        torch.save(state, handle)
    return Path(path)


def load_checkpoint(path: str | os.PathLike, kind: str | None = None, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint written by `save_checkpoint` without unpickling code.

    Raises `InputError` (one line, naming the file) when the file is missing, is not a torch file,
    is not an advo checkpoint, or is of another ``kind`` than requested.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: not a loadable checkpoint ({first_line[:160]})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not an advo checkpoint")
    if state.get("version") != CHECKPOINT_VERSION:
        raise InputError(f"{path}: checkpoint format version {state.get('version')} (this advo reads {CHECKPOINT_VERSION})")
    if kind is not None and state.get("kind") != kind:
        raise InputError(f"{path}: is a {state.get('kind')!r} checkpoint, expected {kind!r}")
    return state


def training_checkpoint(out_dir: str | os.PathLike, resume: bool) -> Path:
    """``OUT/checkpoints/last.pt`` of a training run, checked against ``resume`` (the one rule of every
    trainer): resuming needs it; a fresh run refuses a folder that holds one rather than overwrite it."""
    out_dir = Path(out_dir)
    last = out_dir / "checkpoints" / "last.pt"
    if resume and not last.is_file():
        raise InputError(f"{last}: nothing to resume (no checkpoint of an earlier run)")
    if not resume and last.exists():
        raise InputError(f"{out_dir}: already holds a training run (use --resume to continue it, or another --out)")
    return last


def check_finite(state_dict: dict[str, Any], path: str | os.PathLike) -> None:
    """Refuse weights with NaN or infinity (a diverged run): `InputError` naming ``path`` and the first such tensor.

    Called by the checkpoint loaders of the predictors, so a broken checkpoint stops at load instead of
    writing NaN disparities or poses with exit status 0.
    """
    for name, value in state_dict.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise InputError(f"{path}: weights are not finite: {name} has {bad} NaN/inf value(s) of {value.numel()}")


def file_sha256(path: str | os.PathLike, length: int = 12) -> str:
    """Hex digest prefix of a file's bytes: a stable name for what a checkpoint produced."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:length]


def rng_state() -> dict[str, Any]:
    """All random generator states, as weights_only-loadable values."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "python": _python_state_to_list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states captured by `rng_state`."""
    torch.set_rng_state(state["torch"].cpu())
    np_state = state["numpy"]
    np.random.set_state(("MT19937", np_state["key"].numpy().astype(np.uint32), np_state["pos"],
                         np_state["has_gauss"], np_state["cached_gaussian"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def _python_state_to_list(state: tuple) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]
