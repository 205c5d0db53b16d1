"""`advo baseline`: classical monocular VO (VISO2-M's role in the paper) on a KITTI-layout sequence."""
from __future__ import annotations

import argparse

HELP = "classical monocular VO baseline: LK feature tracks, essential matrix (RANSAC), recoverPose"
DESCRIPTION = """\
Track Shi-Tomasi corners with pyramidal Lucas-Kanade (re-detected when they run low), estimate the
essential matrix with RANSAC (OpenCV USAC_ACCURATE) and recover the pose between every pair of
frames, chain the motions into a trajectory, and scale it:

  --scale gt         one global factor from the ground truth's position range: the bounding-box
                     diagonal of the GT camera positions over that of the unit-step estimate (the
                     paper's "scale from GT position range" for VISO2-M; speed changes are not recovered)
  --scale disparity  metric scale per frame pair, no ground truth: tracked points are triangulated at
                     unit baseline and compared with the depth of the cached disparity (--cache) or
                     of the synthetic world's exact depth (--oracle); the median ratio is the step length
  --scale ground     metric scale per frame pair from the road, no ground truth and no depth net: the
                     plane whose homography carries the road ahead from one frame onto the next lies
                     h step-units below the camera; the step is --camera-height / h metres (a running
                     median over a few pairs; pairs that see no road plane take their neighbours')

A frame pair that fails (too few inliers) holds the previous motion, so the output always has one
row per frame; the counts go to OUT/NN_baseline.json and a warning. Writes OUT/NN.txt (KITTI, T_w_cam0),
OUT/NN_tum.txt (TUM) and OUT/NN_baseline.yaml (settings); prints the KITTI file.

examples:
  advo baseline --data data/synth --seq 09 --out runs/baseline_gt --scale gt
  advo baseline --data data/synth --seq 09 --out runs/baseline_disp --scale disparity --cache cache
  advo baseline --data data/synth --seq 09 --out runs/baseline_oracle --scale disparity --oracle
  advo baseline --data data/kitti --seq 09 --out runs/baseline_road --scale ground --camera-height 1.65
  advo eval runs/baseline_gt/09.txt ...   (evaluate like any trajectory)
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", help="KITTI root (odometry or raw layout) or a sequence folder")
    parser.add_argument("--seq", help="sequence under --data (e.g. 09)")
    parser.add_argument("--out", help="output folder (default: baseline)")
    parser.add_argument("--scale", choices=("gt", "disparity", "ground"), help="how to scale the trajectory (default: gt)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--cache", metavar="DIR", help="disparity cache from `advo cache` (--scale disparity)")
    src.add_argument("--oracle", action="store_const", const=True, default=None,
                     help="the synthetic world's exact depth (depth_2/) (--scale disparity)")
    parser.add_argument("--cam", type=int, choices=(0, 1, 2, 3), help="camera (default: 2, else 0)")
    parser.add_argument("--baseline", type=float, metavar="M", help="stereo baseline the cached disparities "
                        "encode (default: the cache's training rig, else the calibration's stereo pair)")
    parser.add_argument("--camera-height", type=float, metavar="M", help="metres of the camera over the road "
                        "(--scale ground; default: the synthetic world's own from synth_config.yaml, else KITTI's 1.65)")
    parser.add_argument("--max-width", type=int, metavar="PX", help="track on images at most this wide (default: full size)")
    parser.add_argument("--config", metavar="YAML", help="ClassicalVOConfig YAML (keys as in OUT/NN_baseline.yaml); flags override it")


def run(args: argparse.Namespace) -> int:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.classical.config import ClassicalVOConfig
    from advo.pipeline.stages.classical_vo import main

    conf = resolve_config(ClassicalVOConfig, args.config, {
        "data": args.data, "seq": args.seq, "out": args.out, "scale": args.scale, "cache": args.cache,
        "oracle": args.oracle, "cam": args.cam, "baseline": args.baseline, "tracker.max_width": args.max_width,
        "ground.camera_height": args.camera_height,
    })
    from advo.depth.errors import InputError
    from advo.pipeline.data.outputs import check_writable_dir

    if args.camera_height is not None and conf.scale != "ground":  # said, and it would do nothing
        raise InputError(f"--camera-height applies to --scale ground, not --scale {conf.scale}")
    check_writable_dir(conf.out)
    print(main(conf))
    return 0
