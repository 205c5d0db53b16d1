"""A run's inputs: the synthetic world (`advo synth`), the depth net (`advo depth train`), its disparity
cache (`advo cache`). Each step is skipped when its output exists."""
from __future__ import annotations

import json
from pathlib import Path

from .profiles import Profile
from .sequences import SHARED
from .state import State, clock


def _complete_sequence(seq_dir: Path, frames: int) -> bool:
    """Every image and depth PNG of a rendered sequence is there (synth writes them atomically)."""
    return all(len(list((seq_dir / f"{kind}_{cam}").glob("*.png"))) >= frames
               for kind in ("image", "depth") for cam in (2, 3)) and (seq_dir / "calib.txt").is_file()


def synthesize(state: State, data: Path, plan: list[tuple[str, str, int, int, int]], size, workers: int) -> None:
    """Render every (name, KITTI trajectory, start, frames, seed) of ``plan`` into ``data``."""
    from advo.pipeline.synth import SynthConfig
    from advo.pipeline.synth import main as synth_main

    for name, traj, start, frames, seed in plan:
        if _complete_sequence(data / "sequences" / name, frames) and (data / "poses" / f"{name}.txt").is_file():
            continue
        t0 = clock()
        synth_main(SynthConfig(out=str(data), seq=name, trajectory=str(SHARED / "kitti" / "poses" / f"{traj}.txt"),
                               start=start, frames=frames, size=size, seed=seed, rebase=start > 0, workers=workers))
        state.record(f"synth:{name}", t0, frames=frames)


def train_depth(state: State, work: Path, data: Path, names: list[str], prof: Profile, device: str) -> Path:
    """The profile's depth net trained on sequences ``names`` -> WORK/depth/model.pt."""
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.depth_train import DepthTrainStageConfig
    from advo.pipeline.stages.depth_train import main as train_main

    out = work / "depth"
    if (out / "model.pt").is_file():
        return out / "model.pt"
    conf = resolve_config(DepthTrainStageConfig, None, {
        "data.root": str(data), "data.sequences": tuple(names),
        "train.model.encoder": prof.depth_encoder, "train.width": prof.size[0], "train.height": prof.size[1],
        "train.epochs": prof.depth_epochs, "train.lr": prof.depth_lr, "train.batch_size": prof.depth_batch,
        "train.max_steps_per_epoch": prof.depth_steps, "train.num_workers": prof.workers, "train.device": device,
        "out": str(out), "resume": (out / "checkpoints" / "last.pt").is_file(),
    })
    t0 = clock()
    model = train_main(conf)
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines() if line.strip()]
    # images seen = steps x batch (the last batch of an epoch may be short: close enough for rates)
    state.record("depth", t0, steps=history[-1]["step"], images=history[-1]["step"] * prof.depth_batch,
                 loop_seconds=round(sum(r["seconds"] for r in history), 3),
                 images_per_s=round(sum(r["images_per_s"] for r in history) / len(history), 2),
                 final_loss=history[-1]["total"])
    return model


def build_cache(state: State, work: Path, data: Path, names: list[str], depth_ckpt: Path, prof: Profile, device: str) -> Path:
    """The depth net's disparity of every left frame of ``names`` -> WORK/cache/...; returns its folder."""
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as cache_main

    recorded = state.data.get("cache_dir")
    if recorded and (Path(recorded) / "config.yaml").is_file() and "cache" in state.steps:
        return Path(recorded)
    t0 = clock()
    path = cache_main(CacheConfig(ckpt=str(depth_ckpt), data=str(data), seqs=tuple(names), out=str(work / "cache"),
                                  batch_size=16, workers=prof.workers, device=device))
    state.data["cache_dir"] = str(path)
    state.record("cache", t0, frames=frames_of(data, names))
    return path


def frames_of(data: Path, names: list[str]) -> int:
    """Frames of the sequences ``names`` in ``data``."""
    from advo.pipeline.data.kitti import open_sequence

    return sum(len(open_sequence(data, n)) for n in names)
