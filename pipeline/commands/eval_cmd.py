"""`advo eval`: KITTI odometry devkit metrics (t_err, r_err), ATE and RPE of trajectories."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_sequences

HELP = "evaluate trajectories against KITTI ground truth (devkit t_err/r_err, ATE, RPE)"
DESCRIPTION = """\
Evaluate predicted trajectories against ground truth exactly as the KITTI odometry devkit
(evaluate_odometry.cpp) does: sub-sequences of 100..800 m starting every 10 frames, translation
error [%] and rotation error [deg/m] per sub-sequence, averaged; avg over several sequences is the
pooled mean over all their sub-sequences, std the spread of the per-sequence errors weighted by
their sub-sequence counts (AD-VO's tables). Also ATE (RMSE after SE(3) alignment, --align sim3 for
methods without metric scale) and frame-to-frame RPE.

--gt and --pred are pose files (12 values per line, T_w_cam0) or directories of NN.txt files.
Several --pred directories print the paper's table, one t_err/r_err column pair per method.
Files in the indexed 13-column form (frame_index + 12) that skip frames are refused, as the devkit
would; --fill-gaps holds the previous pose over missing frames (a warning names how many) instead.
Bad input (wrong column count, NaN, not a rotation, wrong length, missing file) exits 2 with one
line naming the file and line; nothing is written then.

example:
  advo eval --gt ../shared/kitti/poses --pred runs/advo/poses --seq 08 09 10 --json eval.json
  advo eval --gt ../shared/kitti/poses --pred results/method_a results/method_b --fill-gaps --plots plots
  advo eval --gt ../shared/kitti/poses/09.txt --pred runs/advo/poses/09.txt
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", metavar="FILE_OR_DIR", help="ground-truth pose file or directory of NN.txt")
    parser.add_argument("--pred", metavar="FILE_OR_DIR", nargs="+", action="extend",
                        help="prediction file(s) or directory(ies); repeat or list several to compare")
    add_sequences(parser, "seqs", "sequences to evaluate (default: every NN.txt of the first --pred directory)")
    parser.add_argument("--json", metavar="OUT", help="write the metrics as JSON")
    parser.add_argument("--plots", metavar="DIR", help="write trajectory and error plots (PNG) into DIR")
    parser.add_argument("--align", choices=("se3", "sim3"), default=None,
                        help="ATE alignment (default se3; sim3 also fits the scale)")
    parser.add_argument("--fill-gaps", action="store_const", const=True, default=None,
                        help="indexed (13-column) files with missing frames: hold the previous pose over the "
                             "gaps (leading frames take the first pose) instead of refusing the file")
    parser.add_argument("--config", metavar="YAML", help="EvalConfig YAML; flags override it")


def run(args: argparse.Namespace) -> int:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate, format_table, write_outputs

    conf = resolve_config(EvalConfig, args.config, {
        "gt": args.gt, "pred": tuple(args.pred) if args.pred else None, "seqs": args.seqs,
        "json": args.json, "plots": args.plots, "align": args.align, "fill_gaps": args.fill_gaps,
    })
    ev = evaluate(conf)  # reads and checks everything before anything is written
    json_path = write_outputs(ev)
    print(format_table(ev))
    if json_path is not None:
        print(f"wrote {json_path}")
    if conf.plots:
        print(f"plots in {conf.plots}")
    return 0
