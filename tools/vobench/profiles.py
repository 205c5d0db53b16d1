"""The benchmark's budgets (smoke / mini / full), their flag overrides and the work they plan."""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace

from world_slices import slice_starts  # tools/ is on sys.path (the scripts put it there)

from .sequences import TEST_SEQS, TRAIN_SEQS


@dataclass(frozen=True)
class Profile:
    """Everything that decides the numbers (saved in WORK/benchmark.json; --resume must match it).

    ``train_frames``/``train_slices``: frames per slice and slices per trajectory 00-07 (frames None:
    each whole trajectory, one slice); ``test_frames``: the first frames of 08, 09, 10 (None: whole).
    ``depth_steps``: cap of optimiser steps per depth epoch (None: every pair once per epoch).
    """

    name: str
    size: tuple[int, int]
    train_frames: int | None
    train_slices: int
    test_frames: tuple[int | None, int | None, int | None]
    depth_encoder: str
    depth_epochs: int
    depth_steps: int | None
    depth_lr: float
    depth_batch: int
    vo_epochs: int
    vo_lr: float
    vo_lr_step: int
    vo_batch: int
    workers: int  # DataLoader workers of the training stages
    speed_seconds: float  # timing window per speed measurement
    e2e_frames: int  # frames of the end-to-end speed run
    # (dotted VOTrainConfig key, value) pairs applied to every learned row alike (--vo-set), e.g. a recipe
    vo_overrides: tuple[tuple[str, object], ...] = ()


PROFILES = {
    # A few frames per slice, 4 depth steps, one VO epoch (14 steps of 8 triples per row); the test
    # sequences just pass 100 m so that the devkit has sub-sequences to score. Checks the plumbing only
    # (and measures the rates `project` scales to the other profiles).
    "smoke": Profile("smoke", (320, 96), train_frames=16, train_slices=1, test_frames=(150, 125, 140),
                     depth_encoder="lite", depth_epochs=1, depth_steps=4, depth_lr=2e-4, depth_batch=8,
                     vo_epochs=1, vo_lr=5e-4, vo_lr_step=1, vo_batch=8, workers=0, speed_seconds=1.5, e2e_frames=12),
    # One hour on 2 CPU cores: 6 x 150-frame slices of each of 00-07 (7200 training frames), 08/09/10 up
    # to 930/800/980 frames (879/830/824 m: every devkit length 100..800 m exists), lite depth net 1000
    # steps of 8, every VO row 2 epochs (1776 steps of 8) at lr 5e-4 halved after the first. VO training
    # is most of the hour. The step budget is fixed by the hour; it is spent on 3x more distinct frames
    # rather than 3x more epochs over 2 slices per trajectory, because with 2400 frames the VO nets
    # memorised their training streets (training loss down, no skill on 08-10).
    "mini": Profile("mini", (320, 96), train_frames=150, train_slices=6, test_frames=(930, 800, 980),
                    depth_encoder="lite", depth_epochs=5, depth_steps=200, depth_lr=2e-4, depth_batch=8,
                    vo_epochs=2, vo_lr=5e-4, vo_lr_step=1, vo_batch=8, workers=1, speed_seconds=6.0, e2e_frames=80),
    # A GPU: whole trajectories, 640x192, Godard's vgg (30 of his 50 epochs), the paper's VO schedule
    # (Adam 1e-5 halved every 5 epochs, 30 epochs, batch 8).
    "full": Profile("full", (640, 192), train_frames=None, train_slices=1, test_frames=(None, None, None),
                    depth_encoder="vgg", depth_epochs=30, depth_steps=None, depth_lr=1e-4, depth_batch=8,
                    vo_epochs=30, vo_lr=1e-5, vo_lr_step=5, vo_batch=8, workers=6, speed_seconds=10.0, e2e_frames=300),
}


def resolve_profile(args) -> Profile:
    """``args.profile`` with the override flags of `tools/benchmark_vo.py` that are set (0: None)."""
    from advo.pipeline.data.sizes import parse_size

    prof = PROFILES[args.profile]
    changes = {}
    if args.size:
        changes["size"] = parse_size(args.size)
    for name in ("train_slices", "depth_encoder", "depth_epochs", "vo_epochs", "vo_lr", "vo_lr_step"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.train_frames is not None:
        changes["train_frames"] = args.train_frames or None
    if args.depth_steps is not None:
        changes["depth_steps"] = args.depth_steps or None
    if args.test_frames is not None:
        changes["test_frames"] = tuple(n or None for n in args.test_frames)
    if getattr(args, "vo_set", None):
        from advo.depth.engine.config import parse_set_overrides

        changes["vo_overrides"] = tuple(sorted(parse_set_overrides(args.vo_set).items()))
    return replace(prof, **changes)


def profile_settings(prof: Profile, kitti: str | None) -> dict:
    """The settings WORK/benchmark.json keeps of a run (JSON: tuples as lists, as they read back)."""
    settings = {"profile": prof.name, **asdict(prof), "kitti": kitti}
    return json.loads(json.dumps(settings))


def profile_from_settings(settings: dict) -> Profile:
    """The `Profile` of a run's saved `profile_settings` (lists back to tuples; keys of later releases
    missing from an older run take their defaults)."""
    values = {}
    for f in fields(Profile):
        value = settings.get(f.name, f.default)
        if f.name == "vo_overrides":
            value = tuple(tuple(pair) for pair in value)
        values[f.name] = tuple(value) if isinstance(value, list) else value
    return Profile(**values)


def train_plan(prof: Profile, lengths: dict[str, int]) -> list[tuple[str, str, int, int, int]]:
    """(name, KITTI trajectory, start, frames, seed) of every training slice of 00-07."""
    plan = []
    for k, seq in enumerate(TRAIN_SEQS):
        n = lengths[seq]
        if prof.train_frames is None or prof.train_frames >= n:
            plan.append((seq, seq, 0, n, 100 + k))  # whole trajectory, named as KITTI names it
            continue
        for s, start in enumerate(slice_starts(n, prof.train_frames, prof.train_slices)):
            plan.append((f"1{k:02d}{s}", seq, start, prof.train_frames, 100 + k * prof.train_slices + s))
    return plan


def test_plan(prof: Profile, lengths: dict[str, int]) -> list[tuple[str, int]]:
    """(name, frames from frame 0) of 08, 09, 10."""
    return [(s, lengths[s] if n is None else min(n, lengths[s])) for s, n in zip(TEST_SEQS, prof.test_frames)]


def workload(prof: Profile, lengths: dict[str, int]) -> dict[str, int]:
    """Units of work of a profile on the synthetic world (what `project` multiplies rates by)."""
    train = [f for _, _, _, f, _ in train_plan(prof, lengths)]
    test = [f for _, f in test_plan(prof, lengths)]
    batches = math.ceil(sum(train) / prof.depth_batch)
    steps = prof.depth_epochs * (batches if prof.depth_steps is None else min(batches, prof.depth_steps))
    return {"train_frames": sum(train), "test_frames": sum(test), "synth_frames": sum(train) + sum(test),
            "depth_steps": steps, "depth_images": steps * prof.depth_batch,
            "triples_per_epoch": sum(f - 2 for f in train), "vo_epochs": prof.vo_epochs}
