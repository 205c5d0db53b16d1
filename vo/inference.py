"""AD-VO inference: a trained checkpoint -> relative motions of frame pairs -> a trajectory (paper Eq. 3).

    predictor = PosePredictor.from_checkpoint("runs/ad-vo/last.pt")
    poses = predictor.run_sequence(disparity_sequence)        # (N, 4, 4) T_w_cam0, poses[0] = identity

Siamese nets (disparity, rgb) encode each frame once and decode every consecutive pair from the cached
codes, so a sequence costs N encodings, not 2 (N - 1). Flow nets read one pair map per consecutive pair
(`advo.vo.sources.PairSequence`). Frames are resized to the net's input size (`advo.vo.dataset.frame_tensor`).

Time-symmetric nets (trained with time reversal, ``net.time_symmetric``) decode every pair both ways
and return the mean of the forward reading and the inverse of the backward one: an error that reads
alike both ways (a bias of the scene, not of the motion) cancels. It doubles the (small) decode batch, not the encodings.
"""
from __future__ import annotations

import logging
from typing import Callable

import numpy as np
import torch
from torch.utils.data import DataLoader

from advo.depth.engine.checkpoint import check_finite, load_checkpoint
from advo.depth.engine.device import resolve_device
from advo.depth.engine.precision import Precision, resolve_precision
from advo.depth.errors import InputError
from advo.vo.dataset import FrameDataset, PairDataset, frame_tensor
from advo.vo.geometry import integrate_euler, invert_motion
from advo.vo.network import VONet, VONetConfig, build_net
from advo.vo.sources import is_pair_sequence
from advo.vo.train_config import CHECKPOINT_KIND

log = logging.getLogger(__name__)

# on_attention(index, input (C, H, W) tensor, attention (1, h, w) tensor in 0..1): called per frame
# (per pair for flow nets, index = first frame) when the net has an attention block.
AttentionCallback = Callable[[int, torch.Tensor, torch.Tensor], None]


class PosePredictor:
    """A trained VO net on a device, in eval mode, with its config (`VONetConfig`)."""

    def __init__(self, net: VONet, device="auto", channels_last: bool = True, precision: str | Precision = "auto",
                 symmetric: bool | None = None, trained_on: dict | None = None):
        # symmetric: read pairs both ways (see the module docstring); None = as the net was trained
        self.symmetric = net.config.time_symmetric if symmetric is None else bool(symmetric)
        if self.symmetric and not net.config.siamese:
            raise InputError("PosePredictor: symmetric reading needs a per-frame (siamese) net, not a flow net")
        self.device = resolve_device(device) if isinstance(device, str) else device
        # `advo.depth.engine.precision`: auto = bf16 on AMX CPUs, fp16 on CUDA; outputs are float32/64 either way
        self.precision = precision if isinstance(precision, Precision) else resolve_precision(precision, self.device, channels_last)
        self.net = self.precision.to_memory_format(net.to(self.device).eval())
        self.config: VONetConfig = net.config
        # how the training frames were made (the checkpoint's "inputs", `advo.vo.train.train`), None if unrecorded
        self.trained_on: dict | None = dict(trained_on) if trained_on else None

    @classmethod
    def from_checkpoint(cls, path, device="auto", precision: str | Precision = "auto", symmetric: bool | None = None) -> "PosePredictor":
        """Rebuild the net from the checkpoint alone (its ``net`` config and weights; weights_only load)."""
        state = load_checkpoint(path, kind=CHECKPOINT_KIND)
        net = build_net(state["net"], f"{path}: net config")
        net.load_state_dict(state["model"])
        check_finite(state["model"], path)
        try:
            return cls(net, device, precision=precision, symmetric=symmetric, trained_on=state.get("inputs"))
        except InputError as exc:  # a reading this checkpoint's net cannot do: name the file
            raise InputError(f"{path}: {exc}") from None

    @property
    def input_kind(self) -> str:
        """"disparity", "rgb" or "flow": what `run_sequence` must be given."""
        return self.config.input

    @property
    def input_size(self) -> tuple[int, int]:
        """(W, H) the net reads; other sizes are resized (per-frame inputs) or refused (pair inputs)."""
        return tuple(self.config.input_size)

    @property
    def has_attention(self) -> bool:
        return self.net.attention is not None

    @torch.inference_mode()
    def predict_pairs(self, a: torch.Tensor, b: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Motion of frame b relative to frame a: (B, C, H, W) inputs -> (euler (B, 3), trans (B, 3)) on CPU.

        Flow nets take the pair maps as ``a`` and no ``b``. Inputs are in physical units (see `advo.vo.network`).
        """
        with self.precision.autocast():
            za = self.net.encode(self._prepare(a))
            zb = None if b is None else self.net.encode(self._prepare(b))
            euler, trans = self._decode(za, zb)
        return euler.float().cpu(), trans.float().cpu()

    def _decode(self, za: torch.Tensor, zb: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Codes -> (euler, trans) float32 of b relative to a; symmetric: averaged with the inverse of (b, a)."""
        if not self.symmetric:
            return self.net.decode(za, zb)
        # both readings in one decode of 2B pairs: (a, b) then (b, a)
        both_euler, both_trans = self.net.decode(torch.cat([za, zb]), torch.cat([zb, za]))
        euler, back_euler = both_euler.chunk(2)
        trans, back_trans = both_trans.chunk(2)
        with torch.autocast(self.device.type, enabled=False):  # geometry in float64, not in bf16 matmuls
            inv_euler, inv_trans = invert_motion(back_euler.double(), back_trans.double())
            return ((euler.double() + inv_euler) / 2).float(), ((trans.double() + inv_trans) / 2).float()

    def _prepare(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4:
            raise ValueError(f"PosePredictor: expected (B, C, H, W), got {tuple(x.shape)}")
        w, h = self.input_size
        if tuple(x.shape[-2:]) != (h, w):
            x = torch.stack([frame_tensor(f.cpu().numpy(), self.input_size, self.config.siamese) for f in x])
        return x.to(self.device, non_blocking=True)

    @torch.inference_mode()
    def relative_motions(self, seq, batch_size: int = 32, num_workers: int = 0,
                         on_attention: AttentionCallback | None = None, progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Every consecutive pair of ``seq`` -> (euler (N-1, 3), translation (N-1, 3)) float64."""
        from tqdm import tqdm

        pairwise = is_pair_sequence(seq)
        if pairwise == self.config.siamese:
            want = "a PairSequence (flow)" if not self.config.siamese else "a per-frame sequence"
            raise ValueError(f"PosePredictor: this {self.input_kind} net needs {want}")
        if len(seq) < 2:
            raise ValueError(f"PosePredictor: a sequence of {len(seq)} frames has no pair")
        data = PairDataset(seq, self.input_size) if pairwise else FrameDataset(seq, self.input_size)
        loader = DataLoader(data, batch_size=batch_size, shuffle=False, num_workers=num_workers,
                            pin_memory=self.device.type == "cuda")
        eulers, transes, prev, start = [], [], None, 0
        for x in tqdm(loader, desc="vo", disable=not progress or None, leave=False):
            with self.precision.autocast():
                z, att = self.net.encode(x.to(self.device, non_blocking=True), return_attention=True)
            if on_attention is not None and att is not None:
                for k in range(len(x)):
                    on_attention(start + k, x[k], att[k].float().cpu())
            if pairwise:
                with self.precision.autocast():
                    euler, trans = self.net.decode(z)
            else:
                codes = z if prev is None else torch.cat([prev, z])
                prev = z[-1:]
                if len(codes) < 2:
                    start += len(x)
                    continue
                with self.precision.autocast():
                    euler, trans = self._decode(codes[:-1], codes[1:])
            eulers.append(euler.double().cpu())
            transes.append(trans.double().cpu())
            start += len(x)
        return torch.cat(eulers).numpy(), torch.cat(transes).numpy()

    def run_sequence(self, seq, batch_size: int = 32, num_workers: int = 0,
                     on_attention: AttentionCallback | None = None, progress: bool = False) -> np.ndarray:
        """Trajectory of ``seq``: (N, 4, 4) float64 poses, the first the identity (Eq. 3 from R_11 = I, P_11 = 0)."""
        euler, trans = self.relative_motions(seq, batch_size, num_workers, on_attention, progress)
        return integrate_euler(euler, trans)

