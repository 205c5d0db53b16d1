"""WORK/benchmark.json: a run's settings and the timings of its steps; the clock and the machine."""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

STATE_FILE = "benchmark.json"


def clock() -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process and its reaped children: DataLoader and render workers)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter(), me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


class State:
    """WORK/benchmark.json: the run's settings (a resumed run must match them) and the seconds and work
    units of every step that ran (skipped steps keep the timings of the invocation that ran them)."""

    def __init__(self, work: Path, settings: dict, resume: bool):
        from advo.depth.errors import InputError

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
        from advo.depth.engine.atomic import atomic_write_text

        atomic_write_text(self.path, json.dumps(self.data, indent=2) + "\n")


def machine_info() -> dict:
    """CPU, cores, torch and its threads, Python, platform, load average (and the GPU, if any)."""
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
