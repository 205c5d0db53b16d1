"""``advo depth predict``: the disparity network over any ``--input`` (`advo.pipeline.data.inputs`).

`main(DepthPredictConfig)`: per frame ``disparity/STEM.npy`` (float32 PIXELS at the input resolution),
``preview/STEM.png`` (coloured) and, when the calibration is known, ``depth/STEM.npy`` (float32 metres,
depth = fx * baseline / disparity), then ``summary.json`` and ``config.yaml``.

Baseline of depth = fx * baseline / disparity: `advo.depth.rig.choose_baseline`: ``baseline`` when given, else
the training rig's (stored in the checkpoint: the network's disparities are those that rig would see),
else the input's calib (the camera and its stereo partner, `advo.depth.rig.stereo_partner`).
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from advo.depth.engine.atomic import atomic_open, atomic_write_text
from advo.depth.engine.config import save_config
from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.depth.rig import choose_baseline, disparity_to_depth, training_rig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DepthPredictConfig:
    ckpt: str = ""
    input: str = ""  # a KITTI sequence / raw drive folder, an odometry root (+ seq), a folder of images, one image or a video
    out: str = ""
    seq: str | None = None  # sequence name under an odometry / raw root
    cam: int | None = None  # camera of a sequence; default 2, or 0 where only the grey cameras exist
    calib: str | None = None  # KITTI calib.txt for plain images (needed for depth/)
    baseline: float | None = None  # metres; see the module docstring
    batch_size: int = 4
    post_process: bool = True
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision); saved resolved
    max_frames: int | None = None
    previews: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, {"batch_size": ">=1", "max_frames": ">=1", "baseline": ">0"})


@dataclass
class FrameSource:
    """Frames to predict: names, a loader, and (fx / W, baseline) where a calibration is known."""

    names: list[str]
    load: callable  # index -> (H, W, 3) uint8 RGB
    fx_over_width: float | None
    baseline_m: float | None
    description: str


def open_frames(conf: DepthPredictConfig) -> FrameSource:
    """Resolve ``conf.input`` with `advo.pipeline.data.inputs.open_input` (a video is decoded into ``OUT/frames/``)."""
    from advo.pipeline.data.inputs import open_input

    seq = open_input(conf.input, seq=conf.seq, calib_file=conf.calib, work_dir=conf.out, max_frames=conf.max_frames,
                     need_calib=False)
    cam = seq.camera(conf.cam)
    count = len(seq)  # open_input kept at most max_frames
    names = [seq.image_path(i, cam).stem for i in range(count)]
    calibrated = cam in seq.calib.P  # images without --calib have no camera: disparity only
    fx_w = seq.calib.fx_over_width(cam) if calibrated else None
    baseline = seq.calib.stereo_baseline(cam) if calibrated else None
    what = (f"{count} image(s) in {Path(conf.input)}" if seq.layout == "images"
            else f"sequence {seq.name} camera {cam} ({count} frames)")
    return FrameSource(names, lambda i: seq.image(i, cam), fx_w, baseline, what)


def predict_batches(predictor, load, count: int, batch_size: int) -> Iterator[tuple[int, list[np.ndarray], np.ndarray]]:
    """Yield (first index, images, disparity fraction at each image's size (B, H, W)) per batch."""
    import torch
    import torch.nn.functional as F

    for start in range(0, count, batch_size):
        images = [load(i) for i in range(start, min(start + batch_size, count))]
        shapes = {im.shape for im in images}
        if len(shapes) > 1:
            raise InputError(f"frames {start}..{start + len(images) - 1} differ in size {sorted(shapes)}: predict them separately")
        batch = torch.from_numpy(np.stack(images).transpose(0, 3, 1, 2).copy()).float().div_(255.0)
        disp = predictor.predict(batch)
        height, width = images[0].shape[:2]
        disp = F.interpolate(disp, size=(height, width), mode="bilinear", align_corners=False)
        yield start, images, disp[:, 0].cpu().numpy()


def colourise(disp: np.ndarray) -> np.ndarray:
    """(H, W) disparity -> (H, W, 3) uint8 RGB, magma scaled to the 95th percentile (as Monodepth's previews)."""
    from matplotlib import colormaps

    vmax = float(np.percentile(disp, 95)) or 1.0
    return (colormaps["magma"](np.clip(disp / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)


def save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_open(path, "wb") as handle:
        np.save(handle, array)


def save_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    with atomic_open(path, "wb") as handle:
        handle.write(data.tobytes())


def main(conf: DepthPredictConfig) -> Path:
    """Write disparity (pixels), previews and depth for every frame; returns the output folder."""
    from tqdm import tqdm

    from advo.depth.inference import DisparityPredictor
    from advo.pipeline.cache.calibration import quantize_on_checkpoint_ranges

    if not conf.out:
        raise InputError("--out: no output folder given")
    predictor = DisparityPredictor.from_checkpoint(conf.ckpt, device=conf.device, post_process=conf.post_process,
                                                   precision=conf.precision)
    quantize_on_checkpoint_ranges(predictor)  # int8: the converted net from the user's store, not traced again
    conf = replace(conf, precision=predictor.precision.name)  # the config saved below records what ran
    frames = open_frames(conf)
    baseline, baseline_source = choose_baseline(conf.baseline, training_rig(predictor.meta), frames.baseline_m)
    out = Path(conf.out)
    stats = []
    with tqdm(total=len(frames.names), desc="depth predict", disable=None) as bar:
        for start, images, disp_frac in predict_batches(predictor, frames.load, len(frames.names), conf.batch_size):
            for k, frac in enumerate(disp_frac):
                name = frames.names[start + k]
                disp_px = (frac * frac.shape[1]).astype(np.float32)
                save_npy(out / "disparity" / f"{name}.npy", disp_px)
                if conf.previews:
                    save_png(out / "preview" / f"{name}.png", colourise(disp_px))
                if frames.fx_over_width is not None and baseline is not None:
                    save_npy(out / "depth" / f"{name}.npy", disparity_to_depth(frac, frames.fx_over_width, baseline, invalid=np.inf))
                stats.append((float(disp_px.min()), float(np.median(disp_px)), float(disp_px.max())))
            bar.update(len(images))
    summary = {"input": frames.description, "frames": len(stats), "checkpoint": str(conf.ckpt),
               "network_input_size": list(predictor.input_size), "disparity_units": "pixels at input resolution",
               "disparity_px": {"min": min(s[0] for s in stats), "median": float(np.median([s[1] for s in stats])),
                                "max": max(s[2] for s in stats)},
               "depth": None if baseline is None or frames.fx_over_width is None else
               {"fx_over_width": frames.fx_over_width, "baseline_m": baseline, "baseline_from": baseline_source}}
    save_config(conf, out / "config.yaml")  # last, with the summary: a failed run rewrites neither
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    log.info("wrote %d disparity maps to %s (disparity %.1f..%.1f px)", len(stats), out,
             summary["disparity_px"]["min"], summary["disparity_px"]["max"])
    return out
