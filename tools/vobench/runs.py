"""Every row's trajectories: classical baselines, learned rows trained and run (on 08-10 and on training
slices), the constant reference. Each run is skipped when its output exists."""
from __future__ import annotations

import json
from pathlib import Path

from .data import frames_of
from .profiles import Profile
from .rows import ROWS, learned_rows, vo_inputs, vo_train_conf
from .state import State, clock


def run_baselines(state: State, work: Path, data: Path, cache_dir: Path, tests: list[str]) -> None:
    """`advo baseline` of the classical rows on ``tests`` -> WORK/runs/ROW/SEQ.txt."""
    from advo.pipeline.classical.config import ClassicalVOConfig
    from advo.pipeline.stages.classical_vo import main as classical_main

    for row in (r for r in ROWS if r.kind == "baseline"):
        out = work / "runs" / row.key
        for seq in tests:
            if (out / f"{seq}.txt").is_file() and (out / f"{seq}_baseline.json").is_file():
                continue
            t0 = clock()
            classical_main(ClassicalVOConfig(data=str(data), seq=seq, out=str(out), scale=row.variant,
                                             cache=str(cache_dir) if row.variant == "disparity" else None))
            stats = json.loads((out / f"{seq}_baseline.json").read_text())
            state.record(f"baseline:{row.key}:{seq}", t0, frames=int(stats["frames"]))


def training_epochs(out: Path) -> list[dict]:
    """The per-epoch records of the `advo vo train` run in ``out`` (metrics.jsonl; [] before the first)."""
    path = out / "metrics.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    return [r for r in records if "seconds" in r and "step" not in r]


def train_vo_rows(state: State, work: Path, data: Path, cache_dir: Path, names: list[str], tests: list[str],
                  prof: Profile, device: str, kitti: bool) -> dict[str, Path]:
    """`advo vo train` of every learned row on ``names`` -> WORK/vo/ROW/model.pt; returns row key -> model."""
    from advo.pipeline.stages.vo_train import VOTrainStageConfig
    from advo.pipeline.stages.vo_train import main as train_main

    models = {}
    for row in learned_rows(kitti):
        out = work / "vo" / row.key
        models[row.key] = out / "model.pt"
        if (out / "model.pt").is_file():
            continue
        conf = vo_train_conf(row, prof, names, tests, device)
        t0 = clock()
        train_main(VOTrainStageConfig(train=conf, inputs=vo_inputs(row, data, cache_dir), out=str(out),
                                      resume=(out / "checkpoints" / "last.pt").is_file()))
        epochs = training_epochs(out)
        triples = frames_of(data, names) - 2 * len(names)
        state.record(f"vo-train:{row.key}", t0, epochs=len(epochs), triples=triples * len(epochs),
                     loop_seconds=round(sum(r["seconds"] for r in epochs), 3),
                     final_train_loss=epochs[-1].get("train_loss") if epochs else None,
                     final_train_rot=epochs[-1].get("train_rot") if epochs else None,
                     final_train_trans=epochs[-1].get("train_trans") if epochs else None)
    return models


def run_vo_rows(state: State, work: Path, data: Path, cache_dir: Path, models: dict[str, Path], tests: list[str],
                device: str, kitti: bool) -> None:
    """`advo vo run` of every learned row on ``tests`` -> WORK/runs/ROW/SEQ.txt."""
    from advo.pipeline.stages.vo_run import VORunConfig
    from advo.pipeline.stages.vo_run import main as run_main

    for row in learned_rows(kitti):
        out = work / "runs" / row.key
        for seq in tests:
            if (out / f"{seq}.txt").is_file() and (out / f"{seq}_run.json").is_file():
                continue
            t0 = clock()
            run_main(VORunConfig(ckpt=str(models[row.key]), seqs=(seq,), out=str(out), inputs=vo_inputs(row, data, cache_dir),
                                 batch_size=32, device=device, progress=False))
            frames = json.loads((out / f"{seq}_run.json").read_text())["frames"]
            state.record(f"vo-run:{row.key}:{seq}", t0, frames=int(frames))


def skill_train_names(train_names: list[str], kitti: bool) -> list[str]:
    """Training sequences the learned rows are also run on (motion skill on what they were fitted to):
    the first slice of each trajectory 00-07 (KITTI: 03 and 04, the two shortest)."""
    if kitti:
        return [n for n in ("03", "04") if n in train_names]
    return [n for n in train_names if n.endswith("0")] or train_names[:1]


def run_vo_rows_on_train(state: State, work: Path, data: Path, cache_dir: Path, models: dict[str, Path],
                         names: list[str], device: str, kitti: bool) -> None:
    """`advo vo run` of every learned row on training sequences ``names`` -> WORK/runs-train/ROW/NAME.txt."""
    from advo.pipeline.stages.vo_run import VORunConfig
    from advo.pipeline.stages.vo_run import main as run_main

    for row in learned_rows(kitti):
        out = work / "runs-train" / row.key
        todo = [n for n in names if not (out / f"{n}.txt").is_file()]
        if not todo:
            continue
        t0 = clock()
        run_main(VORunConfig(ckpt=str(models[row.key]), seqs=tuple(todo), out=str(out), inputs=vo_inputs(row, data, cache_dir),
                             batch_size=32, device=device, progress=False))
        state.record(f"vo-run-train:{row.key}", t0, frames=frames_of(data, todo) if not kitti else None)


def run_constant(work: Path, gt_dir: Path, train_names: list[str], tests: list[tuple[str, int]]) -> None:
    """WORK/runs/constant/SEQ.txt: the training trajectories' mean frame-to-frame motion, integrated
    (paper Eq. 3) over each test sequence's length. Cheap and deterministic: always rewritten."""
    import numpy as np

    from advo.vo.geometry import integrate_euler
    from advo.vo.pose_io import read_kitti_poses, write_kitti_poses
    from advo.vo.skill import mean_motion

    ref = mean_motion([read_kitti_poses(gt_dir / f"{n}.txt") for n in train_names])
    out = work / "runs" / "constant"
    out.mkdir(parents=True, exist_ok=True)
    for seq, frames in tests:
        poses = integrate_euler(np.tile(ref["euler"], (frames - 1, 1)), np.tile(ref["trans"], (frames - 1, 1)))
        write_kitti_poses(out / f"{seq}.txt", poses)
