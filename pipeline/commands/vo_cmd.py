"""`advo vo train | run | variants`: stage three (AD-VO) on its own."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision, add_sequences

HELP = "train AD-VO (and its ablations) on disparity/RGB/flow, run it into KITTI/TUM trajectories"
DESCRIPTION = """Stage three: AD-VO, frame-to-frame odometry from attentive disparity maps (Lee et al.).

  advo vo train --config ad-vo --cache CACHE_DIR --data KITTI_ROOT --out runs/ad-vo
  advo vo train --config ad-vo --oracle SYNTH_ROOT --seq 00 01 --epochs 5 --lr 1e-4 --out runs/oracle
  advo vo train --config rgb-vo --data SYNTH_ROOT --out runs/rgb-vo
  torchrun --nproc_per_node 4 -m advo.pipeline.cli vo train --config ad-vo --cache C --data R --out runs/ad-vo
  advo vo train --out runs/ad-vo --resume
  advo vo run --ckpt runs/ad-vo/model.pt --cache CACHE_DIR --seq 08 09 10 --out runs/ad-vo/poses --attention att/
  advo eval --gt KITTI_ROOT/poses --pred runs/ad-vo/poses --seq 08 09 10

Configs: a shipped variant name (`advo vo variants`) or a YAML file; defaults in code <- --config <- the
flags below <- --set key=value (dotted keys, YAML values). The resolved config is saved in OUT/config.yaml
(under `train`, beside the `inputs`); --resume starts from it.
Inputs by the net's kind: disparity from --cache (advo cache) or --oracle (a synthetic root's exact depth);
rgb and flow from the images under --data. Ground-truth poses: --poses DIR, else those of --data / --oracle.
Options beyond the paper's (off in the paper configs): --set normalise_targets=true (heads regress targets
scaled by their training mean/std), --set time_reversal=true (every pair also trained backwards; the net then
reads pairs both ways), --set net.norm=batch, --set optim.schedule=cosine (per-step warm-up + cosine).
--config shipped is the recipe of the shipped weights: AD-VO with all four.
"""


def _add_inputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache", metavar="DIR", help="disparity cache written by `advo cache` (disparity nets)")
    p.add_argument("--oracle", metavar="ROOT", help="synthetic-world root: disparity from its exact depth (disparity nets)")
    p.add_argument("--data", metavar="ROOT", help="KITTI-layout root: images (rgb/flow nets), poses and times")
    p.add_argument("--cam", type=int, default=2, help="camera (default 2)")
    p.add_argument("--device", help="auto (default), cpu, cuda, cuda:N")
    p.add_argument("--workers", type=int, help="DataLoader workers")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="vo_command", metavar="ACTION", required=True)
    t = sub.add_parser("train", help="train a variant on triples (t, t+1, t+2) with Eq. 1 targets",
                       description="Train an AD-VO variant. Writes OUT/model.pt (the net), OUT/checkpoints/last.pt "
                       "(full state, every epoch and every checkpoint_every steps), OUT/config.yaml (the training config "
                       "under `train`, the inputs under `inputs`) and OUT/metrics.jsonl.")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--config", metavar="NAME_OR_YAML", help="shipped variant (ad-vo, d-vo-so, d-vo-noso, rgb-vo, flow-vo), shipped (the shipped weights' recipe) or a YAML file")
    t.add_argument("--resume", action="store_true", help="continue OUT/checkpoints/last.pt (config and inputs from OUT unless given)")
    t.add_argument("--poses", metavar="DIR", help="folder of NN.txt ground-truth poses")
    add_sequences(t, "sequences", "training sequences (data.train; default 00-07)")
    t.add_argument("--epochs", type=int)
    t.add_argument("--batch-size", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--seed", type=int)
    t.add_argument("--deterministic", action="store_true", default=None, help="deterministic kernels (exact resume)")
    add_precision(t, legacy="--no-amp")
    t.add_argument("--max-steps", type=int, help="stop after this many optimiser steps in total (a checkpoint is saved; --resume continues)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value (YAML syntax), repeatable")
    _add_inputs(t)

    r = sub.add_parser("run", help="trajectory of sequences: OUT/SEQ.txt (KITTI), OUT/SEQ_tum.txt, OUT/SEQ_run.json",
                       description="Predict every consecutive frame pair, integrate from the identity (Eq. 3) and write "
                       "OUT/SEQ.txt (12 values per frame, for advo eval / the devkit), OUT/SEQ_tum.txt (TUM, for evo) "
                       "and OUT/SEQ_run.json (frames per second). The input kind comes from the checkpoint.")
    r.add_argument("--ckpt", required=True, help="VO checkpoint (OUT/model.pt or a checkpoints/*.pt)")
    add_sequences(r, "seq", "sequence name(s)", required=True)
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--attention", metavar="DIR", help="write attention overlays DIR/SEQ/%%06d.png (AD-VO nets)")
    r.add_argument("--batch-size", type=int, default=32, help="frames per forward pass (default 32)")
    r.add_argument("--symmetric", action=argparse.BooleanOptionalAction, default=None,
                   help="read each pair both ways and average (default: as the checkpoint was trained; see time_reversal)")
    add_precision(r, legacy="--amp")
    _add_inputs(r)

    sub.add_parser("variants", help="list the shipped configs (one per row of the paper's Table 2, then the shipped weights' recipe)")


def _overrides(pairs: list[str]) -> dict:
    from advo.depth.engine.config import parse_set_overrides

    return parse_set_overrides(pairs)


def _inputs(args):
    from advo.pipeline.sources.vo_inputs import VOInputs

    return VOInputs(data=args.data, cache=args.cache, oracle=args.oracle, poses=getattr(args, "poses", None), cam=args.cam)


def _train(args) -> int:
    from pathlib import Path

    from advo.depth.engine.config import resolve_config, to_dict
    from advo.pipeline.stages import vo_train
    from advo.vo.train_config import VOTrainConfig
    from advo.vo.variants import config_path

    config = config_path(args.config) if args.config else None
    saved = vo_train.saved_run_config(args.out) if args.resume and config is None else None
    flags = {"data.train": args.sequences, "epochs": args.epochs, "batch_size": args.batch_size, "optim.lr": args.lr,
             "seed": args.seed, "deterministic": args.deterministic, "precision": args.precision, "device": args.device,
             "data.num_workers": args.workers}
    if saved is not None:  # the run's own config, under the flags given again
        from advo.depth.engine.config import apply_overrides, from_dict

        data = apply_overrides(to_dict(saved[0]), flags | _overrides(args.overrides))
        train_conf = from_dict(VOTrainConfig, data, str(Path(args.out) / vo_train.CONFIG_FILE))
    else:
        train_conf = resolve_config(VOTrainConfig, config, flags | _overrides(args.overrides))
    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    check_device(train_conf.device)
    check_writable_dir(args.out, "run folder")
    conf = vo_train.VOTrainStageConfig(train=train_conf, inputs=_inputs(args), out=args.out, resume=args.resume,
                                       max_steps=args.max_steps)
    path = vo_train.main(conf)
    from advo.depth.engine.distributed import is_main_process

    if is_main_process():
        print(path)
    return 0


def _run(args) -> int:
    from pathlib import Path

    from advo.pipeline.commands.common import check_device
    from advo.pipeline.data.outputs import check_writable_dir

    check_device(args.device)
    check_writable_dir(args.out)
    if args.attention:
        check_writable_dir(args.attention, "--attention folder")
    from advo.pipeline.stages import vo_run

    conf = vo_run.VORunConfig(ckpt=args.ckpt, seqs=tuple(args.seq), out=args.out, inputs=_inputs(args),
                              attention=args.attention, batch_size=args.batch_size, num_workers=args.workers or 0,
                              device=args.device or "auto", precision=args.precision or "auto", symmetric=args.symmetric)
    out = vo_run.main(conf)
    for seq in conf.seqs:
        print(out / f"{seq}.txt")
    return 0


def _variants() -> int:
    from advo.vo.variants import CONFIG_DIR, SHIPPED, VARIANTS

    import yaml

    for name in (*VARIANTS, SHIPPED):
        data = yaml.safe_load((CONFIG_DIR / f"{name}.yaml").read_text())
        net = data.get("net", {})
        print(f"{name:10s} input={net.get('input'):9s} attention={str(net.get('attention')).lower():5s} "
              f"skip_ordering={str(data.get('skip_ordering')).lower():5s} {CONFIG_DIR / (name + '.yaml')}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.vo_command == "train":
        return _train(args)
    if args.vo_command == "run":
        return _run(args)
    return _variants()
