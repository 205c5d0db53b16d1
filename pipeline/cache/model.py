"""The depth network as the cache sees it: a predictor plus the identity of what produced the values."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import torch

from advo.depth.engine.checkpoint import file_sha256
from advo.depth.errors import InputError


class Predictor(Protocol):
    """What the cache needs of `advo.depth.inference.DisparityPredictor` (tests inject a fake one).

    ``input_size``: (W, H) the network runs at; ``predict``: float (B, 3, H, W) RGB in [0, 1] ->
    (B, 1, h, w) disparity as a fraction of width. Optional ``config`` (dict, the depth config) and
    ``post_process`` (bool) are recorded in the manifest.
    """

    input_size: tuple[int, int]
    # optional ``precision`` (`advo.depth.engine.precision.Precision`): what the cache records; else the config's

    def predict(self, images: torch.Tensor) -> torch.Tensor: ...


def checkpoint_sha(path: str | Path) -> str:
    """Full sha256 of the checkpoint file (InputError when it is missing)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: depth checkpoint not found")
    return file_sha256(path, length=64)


def load_predictor(ckpt: str | Path, device: torch.device, post_process: bool, precision: str = "auto") -> Predictor:
    """`DisparityPredictor.from_checkpoint`; a file that is not a depth checkpoint raises InputError."""
    from advo.depth.inference import DisparityPredictor

    return DisparityPredictor.from_checkpoint(ckpt, device=device, post_process=post_process, precision=precision)


def predictor_precision(predictor: Predictor, precision: str, device: torch.device, channels_last: bool = True) -> str:
    """The resolved precision the predictor's values come from: its own, else ``precision`` resolved."""
    own = getattr(predictor, "precision", None)
    if own is not None:
        return own.name
    from advo.depth.engine.precision import resolve_precision

    return resolve_precision(precision, device, channels_last, inference=True).name


def depth_config(predictor: Predictor, ckpt: str | Path) -> dict[str, Any]:
    """The depth network's config: ``predictor.config`` if it has one, else the checkpoint's
    ``model_config`` (the network) and ``config`` (how it was trained); {} for a placeholder file."""
    config = getattr(predictor, "config", None)
    if config is None:
        from advo.depth.engine.checkpoint import load_checkpoint

        try:
            state = load_checkpoint(ckpt, kind="depth")
        except InputError:
            return {}  # an injected predictor (tests) named by a file that is not a checkpoint
        config = {"model": state.get("model_config"), "train": state.get("config")}
    if not isinstance(config, dict):
        from advo.depth.engine.config import to_dict

        config = to_dict(config)
    return config


def training_rig(predictor: Predictor, ckpt: str | Path) -> dict[str, Any] | None:
    """The training rig the disparities encode (`advo.depth.rig.training_rig` of the checkpoint's ``meta``):
    ``predictor.meta`` if it has one, else the checkpoint's; None when neither records it."""
    from advo.depth.rig import training_rig as rig_of

    meta = getattr(predictor, "meta", None)
    if meta is None:
        from advo.depth.engine.checkpoint import load_checkpoint

        try:
            meta = load_checkpoint(ckpt, kind="depth").get("meta")
        except InputError:
            return None  # an injected predictor (tests) named by a file that is not a checkpoint
    return rig_of(meta if isinstance(meta, dict) else None)
