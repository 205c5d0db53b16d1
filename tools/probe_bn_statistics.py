#!/usr/bin/env python3
"""Which statistics does a BatchNorm AD-VO (``net.norm: batch``) read motion with? Validation skill of one
`tools/bench_vo_recipe.py` arm with its BatchNorms normalising by different statistics at inference.

    .venv/bin/python tools/probe_bn_statistics.py --work bench-out/vo-recipe-alpha --arm norm+cosine+tr+bn

Modes (one row each; every other layer as trained, the net otherwise in eval mode):

    running          the running statistics of training (what `advo run` uses: eval mode)
    recalibrated     statistics re-estimated over ``--recal-batches`` shuffled training batches with the
                     final weights (a cumulative average instead of the trainer's momentum 0.1)
    median           per-channel medians of those batches' statistics (`advo.vo.bn_statistics`, what the
                     trainer's ``norm_statistics: median`` sets at the end of training)
    batch:GROUP      the BatchNorms of GROUP (all, features, attention, heads, or a layer name such as
                     features.1) normalise by the statistics of each inference batch instead: ``--batch``
                     consecutive frames of one drive (a diagnostic: it makes a frame's reading depend on
                     its neighbours)

Validation skill is bench_vo_recipe's (`vo/skill.py` on the held-out slices, exact disparity). A large gap
between ``running`` and ``batch:all`` says the weights learned to lean on per-batch statistics (a train /
inference mismatch), not that the net cannot read motion. Synthetic-world numbers, not KITTI numbers.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_vo_recipe import poses_of, skill_of  # noqa: E402

GROUPS = {"all": ("",), "features": ("features.",), "attention": ("attention.",), "heads": ("translation.", "rotation.")}


def batch_norms(net, group: str):
    """The BatchNorm modules of ``group`` (a GROUPS key or a module name) as (name, module)."""
    from advo.vo.bn_statistics import batch_norms as all_batch_norms

    prefixes = GROUPS.get(group)
    members = set(all_batch_norms(net))
    norms = [(n, m) for n, m in net.named_modules() if m in members]
    chosen = [(n, m) for n, m in norms if (n.startswith(prefixes) if prefixes else n == group)]
    if not chosen:
        raise SystemExit(f"--modes: no BatchNorm in {group!r} (groups: {', '.join(GROUPS)}; layers: {', '.join(n for n, _ in norms)})")
    return chosen


def use_batch_statistics(net, group: str) -> None:
    """BatchNorms of ``group`` normalise by each batch's statistics and leave the running ones as they are."""
    for _, m in batch_norms(net, group):
        m.train()
        m.momentum = 0.0  # running = (1 - 0) * running: untouched


def training_batches(train_set, batches: int, seed: int = 0):
    import itertools

    import torch
    from torch.utils.data import DataLoader

    loader = DataLoader(train_set, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(seed))
    return itertools.islice(loader, batches)


def recalibrate(net, train_set, batches: int, pairs, median: bool = False) -> None:
    """Re-estimate every running statistic over ``batches`` shuffled training batches: their plain average
    (or, ``median``, the per-channel median of each batch's statistics)."""
    import torch

    if median:
        from advo.vo.bn_statistics import set_median_statistics

        def forward(net, batch):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                net(batch["x"], pairs)

        set_median_statistics(net, training_batches(train_set, batches), forward)
        return

    norms = batch_norms(net, "all")
    for _, m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average
        m.train()
    with torch.inference_mode():
        for batch in training_batches(train_set, batches):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                net(batch["x"], pairs)
    for _, m in norms:
        m.eval()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default="bench-out/vo-recipe", help="a bench_vo_recipe.py work folder")
    parser.add_argument("--arm", required=True, help="an arm trained there with bn")
    parser.add_argument("--modes", nargs="+", default=["running", "recalibrated", "median", "batch:all", "batch:features",
                                                       "batch:attention", "batch:heads"])
    parser.add_argument("--batch", type=int, default=32, help="frames per inference batch")
    parser.add_argument("--recal-batches", type=int, default=200)
    parser.add_argument("--out", help="write the rows as JSON here")
    args = parser.parse_args()

    import torch
    from torch.utils.data import ConcatDataset

    from advo.pipeline.sources.oracle import OracleDisparity
    from advo.vo.dataset import TripleDataset
    from advo.vo.inference import PosePredictor
    from advo.vo.skill import mean_motion
    from advo.vo.train import model_pairs

    work = Path(args.work)
    recipe, ckpt = work / "recipe.json", work / args.arm / "model.pt"
    for path in (recipe, ckpt):
        if not path.is_file():
            print(f"error: {path}: not found (run tools/bench_vo_recipe.py --work {work} --arms {args.arm} first)", file=sys.stderr)
            return 2
    split = json.loads(recipe.read_text())
    world = work / "world"
    state = torch.load(ckpt, weights_only=True, map_location="cpu")
    size = tuple(state["net"]["input_size"])
    reference = mean_motion([poses_of(world, s) for s in split["train"]])
    train_set = None  # built once, for the modes that re-estimate statistics on training batches
    rows = []
    for mode in args.modes:
        predictor = PosePredictor.from_checkpoint(ckpt, device="cpu")
        if not batch_norms(predictor.net, "all"):
            raise SystemExit(f"{ckpt}: no BatchNorm in this net (trained without net.norm=batch)")
        if mode in ("recalibrated", "median"):
            if train_set is None:
                oracle = OracleDisparity(world, size)
                train_set = ConcatDataset([TripleDataset(oracle.sequence(s), poses_of(world, s), True, size, s) for s in split["train"]])
            pairs = model_pairs(predictor.net.config, True, bool(predictor.net.config.time_symmetric))
            recalibrate(predictor.net, train_set, args.recal_batches, pairs, median=mode == "median")
        elif mode.startswith("batch:"):
            use_batch_statistics(predictor.net, mode.split(":", 1)[1])
        elif mode != "running":
            raise SystemExit(f"--modes: unknown mode {mode!r} (running, recalibrated, median, batch:GROUP)")
        row = {"mode": mode, **skill_of(predictor, world, split["validation"], reference, size, batch_size=args.batch)}
        rows.append(row)
        print(f"{mode:18s} forward skill {row['forward_skill']:7.3f}  yaw skill {row['yaw_skill']:6.3f}  "
              f"trans err {row['trans_err_m']:.3f} m  rot err {row['rot_err_deg']:.3f} deg  yaw gain {row['yaw_gain']:.3f}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
