"""``advo depth train``: the disparity network trained on stereo pairs of KITTI / the synthetic world.

`main(DepthTrainStageConfig) -> OUT/model.pt`: stereo pairs (`advo.pipeline.data.stereo_pairs`) ->
`advo.depth.train.train` -> ``OUT/model.pt`` (+ checkpoints, history, ``OUT/config.yaml``: this config,
resolved). A resume compares the data and training settings with the run's own; only where the run is
(``out``) and ``resume`` itself may differ.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from advo.depth.engine.checkpoint import training_checkpoint
from advo.depth.engine.config import config_differences, load_yaml, save_config, to_dict
from advo.depth.errors import InputError
from advo.depth.train import DepthTrainConfig
from advo.pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, rig_meta


@dataclass(frozen=True)
class DepthTrainStageConfig:
    """``data``: the stereo pairs; ``train``: net, losses, optimiser; ``out``: the run folder;
    ``resume``: continue ``OUT/checkpoints/last.pt`` (else a run already there is refused)."""

    data: StereoDataConfig = field(default_factory=StereoDataConfig)
    train: DepthTrainConfig = field(default_factory=DepthTrainConfig)
    out: str = ""
    resume: bool = False


RUN_KEYS = ("out", "resume")  # where and how a run starts, not what it trains: free to differ on resume


def main(conf: DepthTrainStageConfig) -> Path:
    """Train the network on ``conf.data``; returns ``OUT/model.pt``. Refuses to overwrite a run."""
    from advo.depth.engine import distributed
    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision
    from advo.depth.train import train

    # The saved config records the precision that runs (auto -> bf16 here), so a resume keeps it.
    precision = resolve_precision(conf.train.precision, resolve_device(conf.train.device), conf.train.channels_last)
    conf = replace(conf, train=replace(conf.train, precision=precision.name))
    if not conf.out:
        raise InputError("depth train: a run folder (out) is needed")
    out_dir, resume = Path(conf.out), conf.resume
    training_checkpoint(out_dir, resume)  # checked before the data is opened; the trainer keeps the same rule
    dataset = StereoPairDataset.from_config(conf.data, (conf.train.width, conf.train.height))
    if len(dataset) == 0:
        raise InputError(f"{conf.data.root}: no stereo pairs selected")
    meta = rig_meta(dataset.sequences, conf.data.cams) | {"sequences": [s.name for s in dataset.sequences]}
    saved = out_dir / "config.yaml"
    if resume and saved.is_file():
        changed = config_differences(load_yaml(saved), to_dict(conf), RUN_KEYS)  # data and training config alike
        if changed:  # never rewrite the run's config
            raise InputError(f"{saved}: resuming with another config than the run's own (differs in {', '.join(changed[:4])}); drop the changed flags")
    elif distributed.is_main_process():
        save_config(conf, saved)
    try:
        return train(conf.train, dataset, out_dir, resume=resume, meta=meta)
    finally:
        distributed.shutdown()
