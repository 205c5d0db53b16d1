"""Wall time of a profile's workload projected from the step timings of a finished run."""
from __future__ import annotations

import os

from .profiles import PROFILES, Profile, workload
from .rows import ROWS


def sum_steps(steps: dict, prefix: str, key: str) -> float:
    """Sum of ``key`` over the steps named ``prefix`` or ``prefix:...``."""
    return sum(v.get(key, 0.0) for k, v in steps.items() if k == prefix or k.startswith(prefix + ":"))


def cpu_share(steps: dict) -> float:
    """CPU seconds per wall second per core over the steps that recorded both."""
    timed = [v for v in steps.values() if "cpu_seconds" in v]
    wall = sum(v["seconds"] for v in timed)
    return sum(v["cpu_seconds"] for v in timed) / max(wall * (os.cpu_count() or 1), 1e-9) if timed else float("nan")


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
        s, n = sum_steps(steps, prefix, "seconds"), sum_steps(steps, prefix, unit)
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
        wall, cpu = sum_steps(steps, prefix, "seconds"), sum_steps(steps, prefix, "cpu_seconds")
        cpu_bound += value * (cpu / wall if wall > 0 and cpu > 0 else 1.0) / max(cores, 1)
    return {"stages_s": {k: round(v, 1) for k, (v, _) in stages.items()},
            "total_s": round(sum(v for v, _ in stages.values()), 1), "cpu_bound_s": round(cpu_bound, 1)}


def project_profiles(steps: dict, prof: Profile, lengths: dict[str, int]) -> dict[str, dict | None]:
    """`project` of every profile a run of ``prof`` measured the rates of (same size and depth net)."""
    return {name: project(steps, workload(other, lengths), prof.speed_seconds, other.speed_seconds, os.cpu_count() or 1)
            for name, other in PROFILES.items()
            if other.size == prof.size and other.depth_encoder == prof.depth_encoder}
