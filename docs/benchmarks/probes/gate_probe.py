"""Offline: advo run's fallback variants on stored caches (the exact run.py code path), val + hard windows."""
import sys, json, pickle, time
from dataclasses import replace
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.classical.odometry import estimate_steps
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, apply_classical_fallback
from advo.vo.inference import PosePredictor
from advo.vo.devkit import evaluate_sequence
from advo.vo.pose_io import read_kitti_poses

W = Path("bench-out/shipped"); P = Path("bench-out/probe")
SPLITS = {"val": ("world-val", "val-blend-fast", ["40", "41", "42", "43"]),
          "hard": ("world-hard", "hard-blend-fast", ["44", "45", "46", "47"])}
base = RotationFallbackConfig(length_blend=0.0)  # the rotation blend alone: the default before the length blend
VARIANTS = {"default": base, "direction": replace(base, translation="direction"),
            "classical": replace(base, translation="classical")}
for c in (0.25, 0.5, 1.0, 2.0):
    VARIANTS[f"cap{c}"] = replace(base, blend_cap_deg=c)
predictor = None
res = {}
for split, (world, label, names) in SPLITS.items():
    for name in names:
        run = W / label / "runs" / name
        seq = open_input(str(W / world), seq=name, baseline=0.532331857840868)
        cam = 2
        cache = DisparityCache(next((run / "cache").iterdir()))
        disp = cache.sequence(name, cam=cam)
        f = P / f"{name}.pkl"
        if f.exists():
            raw, steps = pickle.loads(f.read_bytes())
        else:
            if predictor is None:
                predictor = PosePredictor.from_checkpoint("pipeline/weights/vo.pt", device="cpu", precision="fp32")
            t0 = time.perf_counter()
            raw = predictor.run_sequence(disp, batch_size=16)
            steps = estimate_steps(CameraImages(seq, cam), seq.calib.K(cam), FALLBACK_CLASSICAL, progress=False)
            f.write_bytes(pickle.dumps((raw, steps)))
            print(name, "computed", round(time.perf_counter() - t0, 1), "s", flush=True)
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        stored = read_kitti_poses(run / "trajectory.txt")
        for v, conf in VARIANTS.items():
            poses, g, b, _ = apply_classical_fallback(seq, cam, raw, disp, 0.532331857840868, conf, steps)
            if v == "default":
                print(name, "default vs stored max |dT|", float(np.abs(poses - stored).max()))
            res.setdefault(split, {}).setdefault(v, {})[name] = (evaluate_sequence(gt, poses).t_err_pct, g, b)
for split in res:
    print(f"## {split}")
    for v, d in res[split].items():
        print(f"{v:10s} mean {np.mean([x[0] for x in d.values()]):.3f}  ", "  ".join(f"{k}:{x[0]:.2f}({x[2]})" for k, x in d.items()))
json.dump(res, open(P / "gate_probe.json", "w"), indent=1)
