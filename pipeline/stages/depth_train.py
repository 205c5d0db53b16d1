"""``advo depth train``: the disparity network trained on stereo pairs of KITTI / the synthetic world.

`main(DepthTrainStageConfig, out_dir, resume)`: stereo pairs (`pipeline.data.stereo_pairs`) ->
`depth.train.train` -> ``out_dir/model.pt`` (+ checkpoints, history, ``config.yaml``). The run folder is
an argument, not a config key: ``config.yaml`` holds the data and training settings only, and a
``--resume`` compares them with the run's own.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from depth.engine.checkpoint import training_checkpoint
from depth.engine.config import config_differences, load_yaml, save_config, to_dict
from depth.errors import InputError
from depth.train import DepthTrainConfig
from pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, rig_meta


@dataclass(frozen=True)
class DepthTrainStageConfig:
    data: StereoDataConfig = field(default_factory=StereoDataConfig)
    train: DepthTrainConfig = field(default_factory=DepthTrainConfig)


def main(conf: DepthTrainStageConfig, out_dir: str | Path, resume: bool = False) -> Path:
    """Train the network on ``conf.data``; returns ``out_dir/model.pt``. Refuses to overwrite a run."""
    from depth.engine import distributed
    from depth.engine.device import resolve_device
    from depth.engine.precision import resolve_precision
    from depth.train import train

    # The saved config records the precision that runs (auto -> bf16 here), so a resume keeps it.
    precision = resolve_precision(conf.train.precision, resolve_device(conf.train.device), conf.train.channels_last)
    conf = replace(conf, train=replace(conf.train, precision=precision.name))
    out_dir = Path(out_dir)
    training_checkpoint(out_dir, resume)  # checked before the data is opened; the trainer keeps the same rule
    dataset = StereoPairDataset.from_config(conf.data, (conf.train.width, conf.train.height))
    if len(dataset) == 0:
        raise InputError(f"{conf.data.root}: no stereo pairs selected")
    meta = rig_meta(dataset.sequences, conf.data.cams) | {"sequences": [s.name for s in dataset.sequences]}
    saved = out_dir / "config.yaml"
    if resume and saved.is_file():
        changed = config_differences(load_yaml(saved), to_dict(conf))  # data and training config alike
        if changed:  # never rewrite the run's config
            raise InputError(f"{saved}: resuming with another config than the run's own (differs in {', '.join(changed[:4])}); drop the changed flags")
    elif distributed.is_main_process():
        save_config(conf, saved)
    try:
        return train(conf.train, dataset, out_dir, resume=resume, meta=meta)
    finally:
        distributed.shutdown()
