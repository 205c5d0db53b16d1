"""`advo run`: the whole pipeline, RGB in, trajectory + point cloud out."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision

HELP = "run the full pipeline: RGB frames -> depth -> AD-VO trajectory, plots, metrics, point cloud"
DESCRIPTION = """\
Run depth (cached on disk under --out, reused when present), AD-VO and integration on one input, and
write trajectory.txt (KITTI 12 columns), trajectory_tum.txt, trajectory.png (x-z, with ground truth
when the input has poses), cloud.ply (binary, coloured), cloud.png (top and perspective views of
the cloud) and, with ground truth, metrics.json in
`advo eval --json`'s schema.

Inputs: a KITTI odometry sequence (ROOT --seq NN, or ROOT/sequences/NN), a KITTI raw drive folder,
a folder of images with --intrinsics (or --calib), or a video file (decoded once).
The metric scale is the stereo baseline the depth net was trained with, read from the depth checkpoint;
--baseline overrides it (needed only for a checkpoint that does not record its training rig).
Without --depth-ckpt/--vo-ckpt the shipped weights are used; they are trained on advo's synthetic
world only (see README), so on real KITTI train your own first.

examples:
  advo run --input data/kitti --seq 09 --out runs/09 --depth-ckpt depth.pt --vo-ckpt vo.pt
  advo run --input my_drive.mp4 --intrinsics 718.9 718.9 607.2 185.2 --baseline 0.54 --out runs/mine
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", required=True, metavar="PATH", help="KITTI root/sequence/drive, image folder or video file")
    parser.add_argument("--seq", metavar="NN", help="sequence under a KITTI odometry root (or drive under a date folder)")
    parser.add_argument("--out", default="advo-run", metavar="DIR", help="output folder (default: advo-run)")
    parser.add_argument("--depth-ckpt", metavar="FILE", help="depth checkpoint (default: shipped synthetic-world weights)")
    parser.add_argument("--vo-ckpt", metavar="FILE", help="AD-VO checkpoint (default: shipped synthetic-world weights)")
    parser.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"),
                        help="pinhole intrinsics in pixels of the input images (image folders and videos)")
    parser.add_argument("--baseline", type=float, metavar="METRES", help="override the stereo baseline the depth net was trained with (default: from the depth checkpoint)")
    parser.add_argument("--calib", metavar="FILE", help="KITTI-style calib.txt instead of --intrinsics")
    parser.add_argument("--max-frames", type=int, metavar="N", help="use only the first N frames of a video")
    parser.add_argument("--device", metavar="DEV", help="auto (default), cpu, cuda, cuda:N")
    parser.add_argument("--batch-size", type=int, metavar="N", help="frames per inference batch (default 16)")
    add_precision(parser)
    parser.add_argument("--post-process", action=argparse.BooleanOptionalAction, default=None,
                        help="Godard's flip-and-blend of the disparity (default: on; the depth net runs twice per frame: "
                             "--no-post-process is ~1.4x faster for 1-2 points of t_err, see BENCHMARKS.md)")
    parser.add_argument("--vo-symmetric", action=argparse.BooleanOptionalAction, default=None,
                        help="read each frame pair both ways and average the motions (default: as the VO checkpoint "
                             "was trained: nets trained with time reversal do, at one more pose decode per pair)")
    parser.add_argument("--vo-mirror", action=argparse.BooleanOptionalAction, default=None,
                        help="also read each frame pair flipped left-right and average with the mirror image of that "
                             "motion (default: as the VO checkpoint was trained: nets trained with mirror augmentation "
                             "do, at twice the VO net's compute; BENCHMARKS.md)")
    parser.add_argument("--rotation-fallback", choices=("classical", "none"), default=None,
                        help="classical (default): in turns in front of a near surface (nearer than fallback.near_m = "
                             "11 m, turning >= fallback.min_yaw_deg = 0.42 deg/frame), where a disparity-only net "
                             "reads least, take the classical two-view rotation and keep AD-VO's direction of travel "
                             "(fallback.translation in a --config file: direction or classical take the classical step "
                             "there too; fallback.source: pnp or joint use the cached depth, off by default); move "
                             "the rotation of every pair outside those turns --rotation-blend of the way toward the "
                             "classical one, and every pair's step length --length-blend of the way toward the "
                             "tracker's metric one (the tracker's heading prior follows the yaw: "
                             "fallback.heading_coupling, 1). none: AD-VO alone (BENCHMARKS.md)")
    parser.add_argument("--rotation-blend", type=float, metavar="W", default=None,
                        help="with --rotation-fallback classical: every pair the classical tracker reads, outside the "
                             "near-surface turns, takes AD-VO's rotation moved W of the way (geodesic) toward the "
                             "classical one (default 0.5, chosen on the validation windows; the tracker then runs over "
                             "every frame; W in [0, 1]). 0: AD-VO's rotations outside those turns; with "
                             "--length-blend 0 too (and fallback.opposed off, its default), only the near-surface turns are tracked "
                             "(the fast mode)")
    parser.add_argument("--length-blend", type=float, metavar="W", default=None,
                        help="with --rotation-fallback classical: every pair the classical tracker reads keeps AD-VO's "
                             "direction of travel, its step length moved W of the way toward the metric length of the "
                             "tracker's triangulated points against the cached depth (default 0.5, chosen on the "
                             "validation windows; pairs with too few such points keep AD-VO's length; W in [0, 1]). "
                             "0: AD-VO's lengths")
    parser.add_argument("--cloud-stride", type=int, metavar="K", help="use every K-th frame for the cloud (default 3)")
    parser.add_argument("--max-depth", type=float, metavar="M", help="drop cloud points farther than M metres (default 40)")
    parser.add_argument("--voxel", type=float, metavar="M", help="cloud voxel size in metres (default 0.1)")
    parser.add_argument("--min-voxel-neighbors", type=int, metavar="N",
                        help="drop cloud voxels with fewer than N occupied voxels among their 26 neighbours (0: off; default 1)")
    parser.add_argument("--outlier-neighbors", type=int, metavar="K",
                        help="also remove statistical outliers over K nearest neighbours (Open3D; 0: off, the default)")
    parser.add_argument("--mesh", action="store_const", const=True, default=None, help="also write a TSDF mesh (mesh.ply)")
    parser.add_argument("--no-cloud", action="store_true", help="skip the point cloud")
    parser.add_argument("--no-plot", action="store_true", help="skip the pictures (trajectory.png, cloud.png)")
    parser.add_argument("--config", metavar="YAML", help="RunConfig YAML; flags override it")


def run(args: argparse.Namespace) -> int:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.run import RunConfig, main

    conf = resolve_config(RunConfig, args.config, {
        "input": args.input, "seq": args.seq, "out": args.out, "depth_ckpt": args.depth_ckpt, "vo_ckpt": args.vo_ckpt,
        "intrinsics": tuple(args.intrinsics) if args.intrinsics else None, "baseline": args.baseline,
        "calib": args.calib, "max_frames": args.max_frames, "device": args.device, "batch_size": args.batch_size,
        "precision": args.precision, "post_process": args.post_process,
        "vo_symmetric": args.vo_symmetric, "vo_mirror": args.vo_mirror, "rotation_fallback": args.rotation_fallback, "fallback.blend": args.rotation_blend,
        "fallback.length_blend": args.length_blend, "cloud.outlier_neighbors": args.outlier_neighbors,
        "cloud.min_voxel_neighbors": args.min_voxel_neighbors, "cloud.stride": args.cloud_stride, "cloud.max_depth": args.max_depth, "cloud.voxel_size": args.voxel,
        "cloud.mesh": args.mesh, "write_cloud": False if args.no_cloud else None, "plot": False if args.no_plot else None,
    })
    from advo.depth.errors import InputError
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    for flag, value in (("--rotation-blend", args.rotation_blend), ("--length-blend", args.length_blend)):
        if value is not None and conf.rotation_fallback == "none":  # said, and it would do nothing
            raise InputError(f"{flag} needs --rotation-fallback classical (the blend moves toward the classical motions)")
    check_device(conf.device)
    check_writable_dir(conf.out)
    out = main(conf)
    names = ["trajectory.txt", "trajectory_tum.txt"] + (["trajectory.png"] if conf.plot else [])
    names += (["cloud.ply"] + (["cloud.png"] if conf.plot else [])) if conf.write_cloud else []
    print(f"wrote {out}/ ({', '.join(names)})")
    return 0
