"""Diagnostic: per pair, AD-VO's step direction against the classical heading and the truth's (sign disagreements)."""
import json, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, "tools")
from advo.depth.engine.config import from_dict, load_yaml
from advo.pipeline.cache import DisparityCache
from advo.pipeline.classical.odometry import estimate_steps, to_cam0
from advo.pipeline.data.inputs import open_input
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.stages.run import FALLBACK_CLASSICAL, RunConfig
from advo.vo.inference import PosePredictor
from advo.vo.mirror import principal_axis
from advo.vo.geometry import relative_poses, to_homogeneous

world, runs, seqs = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3].split(",")
out = {}
for name in seqs:
    run = runs / name
    conf = from_dict(RunConfig, load_yaml(run / "run_config.yaml"), "x")
    summary = json.loads((run / "summary.json").read_text())
    seq = open_input(str(world), seq=name, baseline=summary["baseline_m"])
    disparity = DisparityCache(Path(summary["cache"])).sequence(name, cam=conf.cam)
    K = seq.calib.K(conf.cam)
    pred = PosePredictor.from_checkpoint("pipeline/weights/vo.pt", device=conf.device, precision=conf.precision,
                                         symmetric=conf.vo_symmetric, mirror=conf.vo_mirror,
                                         mirror_axis=principal_axis(float(K[0, 2]), seq.calib.image_size(conf.cam)[0]))
    alone = pred.run_sequence(disparity, batch_size=conf.batch_size)
    steps = estimate_steps(CameraImages(seq, conf.cam), K, FALLBACK_CLASSICAL, progress=False)
    ok = np.array([s.status == "ok" for s in steps])
    m = to_homogeneous(np.stack([s.R for s in steps]), np.stack([s.t for s in steps]))
    m[~ok] = np.eye(4)
    cl = to_cam0(m, seq.calib.T_cam_cam0(conf.cam))
    gt = np.linalg.inv(seq.poses[0]) @ seq.poses
    a, c, g = relative_poses(alone)[:, :3, 3], cl[:, :3, 3], relative_poses(gt)[:, :3, 3]
    def unit(x): return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    ac, ag, cg = (unit(a) * unit(c)).sum(1), (unit(a) * unit(g)).sum(1), (unit(c) * unit(g)).sum(1)
    moving = np.linalg.norm(g, axis=1) > 0.05
    sel = ok & moving
    print(f"{name}: pairs {len(a)} read&moving {sel.sum()} | advo backward vs truth {int(((ag < 0) & moving).sum())}"
          f" | classical backward vs truth {int(((cg < 0) & sel).sum())} | advo vs classical opposite {int(((ac < 0) & sel).sum())}"
          f" of which advo wrong {int(((ac < 0) & sel & (ag < 0)).sum())} | advo z<0 {int(((a[:,2] < 0) & moving).sum())}", flush=True)
    np.savez(f"bench-out/probe/signs_{world.name}_{name}.npz", a=a, c=c, g=g, ok=ok)
