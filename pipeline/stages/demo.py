"""`advo demo`: the whole pipeline on the embedded default, with no arguments and no downloads.

Synthesizes a procedural drive (a seed no shipped weight was trained on) in KITTI's odometry layout,
runs `advo.pipeline.stages.run` on it with the shipped synthetic-world weights, and prints the devkit table against
the drive's exact ground truth. Everything goes under ``out`` (default ``./advo-demo``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

DEMO_SEED = 20261213  # not among the training seeds of tools/train_demo_weights.py (100..227)


@dataclass(frozen=True)
class DemoConfig:
    out: str = "advo-demo"
    frames: int = 300  # at 10 Hz and up to 15 m/s: a few hundred metres, so the devkit has 100 m+ segments
    seed: int = DEMO_SEED
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision)

    def __post_init__(self) -> None:
        from advo.depth.engine.ranges import check_ranges

        check_ranges(self, {"frames": ">=2"})  # a trajectory needs two frames


def main(conf: DemoConfig) -> Path:
    """Run the demo; returns the output folder (`table` gives its devkit table)."""
    from advo.depth.engine.checkpoint import load_checkpoint
    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision
    from advo.pipeline.stages.run import RunConfig
    from advo.pipeline.stages.run import main as run_main
    from advo.pipeline.synth import SynthConfig
    from advo.pipeline.synth import main as synth_main
    from advo.pipeline.weights import shipped

    resolve_precision(conf.precision, resolve_device(conf.device))  # a bad --device fails before synthesising
    out = Path(conf.out)
    depth_ckpt, vo_ckpt = shipped("depth.pt"), shipped("vo.pt")
    size = tuple(load_checkpoint(depth_ckpt, kind="depth")["input_size"])  # render at the net's own size
    data = out / "data"
    if not (data / "poses" / "00.txt").exists():  # the drive is deterministic: reuse it on a rerun
        synth_main(SynthConfig(out=str(data), seq="00", procedural=True, frames=conf.frames, size=size, seed=conf.seed))
    run_main(RunConfig(input=str(data), seq="00", out=str(out), depth_ckpt=str(depth_ckpt), vo_ckpt=str(vo_ckpt),
                       device=conf.device, precision=conf.precision))
    return out


def table(conf: DemoConfig) -> str:
    """The devkit table of the demo's trajectory against the drive's exact ground truth (after `main`)."""
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate, format_table

    out = Path(conf.out)
    return format_table(evaluate(EvalConfig(gt=str(out / "data" / "poses" / "00.txt"), pred=(str(out / "trajectory.txt"),))))
