"""Untrained checkpoints for tests, written by the trainers' own writers (`model_state` of depth and
vo training), so they have exactly the layout `advo depth train` / `advo vo train` produce."""
from __future__ import annotations

from pathlib import Path

import torch

from advo.depth.engine.checkpoint import save_checkpoint


def depth_checkpoint(path: Path, size: tuple[int, int] = (64, 32), encoder: str = "lite", meta: dict | None = None,
                     seed: int | None = 0) -> Path:
    """A fresh DepthNet at input ``size`` (W, H); ``seed`` None keeps the global RNG as it is."""
    from advo.depth.networks import DepthNetConfig, build_model
    from advo.depth.train import DepthTrainConfig, model_state

    if seed is not None:
        torch.manual_seed(seed)
    conf = DepthTrainConfig(model=DepthNetConfig(encoder=encoder), width=size[0], height=size[1])
    return save_checkpoint(path, model_state(build_model(conf.model), conf, 0, 0, [], meta or {}))


def vo_checkpoint(path: Path, net_conf, seed: int | None = 0) -> Path:
    """A fresh VONet of ``net_conf`` (`advo.vo.network.VONetConfig`)."""
    from advo.vo.network import build_net
    from advo.vo.train import Position, VOTrainConfig, model_state

    if seed is not None:
        torch.manual_seed(seed)
    return save_checkpoint(path, model_state(build_net(net_conf), VOTrainConfig(net=net_conf), Position(), {}))
