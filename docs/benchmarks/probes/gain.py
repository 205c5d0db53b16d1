"""Diagnostic: the classical tracker's yaw gain in turns under tracker settings (window(s) of a rendered world)."""
import sys, dataclasses
from pathlib import Path
import numpy as np
from advo.pipeline.classical.odometry import estimate_steps, to_cam0
from advo.pipeline.data.inputs import open_input
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL
from advo.vo.geometry import relative_poses, to_homogeneous, matrix_to_euler

world, seqs = sys.argv[1], sys.argv[2].split(",")
variants = {"default": FALLBACK_CLASSICAL}
for kv in sys.argv[3:]:
    k, v = kv.split("=")
    variants[kv] = dataclasses.replace(FALLBACK_CLASSICAL, **{k: type(getattr(FALLBACK_CLASSICAL, k))(v)})
for name in seqs:
    seq = open_input(world, seq=name)
    cam = 2
    imgs = CameraImages(seq, cam)
    frames = [imgs[i] for i in range(len(imgs))]
    gt = relative_poses(np.linalg.inv(seq.poses[0]) @ seq.poses)
    yg = np.degrees(matrix_to_euler(gt[:, :3, :3])[:, 1])
    turn = np.abs(yg) > 0.3
    for label, conf in variants.items():
        steps = estimate_steps(frames, seq.calib.K(cam), conf, progress=False)
        ok = np.array([s.status == "ok" for s in steps])
        m = to_homogeneous(np.stack([s.R for s in steps]), np.stack([s.t for s in steps]))
        y = np.degrees(matrix_to_euler(m[:, :3, :3])[:, 1])
        gain = (y[turn & ok] * yg[turn & ok]).sum() / (yg[turn & ok] ** 2).sum()
        e = (y - yg)[ok]
        print(f"{name} {label:28s} gain {gain:.4f} | bias {e.mean():+.4f} | rmse {np.sqrt((e**2).mean()):.4f} | cum {e.sum():+.2f}", flush=True)
