"""Diagnostic: LK track residuals against the exact flow (depth + GT), per pair."""
import sys
import cv2, numpy as np
from advo.pipeline.data.inputs import open_input
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.classical.tracking import tracked_pairs
from advo.pipeline.stages.run import FALLBACK_CLASSICAL
from advo.vo.geometry import relative_poses, matrix_to_euler

world, name = sys.argv[1], sys.argv[2]
seq = open_input(world, seq=name)
K = seq.calib.K(2); T20 = seq.calib.T_cam_cam0(2); Ki = np.linalg.inv(K)
rel0 = relative_poses(np.linalg.inv(seq.poses[0]) @ seq.poses)
rows = []
for i, p0, p1, Kt, small, full in tracked_pairs(CameraImages(seq, 2), K, FALLBACK_CLASSICAL.tracker):
    if len(p0) == 0: continue
    d = cv2.imread(f"{world}/sequences/{name}/depth_2/{i-1:06d}.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0
    # depth at the track: nearest pixel centre, and only where the 3x3 neighbourhood is smooth
    u, v = np.rint(p0[:, 0]).astype(int), np.rint(p0[:, 1]).astype(int)
    z = d[v, u]
    nb = np.stack([d[np.clip(v+dy,0,d.shape[0]-1), np.clip(u+dx,0,d.shape[1]-1)] for dy in (-1,0,1) for dx in (-1,0,1)])
    smooth = (z > 0) & (np.abs(nb - z).max(0) < 0.02 * z)
    M2 = T20 @ rel0[i-1] @ np.linalg.inv(T20)
    X = z * (Ki @ np.vstack([p0[:, 0], p0[:, 1], np.ones(len(p0))]))
    X1 = np.linalg.inv(M2) @ np.vstack([X, np.ones(len(p0))])
    q = K @ X1[:3]; q = (q[:2] / q[2]).T
    r = p1 - q
    yaw = np.degrees(matrix_to_euler(M2[None, :3, :3])[0, 1])
    s = smooth
    flow = np.linalg.norm(q - p0, axis=1)
    rows.append((i, yaw, s.sum(), np.median(r[s, 0]), np.median(r[s, 1]), np.median(np.abs(r[s, 0])), np.median(flow[s]),
                 np.median(((q - p0)[s, 0]))))
rows = np.array(rows)
turn = np.abs(rows[:, 1]) > 0.3
print("pairs", len(rows), "median |res x| px %.3f" % np.median(rows[:, 5]), "median res x px (all) %+.3f" % np.median(rows[:, 3]))
# relation: median x residual vs median true x flow in turns
A = rows[turn]
print("turn pairs", len(A), "corr(res_x, flow_x) %.2f" % np.corrcoef(A[:, 3], A[:, 7])[0, 1], "slope res_x/flow_x %.4f" % ((A[:, 3] * A[:, 7]).sum() / (A[:, 7] ** 2).sum()))
for r in A[::10]:
    print("  pair %d yaw %+.2f n %d res x %+.3f y %+.3f |x| %.3f flow %.2f flow_x %+.2f" % tuple(r))

# --- second part: two_view on the same tracked points with the real, exact and noisy-exact end points
import dataclasses
from advo.pipeline.classical.two_view import two_view, heading_angles
rng = np.random.default_rng(0)
res = {}
for prior in (1.0, 0.0):
    conf = dataclasses.replace(FALLBACK_CLASSICAL, forward_prior_deg=prior)
    last = {k: None for k in ("real", "exact", "noisy", "real-all")}
    out = {k: [] for k in last}
    for i, p0, p1, Kt, small, full in tracked_pairs(CameraImages(seq, 2), K, FALLBACK_CLASSICAL.tracker):
        d = cv2.imread(f"{world}/sequences/{name}/depth_2/{i-1:06d}.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0
        u, v = np.rint(p0[:, 0]).astype(int), np.rint(p0[:, 1]).astype(int)
        z = d[v, u]
        nb = np.stack([d[np.clip(v+dy,0,d.shape[0]-1), np.clip(u+dx,0,d.shape[1]-1)] for dy in (-1,0,1) for dx in (-1,0,1)])
        s = (z > 0) & (np.abs(nb - z).max(0) < 0.02 * z)
        M2 = T20 @ rel0[i-1] @ np.linalg.inv(T20)
        X = z * (Ki @ np.vstack([p0[:, 0], p0[:, 1], np.ones(len(p0))]))
        X1 = np.linalg.inv(M2) @ np.vstack([X, np.ones(len(p0))])
        q = K @ X1[:3]; q = (q[:2] / q[2]).T
        yaw = np.degrees(matrix_to_euler(M2[None, :3, :3])[0, 1])
        sets = {"real": (p0[s], p1[s]), "exact": (p0[s], q[s]), "noisy": (p0[s], q[s] + rng.normal(0, 0.3, q[s].shape)), "real-all": (p0, p1)}
        for k, (a, b) in sets.items():
            st = two_view(a.astype(np.float64), b.astype(np.float64), K, conf, heading_angles(last[k].t) if last[k] is not None else (0.0, 0.0))
            if st is None or st.status != "ok": continue
            last[k] = st
            out[k].append((yaw, np.degrees(matrix_to_euler(st.R[None])[0, 1])))
    for k, v in out.items():
        v = np.array(v); t = np.abs(v[:, 0]) > 0.3
        print(f"prior {prior} {k:9s} gain {(v[t,1]*v[t,0]).sum()/(v[t,0]**2).sum():.4f} rmse {np.sqrt(((v[:,1]-v[:,0])**2).mean()):.4f} cum {(v[:,1]-v[:,0]).sum():+.2f}", flush=True)
