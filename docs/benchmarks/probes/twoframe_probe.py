"""Offline: the metric step length from both frames' cached depth (frame t at p0, frame t+1 at p1) instead of t's only."""
import sys, pickle, json
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
import cv2
import advo.pipeline.classical.two_view as tv
import advo.pipeline.classical.odometry as od
import advo.pipeline.stages.run as runmod
from advo.pipeline.classical.scale import sample_depth
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.classical.odometry import estimate_steps
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, apply_classical_fallback
from advo.vo.devkit import evaluate_sequence

orig_two_view = tv.two_view
def two_view_both(p0, p1, K, conf, prior_heading=(0.0, 0.0)):
    step = orig_two_view(p0, p1, K, conf, prior_heading)
    if step is None or step.status != "ok":
        return step
    # the same points in frame t+1: match the kept pixels of frame t back to their tracks
    R, t = step.R.T, -step.R.T @ step.t  # frame t -> t+1
    idx = {tuple(np.round(q, 6)): j for j, q in enumerate(np.asarray(p0, np.float64))}
    js = np.array([idx[tuple(np.round(q, 6))] for q in step.pixels], dtype=int)
    Ki = np.linalg.inv(K)
    rays = np.c_[step.pixels, np.ones(len(step.pixels))] @ Ki.T
    X = rays * step.depths[:, None]
    X1 = X @ R.T + t
    step.pixels1, step.depths1 = np.asarray(p1, np.float64)[js], X1[:, 2]
    return step
od.two_view = two_view_both

def metric_both(unit_steps, pairs, depths, image_size, T_cam_cam0):
    conf = FALLBACK_CLASSICAL
    out = {}
    for k in pairs:
        s = unit_steps[int(k)]
        if s.status != "ok" or len(s.pixels) == 0:
            continue
        r = []
        for pix, z, D in ((s.pixels, s.depths, depths[int(k)]), (s.pixels1, s.depths1, depths[int(k) + 1])):
            d = sample_depth(D, pix, image_size, conf.max_depth_spread)
            ok = (d >= conf.min_depth) & (d <= conf.max_depth) & (z > 0)
            if ok.sum() >= conf.min_scale_points:
                r.append(d[ok] / z[ok])
        if r:
            out[int(k)] = runmod._cam0_motion(s, float(np.median(np.concatenate(r))), T_cam_cam0)
    return out
orig_metric = runmod._metric_motions

W = Path("bench-out/shipped"); B = 0.532331857840868
SPL = {"val": ("world-val", "val-lenblend", ["40", "41", "42", "43"]), "hard": ("world-hard", "hard-lenblend", ["44", "45", "46", "47"]),
       "val-s1": ("world-val-s1", "val-lenblend-s1", ["40", "41", "42", "43"]), "hard-s1": ("world-hard-s1", "hard-lenblend-s1", ["44", "45", "46", "47"])}
res = {}
for split, (world, label, names) in SPL.items():
    for name in names:
        seq = open_input(str(W / world), seq=name, baseline=B)
        disp = DisparityCache(next((W / label / "runs" / name / "cache").iterdir())).sequence(name, cam=2)
        raw, _, _ = pickle.loads(Path(f"bench-out/probe/cov_{split}_{name}.pkl").read_bytes())
        steps = estimate_steps(CameraImages(seq, 2), seq.calib.K(2), FALLBACK_CLASSICAL, progress=False)
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        for v, fn in (("frame t (default)", orig_metric), ("frames t and t+1", metric_both)):
            runmod._metric_motions = fn
            p = apply_classical_fallback(seq, 2, raw, disp, B, RotationFallbackConfig(), steps)[0]
            res.setdefault(v, {}).setdefault(split, {})[name] = evaluate_sequence(gt, p).t_err_pct
        runmod._metric_motions = orig_metric
        print(split, name, {v: round(res[v][split][name], 2) for v in res}, flush=True)
for v, d in res.items():
    print(v, {s: round(float(np.mean(list(x.values()))), 3) for s, x in d.items()})
json.dump(res, open("bench-out/probe/twoframe_probe.json", "w"), indent=1)
