"""`advo depth train | predict | eval`: stage one (the stereo-trained disparity network) on its own."""
from __future__ import annotations

import argparse

from advo.pipeline.commands.common import add_precision, add_sequences, add_size

HELP = "train, run and evaluate the stereo-trained disparity network (stage one)"
DESCRIPTION = """Stage one: Godard et al.'s left-right-consistency disparity network.

  advo depth train --data SYNTH_ROOT --seq 00 01 --encoder lite --size 320 96 --epochs 10 --out runs/depth
  torchrun --nproc_per_node 4 -m advo.pipeline.cli depth train --config depth.yaml --out runs/depth   # multi-GPU
  advo depth train --out runs/depth --resume
  advo depth predict --ckpt runs/depth/model.pt --input ../shared/kitti/real/sequences/00 --out pred/
  advo depth eval --ckpt runs/depth/model.pt --data SYNTH_ROOT --seq 08 09 10 --garg-crop

Config: defaults in code <- --config YAML <- the flags below <- --set key=value (dotted keys, e.g.
--set train.loss.lr_weight=0.5); the resolved config is saved next to the outputs.
"""


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="YAML", help="YAML config file (keys as in the saved config.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value (YAML syntax), repeatable")
    p.add_argument("--device", help="auto (default), cpu, cuda, cuda:N")


def _add_inference(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    add_precision(p)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="depth_command", metavar="ACTION", required=True)
    t = sub.add_parser("train", help="train on stereo pairs (KITTI odometry/raw layouts or the synthetic world)",
                       description="Train on rectified stereo pairs. Writes OUT/model.pt, OUT/checkpoints/last.pt "
                       "(every epoch), OUT/history.jsonl and OUT/config.yaml.")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--resume", action="store_true", help="continue OUT/checkpoints/last.pt with the run's config")
    t.add_argument("--data", help="data root (data.root)")
    add_sequences(t, "sequences", "sequence / drive names (data.sequences); default: all")
    t.add_argument("--cams", nargs=2, type=int, metavar=("LEFT", "RIGHT"), help="stereo cameras (default 2 3)")
    t.add_argument("--encoder", choices=["vgg", "resnet18", "resnet50", "lite"], help="train.model.encoder (default vgg)")
    t.add_argument("--encoder-weights", metavar="FILE", help="state dict for the encoder (e.g. torchvision ImageNet ResNet)")
    t.add_argument("--init", metavar="CKPT", help="start from this trained depth net's weights (fine-tuning, e.g. the "
                   "shipped pipeline/weights/depth.pt on your own stereo pairs; train.init_weights)")
    add_size(t, "training size, WxH or W H (default 512x256)")
    t.add_argument("--epochs", type=int)
    t.add_argument("--batch-size", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--lr-schedule", choices=["step", "cosine"],
                   help="step: Godard's halvings at 60 %% and 80 %% of the steps (default); cosine: warm-up, then cosine to 0")
    t.add_argument("--full-resolution-loss", dest="full_resolution", action="store_true", default=None,
                   help="Monodepth2's full-resolution photometric loss for every scale (train.loss.full_resolution)")
    t.add_argument("--max-steps-per-epoch", type=int)
    t.add_argument("--workers", type=int, help="DataLoader workers")
    t.add_argument("--seed", type=int)
    t.add_argument("--deterministic", action="store_true", default=None, help="deterministic kernels (exact resume)")
    t.add_argument("--tensorboard", action="store_true", default=None, help="TensorBoard logs in OUT/tensorboard")
    add_precision(t, legacy="--no-amp")
    _add_common(t)

    p = sub.add_parser("predict", help="disparity (pixels, .npy), depth (.npy) and coloured previews per frame",
                       description="Predict every frame of a KITTI sequence/raw drive, a folder of images, one image or a video "
                       "(decoded once into OUT/frames/). "
                       "Writes OUT/disparity/*.npy (float32 pixels at input resolution), OUT/preview/*.png and, with a "
                       "calibration, OUT/depth/*.npy (metres = fx * baseline / disparity).")
    p.add_argument("--ckpt", required=True, help="depth checkpoint (model.pt or checkpoints/last.pt)")
    p.add_argument("--input", required=True, help="sequence folder, KITTI root (+ --seq), image folder, image or video file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seq", help="sequence under a KITTI root")
    p.add_argument("--cam", type=int, help="camera (default 2, or 0 for grey-only sequences)")
    p.add_argument("--calib", help="KITTI calib.txt for plain images and videos (enables depth/)")
    p.add_argument("--baseline", type=float, help="stereo baseline in metres for depth (default: the training rig's)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--max-frames", type=int, metavar="N", help="only the first N frames of the input (a video decodes only those)")
    p.add_argument("--no-post-process", dest="post_process", action="store_false", default=None,
                   help="skip Godard's mirror blending (half the compute)")
    p.add_argument("--no-previews", dest="previews", action="store_false", default=None)
    _add_inference(p)

    e = sub.add_parser("eval", help="abs rel, sq rel, RMSE, RMSE log, d<1.25^k against ground-truth depth",
                       description="Evaluate against the synthetic world's exact depth, KITTI velodyne scans projected "
                       "with the raw calibration, or KITTI 2015 disparities. Metric depth, no median scaling by default.")
    e.add_argument("--ckpt", required=True)
    e.add_argument("--data", required=True, help="synthetic world / KITTI root or sequence folder, or a KITTI 2015 folder")
    add_sequences(e, "sequences", "sequences to evaluate (default: the one at --data, or every one under it)")
    e.add_argument("--gt", choices=["auto", "synthetic", "velodyne", "kitti2015"])
    e.add_argument("--cam", type=int)
    e.add_argument("--stride", type=int)
    e.add_argument("--max-frames", type=int, help="per sequence")
    e.add_argument("--max-depth", dest="caps", nargs="+", type=float, metavar="M", help="caps in metres (default 80 50)")
    e.add_argument("--garg-crop", action="store_true", default=None)
    e.add_argument("--median-scaling", action="store_true", default=None)
    e.add_argument("--no-post-process", dest="post_process", action="store_false", default=None)
    e.add_argument("--baseline", type=float)
    e.add_argument("--batch-size", type=int)
    e.add_argument("--out", help="folder for metrics.json")
    _add_inference(e)


def _overrides(pairs: list[str]) -> dict:
    from advo.depth.engine.config import parse_set_overrides

    return parse_set_overrides(pairs)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from advo.depth.engine.config import resolve_config
    from advo.pipeline.commands.common import check_device, flag
    from advo.pipeline.data.outputs import check_writable_dir

    if args.depth_command == "train":
        from advo.depth.engine.distributed import is_main_process
        from advo.pipeline.stages import depth_train

        flags = {"data.root": args.data, "data.sequences": args.sequences, "data.cams": args.cams,
                 "train.model.encoder": args.encoder, "train.model.encoder_weights": args.encoder_weights,
                 "train.init_weights": args.init,
                 "train.width": args.size[0] if args.size else None, "train.height": args.size[1] if args.size else None,
                 "train.epochs": args.epochs, "train.batch_size": args.batch_size, "train.lr": args.lr,
                 "train.lr_schedule": args.lr_schedule, "train.loss.full_resolution": args.full_resolution,
                 "train.max_steps_per_epoch": args.max_steps_per_epoch, "train.num_workers": args.workers,
                 "train.seed": args.seed, "train.deterministic": args.deterministic, "train.tensorboard": args.tensorboard,
                 "train.precision": args.precision, "train.device": args.device, "out": args.out,
                 "resume": flag(args, "resume")}  # a store_true's False must not beat a config's resume: true
        config = args.config
        if args.resume and config is None and (Path(args.out) / "config.yaml").is_file():
            config = Path(args.out) / "config.yaml"  # the run's own config
        conf = resolve_config(depth_train.DepthTrainStageConfig, config, flags | _overrides(args.overrides))
        check_device(conf.train.device)
        check_writable_dir(args.out, "run folder")
        model = depth_train.main(conf)
        if is_main_process():
            print(model)
        return 0
    if args.depth_command == "predict":
        from advo.pipeline.stages import depth_predict

        flags = {"ckpt": args.ckpt, "input": args.input, "out": args.out, "seq": args.seq, "cam": args.cam,
                 "calib": args.calib, "baseline": args.baseline, "batch_size": args.batch_size,
                 "max_frames": args.max_frames, "post_process": args.post_process, "previews": args.previews,
                 "device": args.device, "precision": args.precision}
        conf = resolve_config(depth_predict.DepthPredictConfig, args.config, flags | _overrides(args.overrides))
        check_device(conf.device)
        check_writable_dir(conf.out)
        print(depth_predict.main(conf))
        return 0
    from advo.pipeline.stages import depth_eval

    flags = {"ckpt": args.ckpt, "data": args.data, "sequences": args.sequences, "gt": args.gt, "cam": args.cam,
             "stride": args.stride, "max_frames": args.max_frames, "caps": args.caps, "garg_crop": args.garg_crop,
             "median_scaling": args.median_scaling, "post_process": args.post_process, "baseline": args.baseline,
             "batch_size": args.batch_size, "out": args.out, "device": args.device, "precision": args.precision}
    conf = resolve_config(depth_eval.DepthEvalConfig, args.config, flags | _overrides(args.overrides))
    check_device(conf.device)
    if conf.out:
        check_writable_dir(conf.out)
    print(depth_eval.format_report(depth_eval.evaluate(conf)))
    return 0
