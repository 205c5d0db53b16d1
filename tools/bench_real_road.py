#!/usr/bin/env python3
"""The depth net on real KITTI frames: its depth of the road ahead against the flat road at the camera's height.

    .venv/bin/python tools/bench_real_road.py [--depth-ckpt D [D ...]] [--json OUT]

The six real frames of `../shared/kitti/real` (camera 0 of odometry 00, grey, 1241x376) have no depth ground
truth, but their road ahead does: KITTI's camera 0 rides 1.65 m over a street that is flat over its first 40 m,
so a road pixel at row ``y`` lies ``Z = fx * 1.65 / (y - cy)`` ahead. The road: the pixels within 1.5 m of the
optical axis sideways at that distance (``|x - cx| <= (1.5 / 1.65) (y - cy)``), below the horizon row. Per band
of Z (5-10, 10-20, 20-40 m), the median of predicted / flat-road depth over those pixels of all six frames: 1 is
right, below 1 too near (the way a net that learnt one world reads a scene it never saw). An assumption, not a
measurement: a level camera (a pitch of 0.1 degree moves the 40 m row by 1.3 px, 4 % of its depth) and a flat
street; it compares nets, it does not score one against KITTI's own numbers. Metric depth is read as `advo run`
reads it: the input's fx/W times the net's training baseline over its disparity (`advo.depth.rig`).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "kitti" / "real"
CAMERA_HEIGHT = 1.65  # KITTI's camera 0 over the road (its setup's documented mounting height)
HALF_WIDTH = 1.5  # metres either side of the optical axis that count as the road ahead
BANDS = ((5.0, 10.0), (10.0, 20.0), (20.0, 40.0))


def road_ratios(depth: np.ndarray, fx: float, cx: float, cy: float) -> dict[str, np.ndarray]:
    """Predicted / flat-road depth of the road pixels of one frame, by band. depth: (H, W) metres."""
    h, w = depth.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    below = y - cy
    flat = np.where(below > 0.5, fx * CAMERA_HEIGHT / np.maximum(below, 0.5), np.inf)
    road = (below > 0.5) & (np.abs(x - cx) <= HALF_WIDTH / CAMERA_HEIGHT * below)
    bands = {f"{lo:g}-{hi:g} m": road & (flat >= lo) & (flat < hi) for lo, hi in BANDS}
    return {band: depth[mask] / flat[mask] for band, mask in bands.items()}


def measure(ckpt: str) -> dict[str, float]:
    """{band: median predicted / flat-road depth} of one depth checkpoint over the six real frames."""
    import torch.nn.functional as F

    from advo.depth.inference import DisparityPredictor
    from advo.depth.rig import disparity_to_depth
    from advo.pipeline.cache.frames import prepare_image
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(REAL, "00")
    fx, cx, cy = (float(seq.calib.P[0][i]) for i in ((0, 0), (0, 2), (1, 2)))  # camera 0
    predictor = DisparityPredictor.from_checkpoint(ckpt, "cpu", precision="fp32")
    ratios: dict[str, list] = {}
    for i in range(len(seq)):
        frame = seq.image(i, cam=0)  # (H, W, 3): the grey camera's frame in three equal channels, as advo run reads it
        disp = predictor.predict(prepare_image(frame, predictor.input_size)[None])
        disp = F.interpolate(disp, size=frame.shape[:2], mode="bilinear", align_corners=False)
        depth = disparity_to_depth(disp[0, 0].numpy(), fx / frame.shape[1], predictor.meta["baseline_m"])
        for band, r in road_ratios(depth, fx, cx, cy).items():
            ratios.setdefault(band, []).append(r)
    return {band: round(float(np.median(np.concatenate(r))), 3) for band, r in ratios.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--depth-ckpt", nargs="+", default=[str(REPO / "pipeline" / "weights" / "depth.pt")],
                   help="depth checkpoints to compare (default: the shipped one)")
    p.add_argument("--json", help="also write the numbers here")
    args = p.parse_args(argv)
    if not (REAL / "sequences" / "00").is_dir():
        print(f"error: {REAL}: no real KITTI frames (shared/kitti/real)", file=sys.stderr)
        return 2
    rows = {ckpt: measure(ckpt) for ckpt in args.depth_ckpt}
    bands = [f"{lo:g}-{hi:g} m" for lo, hi in BANDS]
    print("| depth net | " + " | ".join(bands) + " |\n| --- |" + " --- |" * len(bands))
    for ckpt, row in rows.items():
        print(f"| {ckpt} | " + " | ".join(f"{row[b]:.3f}" for b in bands) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
