"""In-process A/B of the two-view heading refinement: the committed (batched) refine_forward against the previous
file's (one residual call per Jacobian column), on the same 299 pairs of tracks, interleaved."""
import importlib.util, sys, time, glob
import numpy as np, cv2
sys.path.insert(0, "/work/main")
from advo.pipeline.classical.config import ClassicalVOConfig, RANSAC_METHODS
from advo.pipeline.classical.tracking import tracked_pairs
from advo.pipeline.classical import two_view as new
spec = importlib.util.spec_from_file_location("old_two_view", "/work/main/bench-out/probe/two_view_before.py")
old = importlib.util.module_from_spec(spec); sys.modules["old_two_view"] = old; spec.loader.exec_module(old)
root, seq = sys.argv[1], sys.argv[2]
fs = sorted(glob.glob(f"{root}/sequences/{seq}/image_2/*.png"))[:300]
imgs = [cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB) for f in fs]
calib = open(f"{root}/sequences/{seq}/calib.txt").read().split("\n")
K = np.array([float(v) for v in calib[2].split()[1:]]).reshape(3, 4)[:, :3]
conf = ClassicalVOConfig()
problems = []
t0 = time.perf_counter()
for _, p0, p1, Kt, small, full in tracked_pairs(imgs, K, conf.tracker):
    if len(p0) < 20 or np.median(np.linalg.norm(p1 - p0, axis=1)) < conf.min_flow:
        continue
    E, mask = cv2.findEssentialMat(p0, p1, Kt, method=cv2.USAC_ACCURATE, prob=conf.ransac_prob, threshold=conf.ransac_threshold)
    if E is None or E.shape != (3, 3):
        continue
    n, R, t, mask = cv2.recoverPose(E, p0, p1, Kt, mask=mask)
    inl = mask.ravel() > 0
    problems.append((p0[inl], p1[inl], Kt, R, t))
print(len(problems), "pairs; tracking+RANSAC", round(time.perf_counter() - t0, 2), "s")
times = {"previous": [], "terms": []}
for r in range(5):
    for name, mod in (("previous", old), ("terms", new)):
        t0 = time.perf_counter()
        out = [mod.refine_forward(a, b, Kk, R, t, conf.ransac_threshold, conf.forward_prior_deg) for a, b, Kk, R, t in problems]
        times[name].append(time.perf_counter() - t0)
        if name == "previous":
            ref = out
        else:
            dR = max(np.abs(x[0] - y[0]).max() for x, y in zip(ref, out))
print({k: [round(v, 2) for v in x] for k, x in times.items()}, "median ratio", round(np.median(times["terms"]) / np.median(times["previous"]), 3), "max |dR|", dR)
