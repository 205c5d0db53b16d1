import sys, pickle
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.classical.scale import step_scale
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, apply_classical_fallback, _DepthMaps
from advo.vo.devkit import evaluate_sequence
from advo.vo.geometry import relative_poses, integrate
def median_filter(x, size, mode=None):
    h = size // 2; xp = np.pad(x, h, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(xp, size), axis=1)
W = Path("bench-out/shipped"); P = Path("bench-out/probe")
SPLITS = {"val": ("world-val", "val-blend-fast", ["40", "41", "42", "43"]),
          "hard": ("world-hard", "hard-blend-fast", ["44", "45", "46", "47"])}
B = 0.532331857840868
OUT = {}
for split, (world, label, names) in SPLITS.items():
    rows = {}
    for name in names:
        seq = open_input(str(W / world), seq=name, baseline=B)
        disp = DisparityCache(next((W / label / "runs" / name / "cache").iterdir())).sequence(name, cam=2)
        raw, steps = pickle.loads((P / f"{name}.pkl").read_bytes())
        est = apply_classical_fallback(seq, 2, raw, disp, B, RotationFallbackConfig(length_blend=0.0), steps)[0]
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        me, mg = relative_poses(est), relative_poses(gt)
        Re, te = me[:, :3, :3], me[:, :3, 3]
        le = np.linalg.norm(te, axis=1); lg = np.linalg.norm(mg[:, :3, 3], axis=1)
        u = te / np.maximum(le, 1e-12)[:, None]
        depths = _DepthMaps(disp, 0, len(disp), seq.calib.fx_over_width(2), B)
        lc = np.array([step_scale(s, depths[k], seq.calib.image_size(2), FALLBACK_CLASSICAL) if s.status == "ok" else None
                       for k, s in enumerate(steps)], dtype=object)
        have = np.array([x is not None for x in lc]); lcf = np.where(have, [x if x is not None else 0 for x in lc], le).astype(float)
        e_a, e_c = le - lg, lcf - lg
        print(name, f"have {have.sum()}  rmse advo {np.sqrt(np.mean(e_a[have]**2)):.4f} classical {np.sqrt(np.mean(e_c[have]**2)):.4f}"
              f" corr {np.corrcoef(e_a[have], e_c[have])[0,1]:.2f}  bias advo {np.mean(e_a):.4f} cl {np.mean(e_c[have]):.4f}", flush=True)
        v = {"default": est}
        for w in (0.25, 0.5, 0.75, 1.0):
            v[f"lenblend{w}"] = integrate(Re, u * ((1 - w) * le + w * lcf)[:, None])
        for k in (3, 5):
            v[f"median{k}"] = integrate(Re, u * median_filter(le, size=k, mode="nearest")[:, None])
        for k, p in v.items():
            rows.setdefault(k, []).append(evaluate_sequence(gt, p).t_err_pct)
    print("##", split); [print(f"{k:12s} mean {np.mean(x):.3f}", np.round(x, 2)) for k, x in rows.items()]
    OUT[split] = {k: {"per_window": dict(zip(names, map(float, x))), "mean": float(np.mean(x))} for k, x in rows.items()}
import json; json.dump(OUT, open("bench-out/probe/lengths.json", "w"), indent=1)
