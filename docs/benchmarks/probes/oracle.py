import sys, pickle
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.stages.run import apply_classical_fallback
from advo.vo.devkit import evaluate_sequence
from advo.vo.geometry import relative_poses, integrate
W = Path("bench-out/shipped"); P = Path("bench-out/probe")
SPLITS = {"val": ("world-val", "val-blend-fast", ["40", "41", "42", "43"]),
          "hard": ("world-hard", "hard-blend-fast", ["44", "45", "46", "47"])}
def chain(R, t): return integrate(R, t)
OUT = {}
for split, (world, label, names) in SPLITS.items():
    rows = {}
    for name in names:
        seq = open_input(str(W / world), seq=name, baseline=0.532331857840868)
        disp = DisparityCache(next((W / label / "runs" / name / "cache").iterdir())).sequence(name, cam=2)
        raw, steps = pickle.loads((P / f"{name}.pkl").read_bytes())
        est = apply_classical_fallback(seq, 2, raw, disp, 0.532331857840868, RotationFallbackConfig(length_blend=0.0), steps)[0]
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        me, mg = relative_poses(est), relative_poses(gt)
        Re, te, Rg, tg = me[:, :3, :3], me[:, :3, 3], mg[:, :3, :3], mg[:, :3, 3]
        le, lg = np.linalg.norm(te, axis=1, keepdims=True), np.linalg.norm(tg, axis=1, keepdims=True)
        ue, ug = te / np.maximum(le, 1e-12), tg / np.maximum(lg, 1e-12)
        v = {"ours": est, "true t": chain(Re, tg), "true length": chain(Re, ue * lg), "true dir": chain(Re, ug * le),
             "true R": chain(Rg, te)}
        for k, p in v.items():
            rows.setdefault(k, []).append(evaluate_sequence(gt, p).t_err_pct)
        print(name, "len ratio median", float(np.median(le / np.maximum(lg, 1e-9))), "lateral/forward angle err deg median",
              float(np.degrees(np.median(np.arccos(np.clip((ue * ug).sum(1), -1, 1))))), flush=True)
    print("##", split); [print(f"{k:12s} mean {np.mean(x):.3f}", np.round(x, 2)) for k, x in rows.items()]
    OUT[split] = {k: {"per_window": dict(zip(names, map(float, x))), "mean": float(np.mean(x))} for k, x in rows.items()}
import json; json.dump(OUT, open("bench-out/probe/oracle.json", "w"), indent=1)
