"""``advo vo run``: trajectories of a trained AD-VO net (stage three, inference).

- `main(VORunConfig) -> OUT`: every consecutive pair of each sequence -> Eq. 3 trajectory -> ``OUT/SEQ.txt``
  (KITTI, 12 values per frame), ``OUT/SEQ_tum.txt`` (TUM), ``OUT/SEQ_run.json`` (frames, seconds, frames
  per second), ``OUT/vo_run_config.yaml`` and, with ``attention``, one coloured overlay per frame.

Where frames, poses and timestamps come from: `advo.pipeline.sources.vo_inputs` (`VOInputs`).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.pipeline.sources.vo_inputs import VOInputs, open_frames, timestamps

log = logging.getLogger(__name__)


def seq_name(name) -> str:
    """KITTI's two-digit form of a numeric sequence name ("9" -> "09"); other names unchanged."""
    name = str(name)
    return name.zfill(2) if name.isdigit() else name


@dataclass(frozen=True)
class VORunConfig:
    """``advo vo run``: trajectories of ``seqs`` by the VO checkpoint ``ckpt``, written under ``out``.

    ``attention``: a folder for attention overlays (``ATTENTION/SEQ/%06d.png``, AD-VO nets only)."""

    ckpt: str = ""
    seqs: tuple[str, ...] = ()
    out: str = ""
    inputs: VOInputs = field(default_factory=VOInputs)
    attention: str | None = None
    batch_size: int = 32
    num_workers: int = 0
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision); saved resolved
    symmetric: bool | None = None  # read pairs both ways (`advo.vo.inference`); None: as the net was trained; saved resolved
    progress: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, {"batch_size": ">=1", "num_workers": ">=0"})
        object.__setattr__(self, "seqs", tuple(seq_name(s) for s in self.seqs))


def main(conf: VORunConfig) -> Path:
    """Every sequence of ``conf.seqs`` -> ``OUT/SEQ.txt`` (KITTI), ``OUT/SEQ_tum.txt``, ``OUT/SEQ_run.json``;
    the resolved config goes to ``OUT/vo_run_config.yaml`` once all are written. Returns ``OUT``."""
    from advo.depth.engine.config import save_config
    from advo.vo.inference import PosePredictor

    if not conf.ckpt or not conf.seqs or not conf.out:
        raise InputError("vo run: a checkpoint, at least one sequence and an output folder are needed")
    predictor = PosePredictor.from_checkpoint(conf.ckpt, conf.device, precision=conf.precision, symmetric=conf.symmetric)
    if conf.attention is not None and not predictor.has_attention:
        raise InputError(f"{conf.ckpt}: this {predictor.config.input} net has no attention block (--attention needs an AD-VO checkpoint)")
    conf = replace(conf, precision=predictor.precision.name, symmetric=predictor.symmetric)
    if predictor.input_kind == "disparity" and conf.inputs.cache:
        from advo.pipeline.cache import DisparityCache
        from advo.pipeline.cache.provenance import warn_mismatches

        warn_mismatches(predictor.trained_on, DisparityCache(conf.inputs.cache).identity, conf.ckpt, log)
    out = Path(conf.out)
    for seq in conf.seqs:
        _run_sequence(predictor, conf, seq, out)
    save_config(conf, out / "vo_run_config.yaml")  # not config.yaml: OUT may be the training run's folder
    return out


def _run_sequence(predictor, conf: VORunConfig, seq: str, out: Path) -> Path:
    from advo.vo.pose_io import write_kitti_poses, write_tum

    frames = open_frames(predictor.input_kind, seq, conf.inputs, predictor.input_size)
    if len(frames) < 2:
        raise InputError(f"sequence {seq}: {len(frames)} frame(s), need at least 2")
    writer = None
    if conf.attention is not None:
        from advo.pipeline.plots.attention import AttentionWriter

        writer = AttentionWriter(Path(conf.attention) / seq, predictor.input_kind)
    started = time.perf_counter()
    poses = predictor.run_sequence(frames, conf.batch_size, conf.num_workers, on_attention=writer, progress=conf.progress)
    seconds = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    path = write_kitti_poses(out / f"{seq}.txt", poses)
    write_tum(out / f"{seq}_tum.txt", poses, timestamps(seq, len(poses), conf.inputs))
    stats = {"sequence": seq, "frames": len(poses), "seconds": round(seconds, 4), "fps": round(len(poses) / seconds, 2),
             "batch_size": conf.batch_size, "device": str(predictor.device), "precision": predictor.precision.name,
             "input": predictor.input_kind, "attention_maps": writer is not None, "checkpoint": str(conf.ckpt)}
    atomic_write_text(out / f"{seq}_run.json", json.dumps(stats, indent=2) + "\n")
    log.info("vo run %s: %d frames in %.2f s (%.1f frames/s, batch %d, %s)%s", seq, len(poses), seconds, stats["fps"],
             conf.batch_size, predictor.device, " incl. attention overlays" if writer else "")
    return path
