"""One benchmark run, step after step (each step skipped when its output exists, so a resumed run goes on)."""
from __future__ import annotations

import os
import shlex
import time
from pathlib import Path

from .data import build_cache, synthesize, train_depth
from .evaluation import evaluate_rows, evaluate_scaled
from .profiles import Profile, profile_settings, test_plan, train_plan
from .report import write_report
from .runs import run_baselines, run_constant, run_vo_rows, run_vo_rows_on_train, skill_train_names, train_vo_rows
from .sequences import REPO, TEST_SEQS, TRAIN_SEQS, check_kitti, kitti_lengths
from .skill import motion_skills
from .speed import measure_speed
from .state import State, clock, machine_info


def run_benchmark(prof: Profile, work: Path | None, kitti: str | None, device: str, resume: bool, threads: int,
                  command: list[str]) -> Path:
    """Run ``prof`` in ``work`` (None: REPO/bench-out/vo-PROFILE) on the synthetic world, or on real KITTI
    at ``kitti``; ``command``: the command line, recorded in benchmark.json and the report. Returns report.md."""
    started = clock()
    import torch

    if threads:
        torch.set_num_threads(threads)
    work = Path(work or REPO / "bench-out" / f"vo-{prof.name}")
    kitti = str(Path(kitti).resolve()) if kitti else None
    if kitti:
        check_kitti(Path(kitti))  # before anything is written
    state = State(work, profile_settings(prof, kitti), resume)
    state.data.setdefault("machine", machine_info())
    state.data["invocations"].append({"started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": shlex.join(command)})
    state.save()
    data, gt_dir, train_names, tests = _inputs(state, work, prof, kitti)
    test_names = [s for s, _ in tests]
    depth_ckpt = train_depth(state, work, data, train_names, prof, device)
    cache_dir = build_cache(state, work, data, train_names + test_names, depth_ckpt, prof, device)
    run_baselines(state, work, data, cache_dir, test_names)
    models = train_vo_rows(state, work, data, cache_dir, train_names, test_names, prof, device, bool(kitti))
    run_vo_rows(state, work, data, cache_dir, models, test_names, device, bool(kitti))
    skill_names = skill_train_names(train_names, bool(kitti))
    run_vo_rows_on_train(state, work, data, cache_dir, models, skill_names, device, bool(kitti))
    run_constant(work, gt_dir, train_names, tests)
    methods = evaluate_rows(state, work, gt_dir, test_names, bool(kitti))
    skills = motion_skills(work, gt_dir, train_names, skill_names, test_names, bool(kitti))
    scaled = evaluate_scaled(work, gt_dir, test_names, bool(kitti))
    t0 = clock()
    fresh = not (work / "speed.json").is_file()
    speed = measure_speed(work, data, depth_ckpt, cache_dir, models["ad-vo"], test_names[1], prof, device)
    if fresh:
        state.record("speed", t0)
    wall = _finish_invocation(state, started)
    shown = "python tools/benchmark_vo.py " + shlex.join(command[1:])
    return write_report(work, state, prof, methods, speed, shown, wall, tests, kitti, skills, scaled)


def _inputs(state: State, work: Path, prof: Profile, kitti: str | None):
    """(data root, GT pose folder, training sequence names, [(test name, frames)]); renders the synthetic
    world first unless ``kitti``."""
    lengths = kitti_lengths()
    if kitti:
        return Path(kitti), Path(kitti) / "poses", list(TRAIN_SEQS), [(s, lengths[s]) for s in TEST_SEQS]
    data = work / "data"
    plan = train_plan(prof, lengths)
    tests = test_plan(prof, lengths)
    workers = (os.cpu_count() or 1) if prof.name == "full" else 0
    synthesize(state, data, plan + [(s, s, 0, n, int(s)) for s, n in tests], prof.size, workers)
    return data, data / "poses", [name for name, *_ in plan], tests


def _finish_invocation(state: State, started: tuple[float, float]) -> float:
    """Record this invocation's wall time and CPU share since ``started`` (a `clock()` reading); returns the wall time."""
    wall, cpu = clock()
    wall -= started[0]
    state.data["invocations"][-1]["wall_s"] = round(wall, 1)
    state.data["invocations"][-1]["cpu_share"] = round((cpu - started[1]) / max(wall * (os.cpu_count() or 1), 1e-9), 3)
    state.save()
    return wall
