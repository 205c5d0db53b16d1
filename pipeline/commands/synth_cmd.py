"""`advo synth`: render a synthetic KITTI-format stereo sequence with exact depth."""
from __future__ import annotations

from advo.pipeline.commands.common import add_size

HELP = "render a synthetic KITTI-format stereo sequence (images, exact depth, poses, calib)"
DESCRIPTION = """Render a street world built around a drive, in KITTI's odometry (or raw) layout:
image_2/, image_3/ (cameras 2 and 3 as in KITTI's calib.txt), depth_2/, depth_3/ (exact depth,
uint16 = metres * 256, 0 = sky), calib.txt, times.txt and poses/NN.txt (T_w_cam0).

examples:
  advo synth --out data --seq 08 --trajectory ../shared/kitti/poses/08.txt --start 0 --frames 100
  advo synth --out data --seq 00 --procedural --frames 300 --seed 3
  advo synth --out data --seq 44 --trajectory ../shared/kitti/poses/00.txt --start 1022 --frames 300 --streets narrow
  advo synth --out raw --seq 1 --procedural --frames 50 --layout raw
  advo synth --out data --seq 20 --trajectory ../shared/kitti/poses/00.txt --frames 300 --family open-road --seed 1

The camera height a drive was rendered with is the top-level key camera_height_m of the sequence's
synth_config.yaml (beside camera_pitch_deg and focal_scale; the focal length is in calib.txt).
"""


def add_arguments(p) -> None:
    p.add_argument("--out", required=True, metavar="ROOT", help="output root (ROOT/sequences/NN, ROOT/poses/NN.txt)")
    p.add_argument("--seq", required=True, metavar="NN", help="sequence number (also seeds the world)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--trajectory", metavar="FILE", help="KITTI poses file (12 values per line) to drive along")
    src.add_argument("--procedural", action="store_true", default=None,
                     help="a built-in KITTI-like drive (straights, turns, stops, 0-15 m/s at 10 Hz)")
    p.add_argument("--start", type=int, metavar="K", help="first frame of the trajectory to render (default 0)")
    p.add_argument("--frames", type=int, metavar="N", help="frames to render (default: to the end; procedural: 200)")
    add_size(p, "image size (default 640x192)")
    p.add_argument("--seed", type=int, metavar="S", help="world seed (default 0)")
    p.add_argument("--layout", choices=("odometry", "raw"), help="KITTI odometry layout (default) or raw layout")
    p.add_argument("--streets", choices=("drawn", "narrow"),
                   help="street profile of the streets family: drawn per seed (default), or narrow old-town streets "
                        "(one lane each way, no parking, facades a few metres from the road: turns that face a near "
                        "facade)")
    p.add_argument("--family", choices=("streets", "suburban", "open-road", "city"),
                   help="scene family: streets (default; town streets, KITTI's camera), suburban (houses behind "
                        "lawns and hedges), open-road (fields, woods, guard rails), city (tall facades, shops, "
                        "many cars); all but streets also draw the camera (height, pitch, focal length) and "
                        "its response (exposure, gamma, white balance, vignetting, noise, blur) per drive")
    p.add_argument("--grey", action="store_true", default=None,
                   help="grey frames of cameras 0 and 1 (image_0/, image_1/, depth_0/, depth_1/) as KITTI's grey "
                        "cameras, instead of colour cameras 2 and 3")
    p.add_argument("--shadows", action="store_true", default=None,
                   help="sun shadows (one more ray per sunlit pixel, so slower; none under an overcast sky)")
    p.add_argument("--camera-height", type=float, metavar="M",
                   help="camera height over the road in metres (default: the family's; streets: 1.65)")
    p.add_argument("--rebase", action="store_true", default=None, help="write poses relative to the first rendered frame")
    p.add_argument("--workers", type=int, metavar="W", help="render processes (default: automatic)")
    p.add_argument("--overwrite", action="store_true", default=None,
                   help="replace a sequence of ROOT rendered with other settings (default: refused)")
    p.add_argument("--config", metavar="YAML", help="a SynthConfig YAML file; command-line options override it")


def run(args) -> int:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.synth import SynthConfig, main

    overrides = {
        "out": args.out, "seq": args.seq, "trajectory": args.trajectory, "procedural": args.procedural,
        "start": args.start, "frames": args.frames, "seed": args.seed, "layout": args.layout, "streets": args.streets,
        "rebase": args.rebase, "workers": args.workers, "overwrite": args.overwrite, "family": args.family,
        "grey": args.grey, "camera_height_m": args.camera_height, "shadows": args.shadows,
        "size": list(args.size) if args.size else None,
    }
    conf = resolve_config(SynthConfig, args.config, overrides)
    if args.trajectory:  # the command line picks the source: drop the other one a config file may set
        conf = conf.__class__(**{**conf.__dict__, "procedural": False})
    elif args.procedural:
        conf = conf.__class__(**{**conf.__dict__, "trajectory": None})
    from advo.pipeline.data.outputs import check_writable_dir

    check_writable_dir(conf.out)
    out = main(conf)
    print(out)
    return 0
