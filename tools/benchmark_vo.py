#!/usr/bin/env python3
"""The paper's Tables 1-2 on advo's synthetic KITTI-trajectory world (or on real KITTI with --kitti).

    nice -n 10 .venv/bin/python tools/benchmark_vo.py --profile smoke --work /tmp/advo-bench-smoke
    .venv/bin/python tools/benchmark_vo.py --profile mini --work bench-out/vo-mini          # ~1 h, 2 CPU cores
    .venv/bin/python tools/benchmark_vo.py --profile full --work /data/advo-bench           # a GPU
    .venv/bin/python tools/benchmark_vo.py --profile full --kitti /data/kitti/odometry --work /data/advo-kitti

Steps (each a stage `main`, as in tools/train_demo_weights.py; each skipped when its output exists, so
``--resume`` continues an interrupted run in the same ``--work``):
1. `advo synth`: training slices of the real KITTI ground-truth trajectories 00-07 and the first frames
   of 08, 09, 10 (../shared/kitti/poses), rendered at the profile's size. (--kitti: real images, no synth.)
2. `advo depth train`: the profile's Monodepth net on the training stereo pairs (self-supervised).
3. `advo cache`: its disparity of every left frame.
4. `advo baseline` on 08-10: classical monocular VO, scale from the GT position range and from the cache.
5. `advo vo train` of every learned row (shipped variants rgb-vo, d-vo-noso, d-vo-so, ad-vo, flow-vo;
   ad-vo again on the synthetic world's exact (oracle) disparity), same data and schedule for all.
6. `advo vo run` of every row on 08-10, then `advo eval` (KITTI devkit: t_err %, r_err deg/m over
   100..800 m sub-sequences; avg pooled over the sub-sequences, std count-weighted, as the paper).
7. Speed: depth net, AD-VO net and end-to-end frames/s, and the fraction of this machine's measured
   fp32 matmul peak they reach.
8. WORK/report.md + WORK/report.json: the table in the paper's layout, the paper's own numbers (real
   KITTI: not comparable with the synthetic world), the ordering check AD-VO < D-VO (SO) < D-VO (no SO),
   x-z plots of 08-10 (WORK/eval/), the speed table, the command, the machine and the wall time, and
   the projected wall time of the mini profile at the rates measured in this run.

Profiles (`PROFILES`): ``smoke`` checks the script end-to-end in a few minutes (numbers meaningless);
``mini`` fits in an hour on 2 CPU cores; ``full`` is for a GPU (whole sequences, 640x192, Godard's vgg,
the paper's VO schedule). Flags after --profile override single settings (saved with the run).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import shlex
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
TRAIN_SEQS = ("00", "01", "02", "03", "04", "05", "06", "07")
TEST_SEQS = ("08", "09", "10")
STATE_FILE = "benchmark.json"


# ------------------------------------------------------------------------------------------- profiles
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
    # memorised their training streets (training loss down, no skill on 08-10; BENCHMARKS.md).
    "mini": Profile("mini", (320, 96), train_frames=150, train_slices=6, test_frames=(930, 800, 980),
                    depth_encoder="lite", depth_epochs=5, depth_steps=200, depth_lr=2e-4, depth_batch=8,
                    vo_epochs=2, vo_lr=5e-4, vo_lr_step=1, vo_batch=8, workers=1, speed_seconds=6.0, e2e_frames=80),
    # A GPU: whole trajectories, 640x192, Godard's vgg (30 of his 50 epochs), the paper's VO schedule
    # (Adam 1e-5 halved every 5 epochs, 30 epochs, batch 8).
    "full": Profile("full", (640, 192), train_frames=None, train_slices=1, test_frames=(None, None, None),
                    depth_encoder="vgg", depth_epochs=30, depth_steps=None, depth_lr=1e-4, depth_batch=8,
                    vo_epochs=30, vo_lr=1e-5, vo_lr_step=5, vo_batch=8, workers=6, speed_seconds=10.0, e2e_frames=300),
}


# ----------------------------------------------------------------------------------------------- rows
@dataclass(frozen=True)
class Row:
    key: str  # run folder name, plot legend
    label: str  # table row
    kind: str  # "baseline" | "vo"
    variant: str = ""  # shipped VO config (vo/variants.py) or baseline scale ("gt" | "disparity")
    source: str = "cache"  # disparity VO rows: "cache" or "oracle"


ROWS = (
    Row("classical-gt", "Classical mono VO, scale from GT position range (VISO2-M's role)", "baseline", "gt"),
    Row("classical-disp", "Classical mono VO, scale from cached disparity (no GT)", "baseline", "disparity"),
    Row("rgb-vo", "RGB-VO (RGB, SO, no attention)", "vo", "rgb-vo"),
    Row("d-vo-noso", "D-VO (disparity, no SO, no attention)", "vo", "d-vo-noso"),
    Row("d-vo-so", "D-VO (disparity, SO, no attention)", "vo", "d-vo-so"),
    Row("ad-vo", "**AD-VO** (disparity, SO, attention)", "vo", "ad-vo"),
    Row("flow-vo", "Flow-VO (Farneback flow, SO; P-CNN-style)", "vo", "flow-vo"),
    Row("ad-vo-oracle", "AD-VO on oracle disparity (exact depth; upper bound)", "vo", "ad-vo", "oracle"),
    # Not a method: what a net that ignores its input would do at best (the floor a learned row must beat).
    Row("constant", "Constant motion: the training set's mean frame-to-frame motion, every frame (no input)", "reference"),
)
ORDERING = ("ad-vo", "d-vo-so", "d-vo-noso")  # expected: translation error increasing along this tuple
SHORT = {"ad-vo": "AD-VO", "d-vo-so": "D-VO (SO)", "d-vo-noso": "D-VO (no SO)"}

# The paper's Tables 1-2 (../shared/ADVO.md), REAL KITTI 08/09/10, avg, std: (t_err %, r_err deg/m).
PAPER = {
    "VISO2-M (scale from GT position range)": ((26.213, 0.0247), (4.09, 0.0124), (60.02, 0.0669), (24.91, 0.0266), (15.305, 0.015)),
    "SVR-VO": ((15.42, 0.0363), (10.50, 0.0445), (21.97, 0.0545), (15.02, 0.0401), (3.165, 0.0061)),
    "Flowdometry": ((9.98, 0.0544), (12.64, 0.0804), (11.65, 0.0728), (10.77, 0.0623), (1.136, 0.0113)),
    "P-CNN VO": ((7.60, 0.0187), (6.75, 0.0252), (21.23, 0.0405), (8.96, 0.0235), (4.689, 0.0067)),
    "RGB-VO (RGB input, SO, no attention)": ((14.39, 0.0452), (9.59, 0.0397), (19.18, 0.0438), (13.83, 0.0438), (2.718, 0.0023)),
    "D-VO (disparity, no SO, no attention)": ((16.41, 0.0547), (13.70, 0.0417), (18.48, 0.0954), (16.02, 0.0562), (1.407, 0.0147)),
    "D-VO (disparity, SO, no attention)": ((13.36, 0.0478), (8.79, 0.0365), (14.36, 0.0671), (12.44, 0.0474), (1.995, 0.0083)),
    "**AD-VO** (disparity, SO, attention)": ((9.21, 0.0341), (7.43, 0.0320), (7.26, 0.0317), (8.59, 0.0334), (0.868, 0.001)),
}
PAPER_KEYS = {"ad-vo": "**AD-VO** (disparity, SO, attention)", "d-vo-so": "D-VO (disparity, SO, no attention)",
              "d-vo-noso": "D-VO (disparity, no SO, no attention)"}


def paper_methods() -> dict[str, dict]:
    """`PAPER` in `pipeline.evaluate.method_json`'s schema (sequences / avg / std)."""
    out = {}
    for name, (*per_seq, avg, std) in PAPER.items():
        out[name] = {"sequences": {s: {"t_err_pct": t, "r_err_deg_per_m": r} for s, (t, r) in zip(TEST_SEQS, per_seq)},
                     "avg": {"t_err_pct": avg[0], "r_err_deg_per_m": avg[1]},
                     "std": {"t_err_pct": std[0], "r_err_deg_per_m": std[1]}}
    return out


# --------------------------------------------------------------------------------- table, ordering
def _num(x) -> float:
    return float("nan") if x is None else float(x)


def _cell(m: dict | None, t_fmt: str, r_fmt: str) -> str:
    if not m:
        return "-"
    t, r = _num(m.get("t_err_pct")), _num(m.get("r_err_deg_per_m"))
    if not (math.isfinite(t) and math.isfinite(r)):
        return "-"
    return f"{format(t, t_fmt)} / {format(r, r_fmt)}"


def format_table(methods: dict[str, dict], seqs=TEST_SEQS, exact: bool = False) -> str:
    """Markdown table in the paper's layout: one row per method, cells ``t_err [%] / r_err [deg/m]`` for
    each sequence, avg and std. ``methods``: label -> `pipeline.evaluate.method_json` schema; missing or
    NaN values (e.g. a sequence shorter than 100 m) print as "-". ``exact``: numbers as given (``g``)."""
    lines = ["| method | " + " | ".join(seqs) + " | avg | std |", "|---|" + "---|" * (len(seqs) + 2)]
    for label, m in methods.items():
        seq_fmt, std_fmt = ("g", "g") if exact else (".2f", ".3f")
        r_fmt = "g" if exact else ".4f"
        cells = [_cell((m.get("sequences") or {}).get(s), seq_fmt, r_fmt) for s in seqs]
        cells += [_cell(m.get("avg"), seq_fmt, r_fmt), _cell(m.get("std"), std_fmt, r_fmt)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def check_ordering(methods: dict[str, dict], keys=ORDERING, seqs=TEST_SEQS) -> dict:
    """Does avg translation error increase along ``keys`` (AD-VO < D-VO SO < D-VO no SO)?

    Returns {"holds": True | False | None (not checkable), "text": one line, "values": {key: avg t_err},
    "per_sequence": {seq: True | False | None}}.
    """
    def t_of(m: dict | None) -> float:
        return _num((m or {}).get("t_err_pct"))

    values = {k: t_of((methods.get(k) or {}).get("avg")) for k in keys}
    per_seq = {}
    for s in seqs:
        v = [t_of(((methods.get(k) or {}).get("sequences") or {}).get(s)) for k in keys]
        per_seq[s] = None if not all(map(math.isfinite, v)) else all(a < b for a, b in zip(v, v[1:]))
    missing = [k for k, v in values.items() if not math.isfinite(v)]
    expr = " < ".join(SHORT.get(k, k) for k in keys)
    if missing:
        return {"holds": None, "values": values, "per_sequence": per_seq,
                "text": f"{expr}: cannot be checked, no avg t_err for {', '.join(missing)}"}
    shown = ", ".join(f"{SHORT.get(k, k)} {values[k]:.2f} %" for k in keys)
    holds = all(values[a] < values[b] for a, b in zip(keys, keys[1:]))
    broken = [f"{SHORT.get(a, a)} >= {SHORT.get(b, b)}" for a, b in zip(keys, keys[1:]) if not values[a] < values[b]]
    text = f"{expr} in avg translation error: {'HOLDS' if holds else 'does NOT hold'} ({shown}" + \
           ("" if holds else f"; {', '.join(broken)}") + ")"
    return {"holds": holds, "values": values, "per_sequence": per_seq, "text": text}


# ------------------------------------------------------------------------------------------ workload
def kitti_lengths() -> dict[str, int]:
    """Frames of KITTI odometry 00-10 (the ground-truth pose files' rows)."""
    out = {}
    for s in TRAIN_SEQS + TEST_SEQS:
        with open(SHARED / "kitti" / "poses" / f"{s}.txt") as handle:
            out[s] = sum(1 for line in handle if line.strip())
    return out


def train_plan(prof: Profile, lengths: dict[str, int]) -> list[tuple[str, str, int, int, int]]:
    """(name, KITTI trajectory, start, frames, seed) of every training slice of 00-07."""
    plan = []
    for k, seq in enumerate(TRAIN_SEQS):
        n = lengths[seq]
        if prof.train_frames is None or prof.train_frames >= n:
            plan.append((seq, seq, 0, n, 100 + k))  # whole trajectory, named as KITTI names it
            continue
        for s in range(prof.train_slices):
            start = int((n - prof.train_frames) * (s + 0.5) / prof.train_slices)  # spread along the drive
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


def _sum(steps: dict, prefix: str, key: str) -> float:
    return sum(v.get(key, 0.0) for k, v in steps.items() if k == prefix or k.startswith(prefix + ":"))


def project(steps: dict, target: dict[str, int], measured_speed_seconds: float, target_speed_seconds: float,
            cores: int = 1) -> dict | None:
    """Projected seconds per stage of a workload ``target`` from the step timings of a finished run.

    Per-frame stages scale with frames; depth and VO training with images / triples seen, plus the
    fixed start-up cost the measured run paid (wall time minus its epoch loops). ``total_s`` keeps the
    measured run's conditions (its share of a possibly busy machine); ``cpu_bound_s`` is each stage's
    projection times its measured CPU seconds per wall second, over ``cores``: the wall time alone if
    the CPU work stayed the same (on an oversubscribed machine spinning threads inflate it too). None
    if a stage has no timing.
    """
    def per(prefix, unit):
        s, n = _sum(steps, prefix, "seconds"), _sum(steps, prefix, unit)
        return None if n <= 0 else s / n

    def trained(name, units_key, target_units):
        t = steps.get(name)
        if not t or not t.get(units_key):
            return None
        return (t["seconds"] - t["loop_seconds"]) + t["loop_seconds"] / t[units_key] * target_units

    stages: dict[str, tuple[float | None, str]] = {}  # stage -> (projected s, measured step prefix)
    rate = per("synth", "frames")
    stages["synth"] = (None if rate is None else rate * target["synth_frames"], "synth")
    stages["depth_train"] = (trained("depth", "images", target["depth_images"]), "depth")
    rate = per("cache", "frames")
    stages["cache"] = (None if rate is None else rate * target["synth_frames"], "cache")
    for row in ROWS:
        if row.kind == "reference":
            continue
        if row.kind == "baseline":
            rate = per(f"baseline:{row.key}", "frames")
            stages[f"baseline {row.key}"] = (None if rate is None else rate * target["test_frames"], f"baseline:{row.key}")
            continue
        stages[f"vo train {row.key}"] = (trained(f"vo-train:{row.key}", "triples", target["triples_per_epoch"] * target["vo_epochs"]),
                                         f"vo-train:{row.key}")
        rate = per(f"vo-run:{row.key}", "frames")
        stages[f"vo run {row.key}"] = (None if rate is None else rate * target["test_frames"], f"vo-run:{row.key}")
    rate = per("eval", "frames")
    stages["eval"] = (None if rate is None else rate * target["test_frames"], "eval")
    sp = steps.get("speed")
    stages["speed"] = (None if not sp else sp["seconds"] * target_speed_seconds / max(measured_speed_seconds, 1e-9), "speed")
    if any(v is None for v, _ in stages.values()):
        return None
    cpu_bound = 0.0
    for value, prefix in stages.values():
        wall, cpu = _sum(steps, prefix, "seconds"), _sum(steps, prefix, "cpu_seconds")
        cpu_bound += value * (cpu / wall if wall > 0 and cpu > 0 else 1.0) / max(cores, 1)
    return {"stages_s": {k: round(v, 1) for k, (v, _) in stages.items()},
            "total_s": round(sum(v for v, _ in stages.values()), 1), "cpu_bound_s": round(cpu_bound, 1)}


# ----------------------------------------------------------------------------------------- run state
class State:
    """WORK/benchmark.json: the run's settings (a resumed run must match them) and the seconds and work
    units of every step that ran (skipped steps keep the timings of the invocation that ran them)."""

    def __init__(self, work: Path, settings: dict, resume: bool):
        from pipeline.errors import InputError

        self.path = work / STATE_FILE
        if self.path.is_file():
            try:
                state = json.loads(self.path.read_text())
            except json.JSONDecodeError:
                raise InputError(f"{self.path}: not valid JSON (delete it to start over)") from None
            if not resume:
                raise InputError(f"{work}: holds a benchmark run (profile {state['settings'].get('profile')}); "
                                 "pass --resume to continue it, or give another --work")
            old = state["settings"]
            diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            if diff:
                shown = "; ".join(f"{k}: {old.get(k)!r} in the run, {settings.get(k)!r} now" for k in diff[:3])
                raise InputError(f"{self.path}: --resume with other settings than the run's ({shown}); drop the changed flags")
            self.data = state
        else:
            if not resume and work.is_dir() and any(work.iterdir()):
                raise InputError(f"{work}: not empty and holds no {STATE_FILE}; give an empty or new --work "
                                 "(or --resume to reuse what is there)")
            self.data = {"settings": settings, "steps": {}, "invocations": []}
        work.mkdir(parents=True, exist_ok=True)

    @property
    def steps(self) -> dict:
        return self.data["steps"]

    def record(self, name: str, start: tuple[float, float], **units) -> None:
        """Step ``name`` ran from ``start`` (a `clock()` reading) until now and did ``units`` of work."""
        wall, cpu = clock()
        self.steps[name] = {"seconds": round(wall - start[0], 3), "cpu_seconds": round(cpu - start[1], 3), **units}
        self.save()

    def save(self) -> None:
        from depth.engine.atomic import atomic_write_text

        atomic_write_text(self.path, json.dumps(self.data, indent=2) + "\n")


# ---------------------------------------------------------------------------------------------- steps
def clock() -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process and its reaped children: DataLoader and render workers)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter(), me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _complete_sequence(seq_dir: Path, frames: int) -> bool:
    """Every image and depth PNG of a rendered sequence is there (synth writes them atomically)."""
    return all(len(list((seq_dir / f"{kind}_{cam}").glob("*.png"))) >= frames
               for kind in ("image", "depth") for cam in (2, 3)) and (seq_dir / "calib.txt").is_file()


def synthesize(state: State, data: Path, plan: list[tuple[str, str, int, int, int]], size, workers: int) -> None:
    from pipeline.synth import SynthConfig
    from pipeline.synth import main as synth_main

    for name, traj, start, frames, seed in plan:
        if _complete_sequence(data / "sequences" / name, frames) and (data / "poses" / f"{name}.txt").is_file():
            continue
        t0 = clock()
        synth_main(SynthConfig(out=str(data), seq=name, trajectory=str(SHARED / "kitti" / "poses" / f"{traj}.txt"),
                               start=start, frames=frames, size=size, seed=seed, rebase=start > 0, workers=workers))
        state.record(f"synth:{name}", t0, frames=frames)


def train_depth(state: State, work: Path, data: Path, names: list[str], prof: Profile, device: str) -> Path:
    from depth.engine.config import resolve_config
    from pipeline.depth_stage import DepthTrainStageConfig, train_main

    out = work / "depth"
    if (out / "model.pt").is_file():
        return out / "model.pt"
    conf = resolve_config(DepthTrainStageConfig, None, {
        "data.root": str(data), "data.sequences": tuple(names),
        "train.model.encoder": prof.depth_encoder, "train.width": prof.size[0], "train.height": prof.size[1],
        "train.epochs": prof.depth_epochs, "train.lr": prof.depth_lr, "train.batch_size": prof.depth_batch,
        "train.max_steps_per_epoch": prof.depth_steps, "train.num_workers": prof.workers, "train.device": device,
    })
    t0 = clock()
    model = train_main(conf, out, resume=(out / "checkpoints" / "last.pt").is_file())
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines() if line.strip()]
    # images seen = steps x batch (the last batch of an epoch may be short: close enough for rates)
    state.record("depth", t0, steps=history[-1]["step"], images=history[-1]["step"] * prof.depth_batch,
                 loop_seconds=round(sum(r["seconds"] for r in history), 3),
                 images_per_s=round(sum(r["images_per_s"] for r in history) / len(history), 2),
                 final_loss=history[-1]["total"])
    return model


def build_cache(state: State, work: Path, data: Path, names: list[str], depth_ckpt: Path, prof: Profile, device: str) -> Path:
    from pipeline.cache import CacheConfig
    from pipeline.cache import main as cache_main

    recorded = state.data.get("cache_dir")
    if recorded and (Path(recorded) / "config.yaml").is_file() and "cache" in state.steps:
        return Path(recorded)
    t0 = clock()
    path = cache_main(CacheConfig(ckpt=str(depth_ckpt), data=str(data), seqs=tuple(names), out=str(work / "cache"),
                                  batch_size=16, workers=prof.workers, device=device))
    state.data["cache_dir"] = str(path)
    state.record("cache", t0, frames=_frames_of(data, names))
    return path


def _frames_of(data: Path, names: list[str]) -> int:
    from pipeline.kitti import open_sequence

    return sum(len(open_sequence(data, n)) for n in names)


def run_baselines(state: State, work: Path, data: Path, cache_dir: Path, tests: list[str]) -> None:
    from pipeline.baseline import BaselineConfig
    from pipeline.baseline import main as baseline_main

    for row in (r for r in ROWS if r.kind == "baseline"):
        out = work / "runs" / row.key
        for seq in tests:
            if (out / f"{seq}.txt").is_file() and (out / f"{seq}_baseline.json").is_file():
                continue
            t0 = clock()
            baseline_main(BaselineConfig(data=str(data), seq=seq, out=str(out), scale=row.variant,
                                         cache=str(cache_dir) if row.variant == "disparity" else None))
            stats = json.loads((out / f"{seq}_baseline.json").read_text())
            state.record(f"baseline:{row.key}:{seq}", t0, frames=int(stats["frames"]))


def _vo_inputs(row: Row, data: Path, cache_dir: Path):
    """Where a learned row reads its frames: the cache, the oracle (exact depth) or the images."""
    from pipeline.vo_stage import VOInputs

    if row.source == "oracle":
        return VOInputs(oracle=str(data))
    if row.variant in ("rgb-vo", "flow-vo"):
        return VOInputs(data=str(data))
    return VOInputs(cache=str(cache_dir), data=str(data))


def learned_rows(kitti: bool) -> list[Row]:
    """The learned rows that can run: no oracle on real KITTI (it has no exact depth)."""
    return [r for r in ROWS if r.kind == "vo" and not (kitti and r.source == "oracle")]


def vo_train_conf(row: Row, prof: Profile, names: list[str], tests: list[str], device: str,
                  epochs: int | None = None, lr_step: int | None = None):
    """The `VOTrainConfig` of a learned row: its shipped variant with the profile's schedule (``epochs``,
    ``lr_step``: override the profile's, for `tools/vo_budget_probe.py`)."""
    from depth.engine.config import resolve_config
    from vo.train import VOTrainConfig
    from vo.variants import config_path

    return resolve_config(VOTrainConfig, config_path(row.variant), {
        "net.input_size": prof.size, "epochs": epochs or prof.vo_epochs, "batch_size": prof.vo_batch,
        "optim.lr": prof.vo_lr, "optim.lr_step_epochs": lr_step or prof.vo_lr_step,
        "data.train": tuple(names), "data.test": tuple(tests), "data.num_workers": prof.workers, "device": device,
    })


def train_vo_rows(state: State, work: Path, data: Path, cache_dir: Path, names: list[str], tests: list[str],
                  prof: Profile, device: str, kitti: bool) -> dict[str, Path]:
    from pipeline.vo_stage import train_main

    models = {}
    for row in learned_rows(kitti):
        out = work / "vo" / row.key
        models[row.key] = out / "model.pt"
        if (out / "model.pt").is_file():
            continue
        conf = vo_train_conf(row, prof, names, tests, device)
        t0 = clock()
        train_main(conf, out, _vo_inputs(row, data, cache_dir), resume=(out / "checkpoints" / "last.pt").is_file())
        epochs = [r for r in _jsonl(out / "metrics.jsonl") if "seconds" in r and "step" not in r]
        triples = _frames_of(data, names) - 2 * len(names)
        state.record(f"vo-train:{row.key}", t0, epochs=len(epochs), triples=triples * len(epochs),
                     loop_seconds=round(sum(r["seconds"] for r in epochs), 3),
                     final_train_loss=epochs[-1].get("train_loss") if epochs else None,
                     final_train_rot=epochs[-1].get("train_rot") if epochs else None,
                     final_train_trans=epochs[-1].get("train_trans") if epochs else None)
    return models


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def run_vo_rows(state: State, work: Path, data: Path, cache_dir: Path, models: dict[str, Path], tests: list[str],
                device: str, kitti: bool) -> None:
    from pipeline.vo_stage import run_main

    for row in learned_rows(kitti):
        out = work / "runs" / row.key
        for seq in tests:
            if (out / f"{seq}.txt").is_file() and (out / f"{seq}_run.json").is_file():
                continue
            t0 = clock()
            run_main(models[row.key], seq, out, _vo_inputs(row, data, cache_dir), batch_size=32, device=device,
                     progress=False)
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
    from pipeline.vo_stage import run_main

    for row in learned_rows(kitti):
        out = work / "runs-train" / row.key
        todo = [n for n in names if not (out / f"{n}.txt").is_file()]
        if not todo:
            continue
        t0 = clock()
        for name in todo:
            run_main(models[row.key], name, out, _vo_inputs(row, data, cache_dir), batch_size=32, device=device,
                     progress=False)
        state.record(f"vo-run-train:{row.key}", t0, frames=_frames_of(data, todo) if not kitti else None)


def split_skill(folder: Path, names: list[str], gt: dict, ref: dict) -> dict | None:
    """`vo.skill` of the runs ``folder/NAME.txt`` for ``names`` against ``gt`` (name -> poses) and the
    constant predictor ``ref``, pooled over the sequences; None when none of the runs exists."""
    import numpy as np

    from vo.pose_io import read_kitti_poses
    from vo.skill import motion_skill, pooled_skill

    found = [n for n in names if (folder / f"{n}.txt").is_file()]
    if not found:
        return None
    per = []
    for n in found:
        pred = read_kitti_poses(folder / f"{n}.txt")
        per.append(motion_skill(pred, gt[n][: len(pred)], ref))
    counts = [len(gt[n]) - 1 for n in found]
    pooled = pooled_skill(per, counts)
    mean_pred = sum(p["forward"]["mean_pred"] * c for p, c in zip(per, counts)) / sum(counts)
    mean_gt = sum(p["forward"]["mean_gt"] * c for p, c in zip(per, counts)) / sum(counts)
    return {"sequences": found, "forward_skill": pooled["forward"], "yaw_skill": pooled["yaw"],
            "lateral_skill": pooled["lateral"], "forward_mean_pred": mean_pred, "forward_mean_gt": mean_gt,
            "yaw_correlation": float(np.nanmean([p["yaw"]["correlation"] for p in per])),
            "per_sequence": dict(zip(found, per))}


def motion_skills(work: Path, gt_dir: Path, train_names: list[str], skill_names: list[str], tests: list[str],
                  kitti: bool) -> dict:
    """Per row: `vo.skill` of forward motion and yaw on the test sequences (pooled) and, for learned rows,
    on the training sequences ``skill_names``; the reference is the mean motion of all training poses."""
    from vo.pose_io import read_kitti_poses
    from vo.skill import mean_motion

    gt = {n: read_kitti_poses(gt_dir / f"{n}.txt") for n in {*train_names, *tests}}
    ref = mean_motion([gt[n] for n in train_names])
    out = {"reference": {k: v.tolist() for k, v in ref.items()}, "rows": {}}
    for row in (r for r in ROWS if not (kitti and r.source == "oracle")):
        entry = {}
        for split, folder, names in (("test", work / "runs" / row.key, tests),
                                     ("train", work / "runs-train" / row.key, skill_names if row.kind == "vo" else [])):
            skill = split_skill(folder, names, gt, ref)
            if skill:
                entry[split] = skill
        out["rows"][row.key] = entry
    return out


def format_skill(skills: dict) -> list[str]:
    labels = {r.key: r.label for r in ROWS}
    md = ["| method | forward skill (test / train) | yaw skill (test / train) | yaw correlation (test / train) | "
          "mean forward step, predicted / true (test) |", "|---|---|---|---|---|"]
    for key, entry in skills["rows"].items():
        te, tr = entry.get("test"), entry.get("train")
        if not te:
            continue
        pair = lambda k, f: f"{te[k]:{f}}" + (f" / {tr[k]:{f}}" if tr else "")
        md.append(f"| {labels[key]} | {pair('forward_skill', '.2f')} | {pair('yaw_skill', '.2f')} | "
                  f"{pair('yaw_correlation', '.2f')} | {te['forward_mean_pred']:.3f} / {te['forward_mean_gt']:.3f} m |")
    return md


def run_constant(work: Path, gt_dir: Path, train_names: list[str], tests: list[tuple[str, int]]) -> None:
    """WORK/runs/constant/SEQ.txt: the training trajectories' mean frame-to-frame motion, integrated
    (paper Eq. 3) over each test sequence's length. Cheap and deterministic: always rewritten."""
    import numpy as np

    from vo.geometry import integrate_euler
    from vo.pose_io import read_kitti_poses, write_kitti_poses
    from vo.skill import mean_motion

    ref = mean_motion([read_kitti_poses(gt_dir / f"{n}.txt") for n in train_names])
    out = work / "runs" / "constant"
    out.mkdir(parents=True, exist_ok=True)
    for seq, frames in tests:
        poses = integrate_euler(np.tile(ref["euler"], (frames - 1, 1)), np.tile(ref["trans"], (frames - 1, 1)))
        write_kitti_poses(out / f"{seq}.txt", poses)


def evaluate_rows(state: State, work: Path, gt_dir: Path, tests: list[str], kitti: bool):
    """`advo eval` of every row against ``gt_dir`` (always redone: cheap); returns (Evaluation, its JSON)."""
    from pipeline.evaluate import EvalConfig, evaluate, to_json, write_outputs

    rows = [r for r in ROWS if not (kitti and r.source == "oracle")]
    t0 = clock()
    ev = evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(work / "runs" / r.key) for r in rows), seqs=tuple(tests),
                             json=str(work / "eval" / "eval.json"), plots=str(work / "eval")))
    write_outputs(ev)
    plot_fig3(ev, work / "eval" / "fig3_xz.png")
    state.record("eval", t0, frames=sum(len(ev.gt[s]) for s in tests))
    return ev, to_json(ev)["methods"]


def scale_to_gt_path(pred, gt):
    """``pred`` (N, 4, 4) T_w_cam with every translation scaled by GT path length / predicted path length
    over the first N frames of ``gt``: every relative translation scales by the same factor, rotations stay.
    Returns (scaled poses, factor). A diagnostic (it uses the ground truth), not a method."""
    import numpy as np

    n = len(pred)
    length = lambda p: float(np.linalg.norm(np.diff(p[:, :3, 3], axis=0), axis=1).sum())
    factor = length(gt[:n]) / max(length(pred), 1e-12)
    scaled = np.array(pred, dtype=np.float64, copy=True)
    scaled[:, :3, 3] *= factor
    return scaled, factor


def evaluate_scaled(work: Path, gt_dir: Path, tests: list[str], kitti: bool) -> dict:
    """Every row's 08-10 runs with its scale taken from the GT path length of each sequence
    (WORK/runs-scaled/ROW/SEQ.txt, always redone), evaluated: does a row lose to another only by scale?
    Returns {"methods": {key: method_json}, "factors": {key: {seq: factor}}, "ordering": check_ordering}."""
    from pipeline.evaluate import EvalConfig, evaluate, to_json
    from vo.pose_io import read_kitti_poses, write_kitti_poses

    rows = [r for r in ROWS if not (kitti and r.source == "oracle") and (work / "runs" / r.key).is_dir()]
    gt = {seq: read_kitti_poses(gt_dir / f"{seq}.txt") for seq in tests}
    factors = {}
    for row in rows:
        out = work / "runs-scaled" / row.key
        out.mkdir(parents=True, exist_ok=True)
        factors[row.key] = {}
        for seq in tests:
            scaled, f = scale_to_gt_path(read_kitti_poses(work / "runs" / row.key / f"{seq}.txt"), gt[seq])
            write_kitti_poses(out / f"{seq}.txt", scaled)
            factors[row.key][seq] = round(f, 4)
    ev = evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(work / "runs-scaled" / r.key) for r in rows), seqs=tuple(tests)))
    methods = to_json(ev)["methods"] if len(rows) > 1 else {rows[0].key: to_json(ev)}
    return {"methods": methods, "factors": factors, "ordering": check_ordering(methods)}


def format_scaled(scaled: dict, seqs) -> list[str]:
    labels = {r.key: r.label for r in ROWS}
    md = ["| method | " + " | ".join(seqs) + " | avg | scale factor " + " / ".join(seqs) + " |",
          "|---|" + "---|" * (len(seqs) + 2)]
    for key, m in scaled["methods"].items():
        t = lambda d: "-" if not d or not math.isfinite(_num(d.get("t_err_pct"))) else f"{d['t_err_pct']:.2f}"
        cells = [t((m.get("sequences") or {}).get(s)) for s in seqs] + [t(m.get("avg"))]
        md.append(f"| {labels[key]} | " + " | ".join(cells) + " | "
                  + " / ".join(f"{scaled['factors'][key][s]:.3f}" for s in seqs) + " |")
    return md


def plot_fig3(ev, path: Path) -> Path:
    """The paper's Fig. 3: x-z trajectories of every row and the ground truth, one panel per sequence.
    Each panel's view is the ground truth's extent plus a margin, so a diverging row leaves the view
    instead of shrinking the ground truth to a dot (the per-sequence PNGs show everything)."""
    import numpy as np
    from matplotlib.figure import Figure

    from depth.engine.atomic import atomic_open

    fig = Figure(figsize=(6 * len(ev.seqs), 6.5), dpi=100)
    axes = fig.subplots(1, len(ev.seqs), squeeze=False)[0]
    for ax, s in zip(axes, ev.seqs):
        gt = ev.gt[s]
        for m in ev.methods:
            style = {"ls": "--", "color": "grey"} if m.name == "constant" else {}
            ax.plot(m.poses[s][:, 0, 3], m.poses[s][:, 2, 3], lw=1.1, label=m.name, **style)
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], color="black", lw=1.8, label="ground truth")
        ax.plot(gt[0, 0, 3], gt[0, 2, 3], "ks", ms=6)
        lo, hi = gt[:, [0, 2], 3].min(axis=0), gt[:, [0, 2], 3].max(axis=0)
        half = max(float(np.max(hi - lo)) * 0.7, 20.0)
        mid = (lo + hi) / 2
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"sequence {s} ({len(gt)} frames)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", bbox_inches="tight")
    return path


# ---------------------------------------------------------------------------------------------- speed
def matmul_peak_gflops(device, n: int = 2048, repeats: int = 10) -> float:
    """Best-of fp32 matmul throughput (GFLOP/s; 2 n^3 FLOPs per product) on ``device``."""
    import torch

    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    best = float("inf")
    for _ in range(repeats + 1):
        _sync(device)
        t = time.perf_counter()
        torch.mm(a, b)
        _sync(device)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def _sync(device) -> None:
    import torch

    if getattr(device, "type", str(device)).startswith("cuda"):
        torch.cuda.synchronize()


def timed_fps(fn, frames: int, seconds: float, device) -> dict[str, float]:
    """Frames/s of ``fn`` (``frames`` per call) over ``seconds``: median and best call, after a warm-up."""
    import statistics

    fn()
    times, start = [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(times) < 3:
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
    return {"median": frames / statistics.median(times), "best": frames / min(times), "calls": len(times)}


def gflops_of(fn) -> float:
    """GFLOPs of one call of ``fn`` (torch.utils.flop_counter; a multiply-add counts 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        fn()
    return counter.get_total_flops() / 1e9


class _FirstFrames:
    """The first ``n`` frames of a `vo.sources.FrameSequence` (the end-to-end speed run)."""

    def __init__(self, seq, n: int):
        self.seq, self.n = seq, min(n, len(seq))

    @property
    def shape(self):
        return self.seq.shape

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        if not 0 <= i < self.n:
            raise IndexError(i)
        return self.seq[i]


def measure_speed(work: Path, data: Path, depth_ckpt: Path, cache_dir: Path, advo_ckpt: Path, seq: str,
                  prof: Profile, device_name: str) -> dict:
    """Depth net, AD-VO net and end-to-end frames/s at the profile's size, FLOPs per frame and the fraction
    of the measured matmul peak; written to WORK/speed.json (kept on --resume)."""
    import numpy as np
    import torch

    from depth.engine.atomic import atomic_write_text
    from depth.engine.device import resolve_device
    from depth.inference import DisparityPredictor
    from pipeline.cache import DisparityCache, LiveDisparity
    from vo.inference import PosePredictor
    from vo.sources import ArraySequence

    path = work / "speed.json"
    if path.is_file():
        return json.loads(path.read_text())
    device = resolve_device(device_name)
    peak = matmul_peak_gflops(device)
    depth = DisparityPredictor.from_checkpoint(depth_ckpt, device=device, post_process=True)
    vo = PosePredictor.from_checkpoint(advo_ckpt, device)
    w, h = depth.input_size
    rows = []

    def add(what, fps, gflop):
        rows.append({"what": what, "fps_median": round(fps["median"], 2), "fps_best": round(fps["best"], 2),
                     "gflop_per_frame": round(gflop, 3), "gflops_median": round(gflop * fps["median"], 2),
                     "peak_fraction": round(gflop * fps["median"] / peak, 4)})

    for batch in (1, 8):
        images = torch.rand(batch, 3, h, w)
        fps = timed_fps(lambda: depth.predict(images), batch, prof.speed_seconds, device)
        add(f"depth net ({prof.depth_encoder}) {w}x{h}, Godard post-processing, batch {batch}", fps,
            gflops_of(lambda: depth.predict(images)) / batch)
    cached = DisparityCache(cache_dir).sequence(seq)
    n = min(len(cached), prof.e2e_frames)
    frames = ArraySequence(np.stack([cached[i] for i in range(n)]))
    vo_gflop = gflops_of(lambda: vo.run_sequence(frames, batch_size=32)) / n
    for batch in (1, 32):
        fps = timed_fps(lambda: vo.run_sequence(frames, batch_size=batch), n, prof.speed_seconds, device)
        add(f"AD-VO net {vo.input_size[0]}x{vo.input_size[1]} on preloaded disparity, batch {batch}"
            f"{' (online: one new frame at a time)' if batch == 1 else ''}", fps, vo_gflop)
    live = LiveDisparity(depth, data, device=device, batch_size=1)
    e2e_n = min(prof.e2e_frames, len(cached))

    def end_to_end():
        return vo.run_sequence(_FirstFrames(live.sequence(seq), e2e_n), batch_size=1)

    depth_gflop = rows[0]["gflop_per_frame"]
    fps = timed_fps(end_to_end, e2e_n, 0.0, device)  # one warm-up, three timed passes over e2e_n frames
    add(f"end to end: PNG decode -> depth net -> AD-VO, frame by frame (batch 1, {e2e_n} frames of {seq})", fps,
        depth_gflop + vo_gflop)
    result = {"device": str(device), "matmul_peak_gflops": round(peak, 1), "matmul": "2048x2048 fp32 torch.mm, best of 10",
              "torch_threads": torch.get_num_threads(), "rows": rows}
    atomic_write_text(path, json.dumps(result, indent=2) + "\n")
    return result


# --------------------------------------------------------------------------------------------- report
def machine_info() -> dict:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "platform": platform.platform(),
            "load_average_at_start": [round(x, 2) for x in os.getloadavg()]}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def _fmt_s(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    return f"{seconds / 60:.1f} min" if seconds >= 90 else f"{seconds:.1f} s"


def write_report(work: Path, state: State, prof: Profile, methods: dict, speed: dict, args, wall_s: float,
                 tests: list[tuple[str, int]], kitti: str | None, skills: dict | None = None,
                 scaled: dict | None = None) -> Path:
    from depth.engine.atomic import atomic_write_text

    lengths = kitti_lengths()
    labels = {r.key: r.label for r in ROWS}
    ours = {labels[k]: m for k, m in methods.items()}
    order = check_ordering(methods)
    steps = state.steps
    step_total = sum(v["seconds"] for v in steps.values())
    projections = {}
    measured = workload(prof, lengths)
    for name, other in PROFILES.items():
        if other.size == prof.size and other.depth_encoder == prof.depth_encoder and not kitti:
            projections[name] = project(steps, workload(other, lengths), prof.speed_seconds, other.speed_seconds,
                                        os.cpu_count() or 1)
    world = "real KITTI odometry images" if kitti else "advo's synthetic world along the real KITTI trajectories"
    paper_note = ("the paper's own numbers, real KITTI (same sequences; our networks and training budget differ)" if kitti else
                  "the paper's own numbers: REAL KITTI, NOT COMPARABLE with the synthetic-world numbers above")
    cmd = "python tools/benchmark_vo.py " + shlex.join(sys.argv[1:] if args.argv is None else args.argv)
    machine = state.data.get("machine") or machine_info()
    md = [f"# AD-VO benchmark, profile `{prof.name}` ({world})", "",
          f"Command: `{cmd}`  ", f"Work folder: `{work}`  ",
          f"Machine: {machine['cpu']}, {machine['cores']} cores, torch {machine['torch']} ({machine['torch_threads']} threads)"
          + (f", GPU {machine['gpu']}" if machine.get("gpu") else "") + f", load average at start {machine['load_average_at_start']}  ",
          f"Wall time: {_fmt_s(wall_s)} this invocation; {_fmt_s(step_total)} summed over all steps of the run "
          f"({len(state.data['invocations'])} invocation(s)).", ""]
    if prof.name == "smoke":
        md += ["**Smoke profile: a plumbing check. The networks are barely trained; the numbers mean nothing.**", ""]
    md += ["## Budget", "",
           f"- size {prof.size[0]}x{prof.size[1]} (render, depth net, VO nets)",
           "- training: " + ("KITTI 00-07, whole" if kitti else
                             f"{len(train_plan(prof, lengths))} sequences: {prof.train_slices} slice(s) x "
                             f"{prof.train_frames or 'all'} frames of each of 00-07 ({measured['train_frames']} frames)"),
           "- test: " + ", ".join(f"{s} first {n} frames" for s, n in tests),
           f"- depth: {prof.depth_encoder}, {prof.depth_epochs} epoch(s) x {prof.depth_steps or 'all'} steps of "
           f"{prof.depth_batch}, Adam {prof.depth_lr:g} (Godard's loss and augmentation)",
           f"- VO rows: {prof.vo_epochs} epoch(s) over {measured['triples_per_epoch']} triples, batch {prof.vo_batch}, "
           f"Adam {prof.vo_lr:g} halved every {prof.vo_lr_step} epoch(s), alpha 350 (every learned row the same)", ""]
    md += ["## Table 1-2 layout: t_err [%] / r_err [deg/m] (KITTI devkit, 100..800 m sub-sequences)", "",
           format_table(ours, [s for s, _ in tests]), "",
           "avg: pooled over all sub-sequences of 08-10 (the devkit's mean); std: spread of the per-sequence "
           "errors weighted by their number of sub-sequences. '-': no value (e.g. a sequence shorter than 100 m).", ""]
    md += ["### Expected ordering (paper): AD-VO < D-VO (SO) < D-VO (no SO) in translation error", "",
           f"- {order['text']}",
           "- per sequence: " + ", ".join(f"{s} {'holds' if v else 'does not hold' if v is False else 'n/a'}"
                                          for s, v in order["per_sequence"].items())]
    if order["holds"] is False:
        md += ["- The paper's ordering is NOT reproduced by this run. It is reported as measured, not tuned for. "
               "See the motion skill below (does each net read motion from its input, or output the average "
               "motion?), the training summary (final training losses, epochs) and the oracle row for how far "
               "each net is from what its input allows."]
    if skills:
        ref = skills["reference"]
        md += ["", "### Motion skill: per-frame motion against the constant predictor (`vo/skill.py`)", "",
               f"skill = 1 - MSE / MSE of always predicting the training set's mean frame-to-frame motion "
               f"({ref['trans'][2]:.3f} m forward, yaw {ref['euler'][1]:.4f} rad): 1 is perfect, 0 means the net "
               "outputs its training average whatever it sees, below 0 is worse than that. Test: 08-10 pooled; "
               "train: " + ", ".join(next((e['train']['sequences'] for e in skills['rows'].values() if e.get('train')), []))
               + " (sequences the nets were fitted to). A net with train skill well above its test skill has memorised "
               "its training streets; a mean forward step above the truth is a scale error that t_err inherits "
               "(skip-ordering trains on 2-frame steps too, so a net that cannot see the step size drifts towards "
               "the mean of 1- and 2-frame steps).", ""] + format_skill(skills)
    if scaled:
        md += ["", "### Diagnostic: every row with its scale from the GT path length (uses the ground truth)", "",
               "Each run's translations multiplied, per sequence, by the GT path length over the predicted path "
               "length (`scale_to_gt_path`), then evaluated again; r_err does not change. What is left is the "
               "error in direction and in the frame-to-frame variation of the step: if the ordering holds here "
               "but not above, the rows differ above by a global scale bias.", ""]
        md += format_scaled(scaled, [s for s, _ in tests]) + ["", f"- scaled: {scaled['ordering']['text']}"]
    md += ["", f"### {paper_note}", "", format_table(paper_methods(), exact=True), "",
           f"Paper's ordering: {check_ordering({k: paper_methods()[v] for k, v in PAPER_KEYS.items()})['text']}.", ""]
    md += ["## Training summary", "", "| row | epochs | triples seen | final train loss | rot part | trans part | seconds |",
           "|---|---|---|---|---|---|---|"]
    for row in ROWS:
        t = steps.get(f"vo-train:{row.key}")
        if t:
            md.append(f"| {row.key} | {t['epochs']} | {t['triples']} | {_g(t.get('final_train_loss'))} | "
                      f"{_g(t.get('final_train_rot'))} | {_g(t.get('final_train_trans'))} | {t['seconds']:.0f} |")
    if "depth" in steps:
        d = steps["depth"]
        md += ["", f"Depth net: {d['steps']} steps, {d['images_per_s']} images/s, final loss {_g(d.get('final_loss'))}, "
                   f"{d['seconds']:.0f} s."]
    md += ["", "## Trajectories (x-z, like the paper's Fig. 3)", "", "![08-10](eval/fig3_xz.png)", "",
           "Per sequence (full extent, every row): " + ", ".join(f"[{s}](eval/{s}_trajectory.png)" for s, _ in tests)
           + "; error curves: " + ", ".join(f"[{s}](eval/{s}_errors.png)" for s, _ in tests) + ", [all](eval/all_errors.png).", ""]
    md += [f"## Speed ({speed['device']}; fp32 matmul peak measured in this run: {speed['matmul_peak_gflops']} GFLOP/s, "
           f"{speed['matmul']}; torch threads {speed['torch_threads']})", "",
           "| what | frames/s (median) | frames/s (best) | GFLOP/frame | GFLOP/s | fraction of matmul peak |", "|---|---|---|---|---|---|"]
    for r in speed["rows"]:
        md.append(f"| {r['what']} | {r['fps_median']} | {r['fps_best']} | {r['gflop_per_frame']} | {r['gflops_median']} | "
                  f"{100 * r['peak_fraction']:.1f} % |")
    md += ["", "Per row, whole test sequences (vo run: batch 32 from the cache / images; baseline: frame by frame):", ""]
    for row in ROWS:
        pre = f"baseline:{row.key}" if row.kind == "baseline" else f"vo-run:{row.key}"
        s, n = _sum(steps, pre, "seconds"), _sum(steps, pre, "frames")
        if n:
            md.append(f"- {row.key}: {n / s:.1f} frames/s ({int(n)} frames in {s:.1f} s, incl. start-up)")
    md += ["", "## Step timings", "", "| step | seconds |", "|---|---|"]
    groups: dict[str, float] = {}
    for k, v in steps.items():
        key = k.split(":")[0] + (f" {k.split(':')[1]}" if k.startswith(("vo-", "baseline")) else "")
        groups[key] = groups.get(key, 0.0) + v["seconds"]
    md += [f"| {k} | {v:.1f} |" for k, v in groups.items()]
    if projections:
        md += ["", "## Projected wall time on this machine (rates measured in this run)", ""]
        for name, p in projections.items():
            md.append(f"- `{name}`: " + ("not projectable (a stage has no timing)" if p is None else
                                         f"{_fmt_s(p['total_s'])} at this run's share of the machine; "
                                         f"{_fmt_s(p['cpu_bound_s'])} of CPU time per core"))
        md += ["", "Per-frame stages scale with frames, training with images/triples seen plus the start-up "
                   "cost measured here (so a projection from a tiny run over-weights start-up and warm-up). "
                   f"The steps got {_cpu_share(steps):.0%} of the {os.cpu_count()} cores on average (CPU seconds per "
                   f"wall second; load average at start {machine['load_average_at_start']}). CPU time per core is "
                   "what the run would take alone if its CPU work stayed the same; on an oversubscribed machine "
                   "torch's threads spin while they wait, so both figures overstate an idle-machine run."]
        if _cpu_share(steps) < 0.8:
            md += ["", f"**Warning: this run had only {_cpu_share(steps):.0%} of the machine (other jobs were running): "
                       "its timings and projections do not describe an idle machine.**"]
    md += ["", "## Notes", "",
           "- Synthetic-world numbers are not comparable with any KITTI number: other images, exact "
           "calibration, no dynamic objects, far fewer training frames." if not kitti else
           "- Real KITTI images; frame budgets do not apply (the stages read whole sequences).",
           "- Classical rows: `advo baseline` (OpenCV tracks, 5-point RANSAC); GT-scale row uses one global factor "
           "from the ground truth's position range, as the paper treats VISO2-M.",
           "- Flow-VO: Farneback flow of each pair as input (the P-CNN / Flowdometry role), not P-CNN itself.",
           "- Oracle row: AD-VO trained and run on the synthetic world's exact disparity (n/a on real KITTI).",
           ""]
    report_md = work / "report.md"
    atomic_write_text(report_md, "\n".join(md))
    report = {"profile": asdict(prof), "command": cmd, "machine": machine, "kitti": kitti,
              "wall_s_this_invocation": round(wall_s, 1), "wall_s_all_steps": round(step_total, 1),
              "tests": dict(tests), "workload": measured, "table": methods, "ordering": order, "motion_skill": skills, "scaled_to_gt_path": scaled,
              "paper_real_kitti_not_comparable": paper_methods(), "speed": speed, "steps": steps,
              "projections": projections,
              "plots": sorted(str(p.relative_to(work)) for p in (work / "eval").glob("*.png"))}
    atomic_write_text(work / "report.json", json.dumps(_finite(report), indent=2) + "\n")
    return report_md


def _cpu_share(steps: dict) -> float:
    """CPU seconds per wall second per core over the steps that recorded both."""
    timed = [v for v in steps.values() if "cpu_seconds" in v]
    wall = sum(v["seconds"] for v in timed)
    return sum(v["cpu_seconds"] for v in timed) / max(wall * (os.cpu_count() or 1), 1e-9) if timed else float("nan")


def _g(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ----------------------------------------------------------------------------------------------- main
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", choices=sorted(PROFILES), default="smoke")
    p.add_argument("--work", default=None, help="working folder (default bench-out/vo-PROFILE)")
    p.add_argument("--resume", action="store_true", help="continue the run in --work (every finished step is skipped)")
    p.add_argument("--kitti", default=None, metavar="ROOT",
                   help="real KITTI odometry root (sequences/00..10 with image_2, image_3; poses/00..10.txt): no synth, no oracle row")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    o = p.add_argument_group("overrides of the profile's settings")
    o.add_argument("--size", default=None, help="WxH")
    o.add_argument("--train-frames", type=int, default=None, help="frames per training slice (0: whole trajectories)")
    o.add_argument("--train-slices", type=int, default=None)
    o.add_argument("--test-frames", type=int, nargs=3, default=None, metavar=("N08", "N09", "N10"), help="0: whole sequence")
    o.add_argument("--depth-encoder", default=None, choices=("lite", "vgg", "resnet18", "resnet50"))
    o.add_argument("--depth-epochs", type=int, default=None)
    o.add_argument("--depth-steps", type=int, default=None, help="steps per depth epoch (0: every pair)")
    o.add_argument("--vo-epochs", type=int, default=None)
    o.add_argument("--vo-lr", type=float, default=None)
    o.add_argument("--vo-lr-step", type=int, default=None)
    args = p.parse_args(argv)
    args.argv = argv
    return args


def resolve_profile(args) -> Profile:
    from pipeline.synth import parse_size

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
    return replace(prof, **changes)


def check_kitti(root: Path) -> None:
    from pipeline.errors import InputError

    for s in TRAIN_SEQS + TEST_SEQS:
        for need in (root / "sequences" / s / "image_2", root / "sequences" / s / "image_3",
                     root / "sequences" / s / "calib.txt", root / "poses" / f"{s}.txt"):
            if not need.exists():
                raise InputError(f"{need}: missing (--kitti needs the odometry layout with colour images and poses of 00-10)")


def run(args) -> int:
    started = clock()
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    prof = resolve_profile(args)
    work = Path(args.work or REPO / "bench-out" / f"vo-{prof.name}")
    kitti = str(Path(args.kitti).resolve()) if args.kitti else None
    if kitti:
        check_kitti(Path(kitti))  # before anything is written
    settings = {"profile": prof.name, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(prof).items()},
                "kitti": kitti}
    state = State(work, settings, args.resume)
    state.data.setdefault("machine", machine_info())
    state.data["invocations"].append({"started": time.strftime("%Y-%m-%d %H:%M:%S"),
                                      "command": shlex.join(sys.argv if args.argv is None else ["benchmark_vo.py", *args.argv])})
    state.save()
    lengths = kitti_lengths()
    if kitti:
        data, gt_dir = Path(kitti), Path(kitti) / "poses"
        train_names, tests = list(TRAIN_SEQS), [(s, lengths[s]) for s in TEST_SEQS]
    else:
        data, gt_dir = work / "data", work / "data" / "poses"
        plan = train_plan(prof, lengths)
        tests = test_plan(prof, lengths)
        workers = (os.cpu_count() or 1) if prof.name == "full" else 0
        synthesize(state, data, plan + [(s, s, 0, n, int(s)) for s, n in tests], prof.size, workers)
        train_names = [name for name, *_ in plan]
    test_names = [s for s, _ in tests]
    depth_ckpt = train_depth(state, work, data, train_names, prof, args.device)
    cache_dir = build_cache(state, work, data, train_names + test_names, depth_ckpt, prof, args.device)
    run_baselines(state, work, data, cache_dir, test_names)
    models = train_vo_rows(state, work, data, cache_dir, train_names, test_names, prof, args.device, bool(kitti))
    run_vo_rows(state, work, data, cache_dir, models, test_names, args.device, bool(kitti))
    skill_names = skill_train_names(train_names, bool(kitti))
    run_vo_rows_on_train(state, work, data, cache_dir, models, skill_names, args.device, bool(kitti))
    run_constant(work, gt_dir, train_names, tests)
    ev, methods = evaluate_rows(state, work, gt_dir, test_names, bool(kitti))
    skills = motion_skills(work, gt_dir, train_names, skill_names, test_names, bool(kitti))
    scaled = evaluate_scaled(work, gt_dir, test_names, bool(kitti))
    t0 = clock()
    fresh = not (work / "speed.json").is_file()
    speed = measure_speed(work, data, depth_ckpt, cache_dir, models["ad-vo"], test_names[1], prof, args.device)
    if fresh:
        state.record("speed", t0)
    wall, cpu = clock()
    wall -= started[0]
    state.data["invocations"][-1]["wall_s"] = round(wall, 1)
    state.data["invocations"][-1]["cpu_share"] = round((cpu - started[1]) / max(wall * (os.cpu_count() or 1), 1e-9), 3)
    state.save()
    report = write_report(work, state, prof, methods, speed, args, wall, tests, kitti, skills, scaled)
    print(report.read_text())
    print(f"wrote {report} and {work / 'report.json'}")
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from pipeline.errors import InputError

    try:
        return run(args)
    except InputError as err:
        print(f"benchmark_vo: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
