"""`advo cache`: run the depth network over every frame once and store the disparities (stage two)."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision, add_sequences, add_size

HELP = "run the depth network over KITTI frames and cache the disparities (resumable, sharded)"
DESCRIPTION = """\
Run the depth network over every frame of image_2 (and image_3 with --cams 2 3) of the given
sequences and store the disparities (fraction of image width, float16) as memory-mapped NPY files
in OUT/disp-<sha12>-<W>x<H>[-pp]-<precision>/<seq>/image_<cam>.npy, named after the checkpoint and
the precision, so a different checkpoint or precision never mixes into an old cache. Prints the cache folder.

Resumable: run the same command again after an interruption (even kill -9) and it continues where
it stopped. Sharded: `torchrun --nproc_per_node N $(which advo) cache ...` splits the frames over
N processes (GPUs, or CPU processes with gloo); the result is the same bytes as one process.

example:
  advo cache --ckpt runs/depth/model.pt --data data/kitti --seq 00 01 02 08 09 10 --out cache
  torchrun --nproc_per_node 4 $(which advo) cache --ckpt runs/depth/model.pt --data data/kitti --out cache
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", help="depth checkpoint (from `advo depth train`)")
    parser.add_argument("--data", help="KITTI root (odometry layout ROOT/sequences/NN, or raw layout)")
    add_sequences(parser, "seqs", "sequences (default: all in ROOT/sequences)")
    parser.add_argument("--out", help="parent folder of the cache (default: cache)")
    parser.add_argument("--cams", nargs="+", type=int, choices=(2, 3), help="cameras (default: 2)")
    add_size(parser, "stored size (default: the network's input size)")
    parser.add_argument("--post-process", action=argparse.BooleanOptionalAction, default=None,
                        help="Godard's flip-and-blend post-processing (the net twice per frame; default: on, as "
                             "`advo run` feeds the VO: train the VO on what it will be given)")
    parser.add_argument("--batch-size", type=int, help="frames per batch = per resume/shard chunk (default: 8)")
    parser.add_argument("--workers", type=int, help="image-decoding workers (default: 2)")
    parser.add_argument("--device", help="auto | cpu | cuda | cuda:N (default: auto)")
    parser.add_argument("--threads", type=int, help="CPU threads for torch (default: torch's choice)")
    add_precision(parser, legacy="--amp")
    parser.add_argument("--config", metavar="YAML", help="CacheConfig YAML; flags override it")


def run(args: argparse.Namespace) -> int:
    import os

    from advo.depth.engine.config import resolve_config
    from advo.pipeline.cache import CacheConfig, main

    conf = resolve_config(CacheConfig, args.config, {
        "ckpt": args.ckpt, "data": args.data, "seqs": args.seqs, "out": args.out, "cams": args.cams,
        "size": args.size, "post_process": args.post_process, "batch_size": args.batch_size,
        "workers": args.workers, "device": args.device, "threads": args.threads, "precision": args.precision,
    })
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    check_device(conf.device)
    check_writable_dir(conf.out, "cache folder")
    path = main(conf)
    if int(os.environ.get("RANK", "0")) == 0:  # one line, not one per torchrun rank
        print(path)
    return 0
