"""Offline: per-pair rotation blend weight from the refinement's own yaw variance (inverse-variance fusion)."""
import sys, pickle, json
from pathlib import Path
import numpy as np
sys.path.insert(0, ".")
import advo.pipeline.classical.two_view as tv
from advo.pipeline.classical.least_squares import huber_slope, huber_weights
from advo.pipeline.data.inputs import open_input
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.fallback import RotationFallbackConfig, blend_rotations
from advo.pipeline.classical.odometry import estimate_steps
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, apply_classical_fallback
from advo.vo.inference import PosePredictor
from advo.vo.devkit import evaluate_sequence
from advo.vo.geometry import relative_poses, matrix_to_euler
import advo.pipeline.classical.fallback as fb

orig = tv.refine_forward
COV = []
def refine_cov(p0, p1, K, R, t, huber_px, prior_deg, prior_heading=(0.0, 0.0), iters=20):
    R2, t2 = orig(p0, p1, K, R, t, huber_px, prior_deg, prior_heading, iters)
    # covariance at the solution: rebuild x and the Jacobian as refine_forward does
    Ki = np.linalg.inv(K); x0 = np.c_[p0, np.ones(len(p0))] @ Ki.T; x1 = np.c_[p1, np.ones(len(p1))] @ Ki.T
    T_ji = -R2.T @ t2.ravel(); sign = 1.0 if T_ji[2] >= 0 else -1.0
    import cv2
    a, b = tv.heading_angles(T_ji)
    x = np.r_[cv2.Rodrigues(R2.T)[0].ravel(), a, b]
    terms = tv.SampsonTerms(x0, x1, K[0, 0])
    r, J = terms.residuals_and_jacobian(*tv._essential_and_derivatives(x, sign))
    Jr = huber_slope(r, huber_px)[:, None] * J
    w_prior = 1.0 / np.radians(prior_deg)
    P = np.zeros((2, 5)); P[0, 3] = P[1, 4] = w_prior
    H = np.vstack([Jr, P]); res = r * huber_weights(r, huber_px)
    s2 = (res @ res) / max(len(r) - 5, 1)
    cov = s2 * np.linalg.inv(H.T @ H + 1e-12 * np.eye(5))
    COV.append(float(cov[1, 1]))  # rvec y (vertical axis): yaw, rad^2
    return R2, t2
tv.refine_forward = refine_cov

W = Path("bench-out/shipped"); B = 0.532331857840868
SPL = {"val": ("world-val", "val-lenblend", ["40", "41", "42", "43"]), "hard": ("world-hard", "hard-lenblend", ["44", "45", "46", "47"]),
       "val-s1": ("world-val-s1", "val-lenblend-s1", ["40", "41", "42", "43"]), "hard-s1": ("world-hard-s1", "hard-lenblend-s1", ["44", "45", "46", "47"])}
pred = PosePredictor.from_checkpoint("pipeline/weights/vo.pt", device="cpu", precision="fp32")
data = {}
for split, (world, label, names) in SPL.items():
    for name in names:
        f = Path(f"bench-out/probe/cov_{split}_{name}.pkl")
        seq = open_input(str(W / world), seq=name, baseline=B)
        disp = DisparityCache(next((W / label / "runs" / name / "cache").iterdir())).sequence(name, cam=2)
        if f.exists():
            raw, steps, var = pickle.loads(f.read_bytes())
        else:
            raw = pred.run_sequence(disp, batch_size=16)
            COV.clear()
            steps = estimate_steps(CameraImages(seq, 2), seq.calib.K(2), FALLBACK_CLASSICAL, progress=False)
            var = np.full(len(steps), np.nan); it = iter(COV)
            for k, s in enumerate(steps):
                if s.status == "ok": var[k] = next(it)
            f.write_bytes(pickle.dumps((raw, steps, var)))
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses
        data[(split, name)] = (seq, disp, raw, steps, var, gt)
        print(split, name, "yaw sd deg median", np.degrees(np.sqrt(np.nanmedian(var))), flush=True)

# AD-VO's own yaw error sd on the validation windows (seed 0) outside the gate: from raw vs gt
err = []
for (split, name), (seq, disp, raw, steps, var, gt) in data.items():
    if split == "val":
        ya = matrix_to_euler(relative_poses(raw)[:, :3, :3])[:, 1]; yg = matrix_to_euler(relative_poses(gt)[:, :3, :3])[:, 1]
        err.append(ya - yg)
sa2 = float(np.mean(np.concatenate(err) ** 2)); print("AD-VO yaw rmse deg (val, seed 0)", np.degrees(np.sqrt(sa2)))

orig_blend = fb.blend_rotations
res = {}
for variant in ("fixed0.5", "invvar"):
    for (split, name), (seq, disp, raw, steps, var, gt) in data.items():
        if variant == "invvar":
            w = sa2 / (sa2 + var)
            def blend(A, Bm, weight, _w=w, _seq=None):
                # called with the blended subset: weights in the same order as blend_mask's pairs
                out = np.empty_like(np.asarray(A, dtype=np.float64))
                for k, (a, b, wk) in enumerate(zip(A, Bm, blend.ws)):
                    out[k] = orig_blend(a[None], b[None], float(wk))[0]
                return out
            fb.blend_rotations = blend
            orig_wcm = fb.with_classical_motions
            def wcm(poses, classical, mask, translation="advo", blend_mask=None, blend_w=0.0, lengths=None, length_blend=0.0, _w=w):
                bm = np.asarray(blend_mask, bool) & ~np.asarray(mask, bool) if blend_mask is not None else None
                blend.ws = np.nan_to_num(_w[bm], nan=0.0) if bm is not None else []
                return orig_wcm(poses, classical, mask, translation, blend_mask, blend_w, lengths, length_blend)
            import advo.pipeline.stages.run as runmod
            fb.with_classical_motions = wcm
            p = apply_classical_fallback(seq, 2, raw, disp, B, RotationFallbackConfig(), steps)[0]
            fb.with_classical_motions = orig_wcm; fb.blend_rotations = orig_blend
        else:
            p = apply_classical_fallback(seq, 2, raw, disp, B, RotationFallbackConfig(), steps)[0]
        res.setdefault(variant, {}).setdefault(split, {})[name] = evaluate_sequence(gt, p).t_err_pct
for v, d in res.items():
    print(v, {s: (round(np.mean(list(x.values())), 3), {k: round(t, 2) for k, t in x.items()}) for s, x in d.items()})
json.dump(res, open("bench-out/probe/cov_probe.json", "w"), indent=1)
