"""``advo vo train``: an AD-VO variant trained on triples of KITTI-layout sequences.

`main(conf, out_dir, inputs, resume)`: triples of the ``conf.data.train`` sequences (frames and poses
from `pipeline.sources.vo_inputs`) -> `vo.train.train` -> ``OUT/model.pt``. ``OUT/inputs.json`` records
the inputs (absolute paths), so a ``--resume`` needs only the flags that change.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from depth.engine.atomic import atomic_write_text
from depth.engine.checkpoint import training_checkpoint
from depth.engine.ranges import check_value
from depth.errors import InputError
from pipeline.sources.vo_inputs import VOInputs, load_poses, open_frames

if TYPE_CHECKING:
    from vo.train import VOTrainConfig

log = logging.getLogger(__name__)

INPUTS_FILE = "inputs.json"


def build_triples(conf, names, inputs: VOInputs):
    """ConcatDataset of one `vo.dataset.TripleDataset` per sequence of ``names``."""
    from torch.utils.data import ConcatDataset

    from vo.dataset import TripleDataset

    size = tuple(conf.net.input_size)
    parts = []
    for name in names:
        frames = open_frames(conf.net.input, name, inputs, size)
        poses = load_poses(name, inputs)
        if len(poses) != len(frames):
            raise InputError(f"sequence {name}: {len(frames)} frames but {len(poses)} ground-truth poses")
        parts.append(TripleDataset(frames, poses, conf.skip_ordering, size, name))
    return ConcatDataset(parts)


def _merge_inputs(out_dir: Path, inputs: VOInputs, resume: bool) -> VOInputs:
    """On resume, inputs not given again come from the run's ``inputs.json``."""
    path = out_dir / INPUTS_FILE
    if not (resume and path.is_file()):
        return inputs
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise InputError(f"{path}: not valid JSON") from None
    defaults = asdict(VOInputs())
    return VOInputs(**{k: v if v != defaults[k] else saved.get(k, v) for k, v in asdict(inputs).items()})


def _absolute(inputs: VOInputs) -> VOInputs:
    """Paths made absolute, so that ``inputs.json`` still works from another working directory."""
    paths = {k: str(Path(v).resolve()) for k in ("data", "cache", "oracle", "poses") if (v := getattr(inputs, k))}
    return VOInputs(**{**asdict(inputs), **paths})


def main(conf: VOTrainConfig, out_dir: str | Path, inputs: VOInputs, resume: bool = False,
         max_steps: int | None = None) -> Path:
    """Train the variant ``conf``; returns ``OUT/model.pt``. Refuses to overwrite a run."""
    from depth.engine import distributed
    from vo.train import train

    check_value("max_steps", max_steps, ">=1")
    out_dir = Path(out_dir)
    training_checkpoint(out_dir, resume)  # checked before the data is opened; the trainer keeps the same rule
    inputs = _absolute(_merge_inputs(out_dir, inputs, resume))
    train_set = build_triples(conf, conf.data.train, inputs)
    val_set = build_triples(conf, conf.data.val, inputs) if conf.data.val else None
    log.info("vo train %s: %d triples from %s%s", conf.variant, len(train_set), ", ".join(conf.data.train),
             f"; validation {len(val_set)} triples from {', '.join(conf.data.val)}" if val_set else "")
    if distributed.is_main_process():  # the process group does not exist yet
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out_dir / INPUTS_FILE, json.dumps(asdict(inputs), indent=2) + "\n")
    try:
        return train(conf, train_set, out_dir, val_set=val_set, resume=resume, max_steps=max_steps)
    finally:
        distributed.shutdown()
