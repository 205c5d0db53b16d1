"""Diagnostic: two_view on perfect tracks (exact depth + GT poses) -> is the yaw gain 1?"""
import sys
import cv2, numpy as np
from advo.pipeline.data.inputs import open_input
from advo.pipeline.stages.run import FALLBACK_CLASSICAL
from advo.pipeline.classical.two_view import two_view, heading_angles
import dataclasses
from advo.vo.geometry import relative_poses, matrix_to_euler

world, name = sys.argv[1], sys.argv[2]
noise = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
seq = open_input(world, seq=name)
K = seq.calib.K(2); T20 = seq.calib.T_cam_cam0(2)
gt0 = np.linalg.inv(seq.poses[0]) @ seq.poses
rel0 = relative_poses(gt0)
rng = np.random.default_rng(0)
H, W = 192, 640
ys, xs = np.mgrid[4:H-4:6, 4:W-4:6]
prior_deg = float(sys.argv[4]) if len(sys.argv) > 4 else FALLBACK_CLASSICAL.forward_prior_deg
conf = dataclasses.replace(FALLBACK_CLASSICAL, forward_prior_deg=prior_deg)
yg, yc = [], []
last = None
for i in range(0, 299):
    d = cv2.imread(f"{world}/sequences/{name}/depth_2/{i:06d}.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0
    z = d[ys, xs].ravel(); u = xs.ravel().astype(float); v = ys.ravel().astype(float)
    keep = (z > 0.5) & (z < 60)
    z, u, v = z[keep], u[keep], v[keep]
    pts = z * (np.linalg.inv(K) @ np.vstack([u, v, np.ones_like(u)]))
    M2 = T20 @ rel0[i] @ np.linalg.inv(T20)  # camera-2 motion i -> i+1 (pose of i+1 in i)
    X1 = np.linalg.inv(M2) @ np.vstack([pts, np.ones(len(u))])
    p1 = (K @ X1[:3]); p1 = (p1[:2] / p1[2]).T
    p0 = np.vstack([u, v]).T
    inb = (X1[2] > 0.5) & (p1[:, 0] > 0) & (p1[:, 0] < W) & (p1[:, 1] > 0) & (p1[:, 1] < H)
    p0, p1 = p0[inb], p1[inb]
    if len(p0) > 1500:
        sel = rng.choice(len(p0), 1500, replace=False); p0, p1 = p0[sel], p1[sel]
    p1 = p1 + rng.normal(0, noise, p1.shape) if noise else p1
    s = two_view(p0.astype(np.float64), p1.astype(np.float64), K, conf, heading_angles(last.t) if last is not None else (0.0, 0.0))
    if s is None or s.status != "ok":
        continue
    last = s
    yg.append(np.degrees(matrix_to_euler(M2[None, :3, :3])[0, 1])); yc.append(np.degrees(matrix_to_euler(s.R[None])[0, 1]))
yg, yc = np.array(yg), np.array(yc)
turn = np.abs(yg) > 0.3
print(name, "noise", noise, "prior", prior_deg, "pairs", len(yg), "gain %.4f" % ((yc[turn] * yg[turn]).sum() / (yg[turn] ** 2).sum()), "rmse %.4f" % np.sqrt(((yc - yg) ** 2).mean()), "cum %+.2f" % (yc - yg).sum())
