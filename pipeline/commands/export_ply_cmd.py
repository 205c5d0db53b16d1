"""`advo export-ply`: a coloured point cloud (and optionally a TSDF mesh) from existing artifacts."""
from __future__ import annotations

import argparse

HELP = "build a coloured point cloud (binary PLY) from images, a depth source and a trajectory"
DESCRIPTION = """\
Back-project the depth of every k-th frame (--stride), drop pixels without depth (sky), farther
than --max-depth, at the image border or on depth edges, colour them from the RGB frame, move them
into the world frame with the trajectory (KITTI T_w_cam0 rows; camera 2's offset from camera 0 is
applied), keep one averaged point per --voxel, drop isolated voxels and write a binary PLY
with colours. --mesh also writes OUT_mesh.ply, a TSDF mesh (Open3D VoxelBlockGrid). The resolved
settings go to OUT with the suffix .yaml.

Depth source, exactly one of:
  --cache DIR        disparities cached by `advo cache`
  --checkpoint CKPT  a depth checkpoint, run on the frames used
  --exact-depth      the synthetic world's exact depth (depth_2/ from `advo synth`)
Trajectory (--poses): a KITTI pose file (12 values per line, one line per frame; the indexed
13-value form skips the frames it lacks), e.g. `advo run`'s trajectory.txt, or `gt` for the
sequence's ground truth (ROOT/poses/NN.txt).

examples:
  advo export-ply --data data/synth --seq 09 --exact-depth --poses gt --out out/gt_cloud.ply
  advo export-ply --data data/kitti --seq 09 --cache cache --poses runs/09/trajectory.txt --out out/09.ply --mesh
  advo export-ply --data data/kitti --seq 09 --checkpoint runs/depth/best.pt --poses gt --stride 5 --out 09.ply
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", help="KITTI root (odometry or raw layout) or a sequence folder")
    parser.add_argument("--seq", help="sequence under --data (e.g. 09; raw: the drive number)")
    parser.add_argument("--poses", "--trajectory", dest="poses", metavar="FILE|gt",
                        help="trajectory file (KITTI 12-column) or 'gt' for the sequence's ground truth")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--cache", metavar="DIR", help="disparity cache from `advo cache`")
    src.add_argument("--checkpoint", "--ckpt", dest="checkpoint", metavar="CKPT", help="depth checkpoint")
    src.add_argument("--exact-depth", action="store_const", const=True, default=None,
                     help="the synthetic world's exact depth (depth_2/)")
    parser.add_argument("--out", help="output PLY (default: cloud.ply)")
    parser.add_argument("--cam", type=int, choices=(0, 1, 2, 3), help="camera of the images (default: 2, else 0)")
    parser.add_argument("--baseline", type=float, metavar="M", help="stereo baseline the disparities encode "
                        "(default: the depth net's training rig, else the calibration's stereo pair)")
    parser.add_argument("--stride", type=int, metavar="K", help="use every K-th frame (default: 2)")
    parser.add_argument("--max-depth", type=float, metavar="M", help="drop points farther than M metres (default: 40)")
    parser.add_argument("--voxel", type=float, metavar="M", help="voxel size of the cloud in metres (default: 0.1)")
    parser.add_argument("--max-width", type=int, metavar="PX", help="work at most this wide (default: 640)")
    parser.add_argument("--min-voxel-neighbors", type=int, metavar="N",
                        help="drop voxels with fewer than N occupied voxels among their 26 neighbours (0: off; default 1)")
    parser.add_argument("--mesh", action="store_const", const=True, default=None, help="also write OUT_mesh.ply (TSDF)")
    parser.add_argument("--device", help="torch device for --checkpoint: auto | cpu | cuda (default: auto)")
    parser.add_argument("--config", metavar="YAML", help="ExportConfig YAML (keys as in OUT.yaml); flags override it")


def run(args: argparse.Namespace) -> int:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.export_ply import ExportConfig, main

    conf = resolve_config(ExportConfig, args.config, {
        "data": args.data, "seq": args.seq, "poses": args.poses, "cache": args.cache,
        "checkpoint": args.checkpoint, "exact_depth": args.exact_depth, "out": args.out, "cam": args.cam,
        "baseline": args.baseline, "device": args.device, "cloud.stride": args.stride,
        "cloud.max_depth": args.max_depth, "cloud.voxel_size": args.voxel, "cloud.max_width": args.max_width,
        "cloud.mesh": args.mesh, "cloud.min_voxel_neighbors": args.min_voxel_neighbors,
    })
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_file

    conf.cloud.check()
    check_device(conf.device)
    check_writable_file(conf.out, "point cloud")
    print(main(conf))
    return 0
