"""Offline: classical yaws averaged with skip-pair (t-1 -> t+1) yaws over the drive (yaw-only least squares)."""
import sys, pickle, json, copy
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
import cv2
from advo.pipeline.classical.tracking import Tracker, to_gray
from advo.pipeline.classical.two_view import two_view, heading_angles, Step
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, apply_classical_fallback
from advo.vo.devkit import evaluate_sequence
from advo.vo.geometry import relative_poses, matrix_to_euler, euler_to_matrix

class IdTracker(Tracker):
    """Tracker with track ids: step -> (ids of p1, p0, p1)."""
    def __init__(self, conf):
        super().__init__(conf); self.ids = np.empty(0, int); self.next_id = 0
    def step(self, gray):
        c = self.conf
        if self.prev is None or len(self.points) == 0:
            p0 = p1 = np.empty((0, 2), np.float32); kept_ids = np.empty(0, int)
        else:
            ok, fwd = self._follow(gray)  # the library tracker's own forward-backward step
            p0, p1, kept_ids = self.points[ok], fwd[ok], self.ids[ok]
        keep, ids = p1, kept_ids
        if len(keep) < c.min_tracks:
            new = self._detect(gray, keep)
            keep = np.concatenate([keep, new]); ids = np.concatenate([ids, np.arange(self.next_id, self.next_id + len(new))])
            self.next_id += len(new)
        self.prev, self.points, self.ids = gray, keep.astype(np.float32), ids
        return kept_ids, p0, p1

def yaw_of(R):  # camera frame: rotation about y
    return float(matrix_to_euler(R[None])[0, 1])

def steps_with_skips(images, K, conf):
    tr = IdTracker(conf.tracker); frames = []  # per frame: dict id -> point
    steps, skips = [], []
    last = Step(np.eye(3), np.zeros(3), "static")
    for i in range(len(images)):
        g = to_gray(np.asarray(images[i]), conf.tracker.max_width)
        ids, p0, p1 = tr.step(g)
        frames.append(dict(zip(tr.ids.tolist(), tr.points.copy())))
        if i == 0:
            continue
        st = two_view(p0, p1, K, conf, heading_angles(last.t) if last.status == "ok" else (0.0, 0.0))
        if st is None:
            st = Step(last.R, last.t, "failed")
        else:
            last = st
        steps.append(st)
        if i >= 2:  # skip pair (i-2, i): tracks alive in i-2, i-1, i
            common = [k for k in ids.tolist() if k in frames[i - 2]]
            q0 = np.array([frames[i - 2][k] for k in common], np.float32).reshape(-1, 2)
            q2 = np.array([frames[i][k] for k in common], np.float32).reshape(-1, 2)
            prior = heading_angles(steps[-2].t) if steps[-2].status == "ok" else (0.0, 0.0)
            sk = two_view(q0, q2, K, conf, prior) if len(q0) >= 20 else None
            skips.append(sk)
        frames[i - 2] = frames[i - 2] if i < 2 else frames[i - 2]
        if i >= 3:
            frames[i - 3] = None  # free
    return steps, skips

def averaged(steps, skips, lam=1.0):
    n = len(steps)
    y = np.array([yaw_of(s.R) for s in steps]); okd = np.array([s.status == "ok" for s in steps], float)
    A = np.diag(okd + 1e-9); rhs = okd * y
    for k, sk in enumerate(skips):  # skip k covers pairs k, k+1
        if sk is None or sk.status != "ok":
            continue
        s = yaw_of(sk.R)
        A[k, k] += lam; A[k + 1, k + 1] += lam; A[k, k + 1] += lam; A[k + 1, k] += lam
        rhs[k] += lam * s; rhs[k + 1] += lam * s
    x = np.linalg.solve(A, rhs)
    out = []
    for s, xk, yk in zip(steps, x, y):
        s2 = copy.copy(s)
        if s.status == "ok":
            s2.R = s.R @ euler_to_matrix(np.array([[0.0, xk - yk, 0.0]]))[0]
        out.append(s2)
    return out

W = Path("bench-out/shipped"); B = 0.532331857840868
SPL = {"val": ("world-val", "val-lenblend", ["40", "41", "42", "43"]), "hard": ("world-hard", "hard-lenblend", ["44", "45", "46", "47"]),
       "val-s1": ("world-val-s1", "val-lenblend-s1", ["40", "41", "42", "43"]), "hard-s1": ("world-hard-s1", "hard-lenblend-s1", ["44", "45", "46", "47"])}
res, yaw_rmse = {}, {}
for split, (world, label, names) in SPL.items():
    for name in names:
        seq = open_input(str(W / world), seq=name, baseline=B)
        disp = DisparityCache(next((W / label / "runs" / name / "cache").iterdir())).sequence(name, cam=2)
        raw, _, _ = pickle.loads(Path(f"bench-out/probe/cov_{split}_{name}.pkl").read_bytes())
        steps, skips = steps_with_skips(CameraImages(seq, 2), seq.calib.K(2), FALLBACK_CLASSICAL)
        avg = averaged(steps, skips)
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        yg = matrix_to_euler(relative_poses(gt)[:, :3, :3])[:, 1]  # cam0 ~ cam2 rotations
        for v, st in (("direct (default)", steps), ("skip-averaged", avg)):
            p = apply_classical_fallback(seq, 2, raw, disp, B, RotationFallbackConfig(), st)[0]
            res.setdefault(v, {}).setdefault(split, {})[name] = evaluate_sequence(gt, p).t_err_pct
            yc = np.array([yaw_of(s.R) for s in st]); ok = np.array([s.status == "ok" for s in st])
            yaw_rmse.setdefault(v, {}).setdefault(split, []).append(float(np.degrees(np.sqrt(np.mean((yc[ok] - yg[ok]) ** 2)))))
        print(split, name, {v: round(res[v][split][name], 2) for v in res}, {v: round(yaw_rmse[v][split][-1], 3) for v in yaw_rmse}, flush=True)
for v, d in res.items():
    print(v, {s: round(float(np.mean(list(x.values()))), 3) for s, x in d.items()}, {s: round(float(np.mean(x)), 3) for s, x in yaw_rmse[v].items()})
json.dump({"t_err_pct": res, "yaw_rmse_deg": yaw_rmse}, open("bench-out/probe/skip_probe.json", "w"), indent=1)
