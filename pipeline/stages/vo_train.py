"""``advo vo train``: an AD-VO variant trained on triples of KITTI-layout sequences.

`main(VOTrainStageConfig) -> OUT/model.pt`: triples of the ``train.data.train`` sequences (frames and
poses from ``inputs``, `advo.pipeline.sources.vo_inputs`) -> `advo.vo.train.train` -> ``OUT/model.pt``.
``OUT/config.yaml`` is this config, resolved (input paths absolute), so a ``--resume`` needs only the
flags that change: inputs not given again come from it. Runs of earlier releases (``OUT/config.yaml`` of
the training settings alone beside ``OUT/inputs.json``) resume the same way.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from advo.depth.engine.checkpoint import training_checkpoint
from advo.depth.engine.config import from_dict, load_yaml, save_config
from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.pipeline.sources.vo_inputs import VOInputs, load_poses, open_frames
from advo.vo.retired import train_without_retired
from advo.vo.train_config import VOTrainConfig

log = logging.getLogger(__name__)

CONFIG_FILE = "config.yaml"
LEGACY_INPUTS_FILE = "inputs.json"  # earlier releases kept the inputs apart from the config


@dataclass(frozen=True)
class VOTrainStageConfig:
    """``train``: the variant's config (`advo.vo.train_config.VOTrainConfig`, the keys of ``--config`` / ``--set``);
    ``inputs``: where frames and poses come from; ``out``: the run folder; ``resume``: continue
    ``OUT/checkpoints/last.pt``; ``max_steps``: stop after this many optimiser steps in total."""

    train: VOTrainConfig = field(default_factory=VOTrainConfig)
    inputs: VOInputs = field(default_factory=VOInputs)
    out: str = ""
    resume: bool = False
    max_steps: int | None = None

    def __post_init__(self) -> None:
        check_ranges(self, {"max_steps": ">=1"})


def saved_run_config(out_dir: str | Path) -> tuple[VOTrainConfig, VOInputs] | None:
    """The training config and inputs a run in ``out_dir`` was started with (either layout), or None."""
    path = Path(out_dir) / CONFIG_FILE
    if not path.is_file():
        return None
    data = load_yaml(path)
    if isinstance(data, dict) and "train" in data and "inputs" in data:
        if isinstance(data["train"], dict):  # a run started while since-removed options existed
            data = {**data, "train": train_without_retired(data["train"], f"{path}: train")}
        stage = from_dict(VOTrainStageConfig, data, str(path))
        return stage.train, stage.inputs
    inputs, legacy = VOInputs(), Path(out_dir) / LEGACY_INPUTS_FILE
    if legacy.is_file():
        try:
            inputs = from_dict(VOInputs, json.loads(legacy.read_text()), str(legacy))
        except json.JSONDecodeError:
            raise InputError(f"{legacy}: not valid JSON") from None
    return from_dict(VOTrainConfig, train_without_retired(data, str(path)), str(path)), inputs


def build_triples(conf, names, inputs: VOInputs):
    """ConcatDataset of one `advo.vo.dataset.TripleDataset` per sequence of ``names``."""
    from torch.utils.data import ConcatDataset

    from advo.vo.dataset import TripleDataset

    size = tuple(conf.net.input_size)
    parts = []
    for name in names:
        frames = open_frames(conf.net.input, name, inputs, size)
        poses = load_poses(name, inputs)
        if len(poses) != len(frames):
            raise InputError(f"sequence {name}: {len(frames)} frames but {len(poses)} ground-truth poses")
        parts.append(TripleDataset(frames, poses, conf.skip_ordering, size, name))
    return ConcatDataset(parts)


def _merge_inputs(saved: VOInputs | None, inputs: VOInputs) -> VOInputs:
    """Inputs left at their defaults come from the run's saved ones (on resume)."""
    if saved is None:
        return inputs
    defaults = asdict(VOInputs())
    return VOInputs(**{k: v if v != defaults[k] else getattr(saved, k) for k, v in asdict(inputs).items()})


def _absolute(inputs: VOInputs) -> VOInputs:
    """Paths made absolute, so that the saved config still works from another working directory."""
    paths = {k: str(Path(v).resolve()) for k in ("data", "cache", "oracle", "poses") if (v := getattr(inputs, k))}
    return VOInputs(**{**asdict(inputs), **paths})


def training_inputs_record(conf: VOTrainConfig, inputs: VOInputs) -> dict | None:
    """How a disparity net's frames are made, stored in its checkpoints so that `advo run` can compare
    (`advo.pipeline.cache.provenance`); None for image nets."""
    from advo.pipeline.cache import provenance

    if conf.net.input != "disparity":
        return None
    if inputs.cache:
        from advo.pipeline.cache import DisparityCache

        cache = DisparityCache(inputs.cache)
        return provenance.training_inputs(cache.identity, cache.path.name)
    return {"kind": provenance.ORACLE_KIND}


def main(conf: VOTrainStageConfig) -> Path:
    """Train the variant ``conf.train``; returns ``OUT/model.pt``. Refuses to overwrite a run."""
    from advo.depth.engine import distributed
    from advo.vo.train import train

    if not conf.out:
        raise InputError("vo train: a run folder (out) is needed")
    out_dir = Path(conf.out)
    training_checkpoint(out_dir, conf.resume)  # checked before the data is opened; the trainer keeps the same rule
    saved = saved_run_config(out_dir) if conf.resume else None
    conf = replace(conf, inputs=_absolute(_merge_inputs(saved[1] if saved else None, conf.inputs)))
    train_conf = conf.train
    train_set = build_triples(train_conf, train_conf.data.train, conf.inputs)
    val_set = build_triples(train_conf, train_conf.data.val, conf.inputs) if train_conf.data.val else None
    log.info("vo train %s: %d triples from %s%s", train_conf.variant, len(train_set), ", ".join(train_conf.data.train),
             f"; validation {len(val_set)} triples from {', '.join(train_conf.data.val)}" if val_set else "")
    # Written by the trainer's main process once precision and target statistics are resolved. The
    # trainer compares the training settings with the checkpoint's; inputs may move between resumes.
    def write_config(resolved: VOTrainConfig) -> None:
        save_config(replace(conf, train=resolved), out_dir / CONFIG_FILE)

    try:
        return train(train_conf, train_set, out_dir, val_set=val_set, resume=conf.resume, max_steps=conf.max_steps,
                     write_config=write_config, inputs=training_inputs_record(train_conf, conf.inputs))
    finally:
        distributed.shutdown()
