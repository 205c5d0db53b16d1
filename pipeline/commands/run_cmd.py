"""`advo run`: the whole pipeline, RGB in, trajectory + point cloud out."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision

HELP = "run the full pipeline: RGB frames -> depth -> AD-VO trajectory, plots, metrics, point cloud"
DESCRIPTION = """\
Run depth (cached on disk under --out, reused when present), AD-VO and integration on one input, and
write trajectory.txt (KITTI 12 columns), trajectory_tum.txt, trajectory.png (x-z, with ground truth
when the input has poses), cloud.ply (binary, coloured), cloud.png (top and perspective views of
the cloud) and, with ground truth, metrics.json in `advo eval --json`'s schema.

Inputs: a KITTI odometry sequence (ROOT --seq NN, or ROOT/sequences/NN), a KITTI raw drive folder,
a folder of images with --intrinsics (or --calib), or a video file (decoded once).
The metric scale is the stereo baseline the depth net was trained with, read from the depth checkpoint;
--baseline overrides it (needed only for a checkpoint that does not record its training rig).
Without --depth-ckpt/--vo-ckpt the shipped weights are used; they are trained on advo's synthetic
world only (see README), so on real KITTI train your own first.

Every other setting is a key of the run's config (saved as OUT/run_config.yaml): give a YAML file with
--config, or single keys with --set KEY=VALUE, e.g. batch_size=8, vo_symmetric=false, cloud.stride=2,
cloud.max_depth=30, cloud.voxel_size=0.05, cloud.min_voxel_neighbors=0, fallback.near_m=8.

examples:
  advo run --input data/kitti --seq 09 --out runs/09 --depth-ckpt depth.pt --vo-ckpt vo.pt
  advo run --input my_drive.mp4 --intrinsics 718.9 718.9 607.2 185.2 --baseline 0.54 --out runs/mine
  advo run --input data --seq 09 --rotation-blend 0 --length-blend 0   # fast: tracks only near-surface turns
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
    parser.add_argument("--max-frames", type=int, metavar="N", help="use only the first N frames of the input")
    parser.add_argument("--device", metavar="DEV", help="auto (default), cpu, cuda, cuda:N")
    add_precision(parser)
    parser.add_argument("--post-process", action=argparse.BooleanOptionalAction, default=None,
                        help="Godard's flip-and-blend of the disparity (default: on, as the shipped AD-VO was trained; "
                             "the depth net runs twice per frame)")
    parser.add_argument("--rotation-fallback", choices=("classical", "none"), default=None,
                        help="classical (default): combine AD-VO with the classical two-view tracker: in turns in front "
                             "of a near surface (fallback.near_m, fallback.min_yaw_deg), where a disparity-only net reads "
                             "least, take the classical rotation, and blend every other pair the tracker reads by "
                             "--rotation-blend and --length-blend; a step whose direction lies far from the tracker's "
                             "(fallback.max_direction_deg) takes the tracker's. none: AD-VO alone (the paper's method)")
    parser.add_argument("--rotation-blend", type=float, metavar="W", default=None,
                        help="every pair the tracker reads, outside those turns, takes AD-VO's rotation moved W of the "
                             "way (geodesic) toward the classical one (default 0.75; W in [0, 1]). With --length-blend 0 "
                             "too, the tracker runs only over the near-surface turns (the fast mode)")
    parser.add_argument("--length-blend", type=float, metavar="W", default=None,
                        help="every pair the tracker reads has its step length moved W of "
                             "the way toward the metric length of the tracker's points on the cached depth (default 0.5; "
                             "W in [0, 1]; pairs with too few such points keep AD-VO's length)")
    parser.add_argument("--mesh", action="store_const", const=True, default=None, help="also write a TSDF mesh (mesh.ply)")
    parser.add_argument("--no-cloud", action="store_true", help="skip the point cloud")
    parser.add_argument("--no-plot", action="store_true", help="skip the pictures (trajectory.png, cloud.png)")
    parser.add_argument("--config", metavar="YAML", help="RunConfig YAML; flags and --set override it")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override one RunConfig key (dotted, YAML value), repeatable; flags win over it")


def run(args: argparse.Namespace) -> int:
    from advo.depth.engine.config import parse_set_overrides, resolve_config
    from advo.pipeline.commands.common import flag
    from advo.pipeline.stages.run import RunConfig, main

    flags = {
        "input": args.input, "seq": args.seq, "out": flag(args, "out"),  # a config's out: beats the flag's default
        "depth_ckpt": args.depth_ckpt, "vo_ckpt": args.vo_ckpt,
        "intrinsics": tuple(args.intrinsics) if args.intrinsics else None, "baseline": args.baseline,
        "calib": args.calib, "max_frames": args.max_frames, "device": args.device, "precision": args.precision,
        "post_process": args.post_process, "rotation_fallback": args.rotation_fallback,
        "fallback.blend": args.rotation_blend, "fallback.length_blend": args.length_blend, "cloud.mesh": args.mesh,
        "write_cloud": False if args.no_cloud else None, "plot": False if args.no_plot else None,
    }
    overrides = parse_set_overrides(args.overrides)
    overrides.update({key: value for key, value in flags.items() if value is not None})
    conf = resolve_config(RunConfig, args.config, overrides)
    from advo.depth.errors import InputError
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    for name, value in (("--rotation-blend", args.rotation_blend), ("--length-blend", args.length_blend)):
        if value is not None and conf.rotation_fallback == "none":  # said, and it would do nothing
            raise InputError(f"{name} needs --rotation-fallback classical (the blend moves toward the classical motions)")
    check_device(conf.device)
    check_writable_dir(conf.out)
    out = main(conf)
    names = ["trajectory.txt", "trajectory_tum.txt"] + (["trajectory.png"] if conf.plot else [])
    names += (["cloud.ply"] + (["cloud.png"] if conf.plot else [])) if conf.write_cloud else []
    print(f"wrote {out}/ ({', '.join(names)})")
    return 0
