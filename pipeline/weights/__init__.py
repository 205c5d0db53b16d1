"""Weights shipped with the package (trained on the synthetic world only; see README "Shipped weights").

`depth.pt` (Monodepth, ResNet-18 encoder, float16) and `vo.pt` (AD-VO) are produced by `tools/train_demo_weights.py`;
`weights.json` records how. They are for the demo and for trying the pipeline, not for real KITTI.
"""
from __future__ import annotations

from pathlib import Path

from advo.depth.errors import InputError

WEIGHTS_DIR = Path(__file__).resolve().parent


def shipped(name: str) -> Path:
    """Path of a shipped weight file (``depth.pt`` or ``vo.pt``); InputError when it is not installed."""
    path = WEIGHTS_DIR / name
    if not path.is_file():
        raise InputError(f"{path}: shipped weights missing (train them with tools/train_demo_weights.py, or pass a checkpoint)")
    return path
