"""`advo demo`: the full pipeline on a synthesized drive with the shipped weights."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision

HELP = "run the whole pipeline on a synthesized drive with the shipped weights (no arguments needed)"
DESCRIPTION = """\
Synthesize a short procedural drive in KITTI's layout (never seen in training), run depth -> cache ->
AD-VO -> integration -> point cloud with the weights shipped in the package, and print the KITTI
devkit table against the drive's exact ground truth. Writes DIR/trajectory.txt, trajectory_tum.txt,
trajectory.png, cloud.ply, cloud.png, metrics.json (and the synthetic data under DIR/data).

The shipped weights are trained on advo's synthetic world only (tools/train_demo_weights.py): the
numbers are synthetic-world numbers, not KITTI numbers.

example:
  advo demo --out advo-demo
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="advo-demo", metavar="DIR", help="output folder (default: advo-demo)")
    parser.add_argument("--frames", type=int, metavar="N", help="frames of the synthesized drive (default 300)")
    parser.add_argument("--seed", type=int, metavar="S", help="world and route seed")
    parser.add_argument("--device", metavar="DEV", help="auto (default), cpu, cuda")
    add_precision(parser)


def run(args: argparse.Namespace) -> int:
    import time

    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.demo import DemoConfig, main, table

    t0 = time.perf_counter()
    conf = resolve_config(DemoConfig, None, {"out": args.out, "frames": args.frames, "seed": args.seed, "device": args.device,
                                               "precision": args.precision})
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    check_device(conf.device)
    check_writable_dir(conf.out)
    out = main(conf)
    print(table(conf))
    print(f"advo demo: done in {time.perf_counter() - t0:.0f} s; outputs in {out}/ "
          "(trajectory.txt, trajectory.png, cloud.ply, cloud.png, metrics.json). Synthetic-world weights and data: not KITTI numbers.")
    return 0
