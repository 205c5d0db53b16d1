"""tools/bench_realtime.py's pure parts: the CPU's flags read from /proc/cpuinfo text, frames per second, the tracker
settings of an A/B."""
import dataclasses
import importlib.util
import math
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("bench_realtime", Path(__file__).resolve().parents[1] / "tools" / "bench_realtime.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

CPUINFO = """processor\t: 0
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse avx2 avx512f avx512_vnni avx512_bf16 avx_vnni
processor\t: 1
model name\t: AMD EPYC 9R14
flags\t\t: fpu sse avx2 avx512f avx512_vnni avx512_bf16 avx_vnni
"""


def test_cpu_flags_names_the_arithmetic_the_cpu_has_and_counts_processors():
    got = bench.cpu_flags(CPUINFO)
    assert got == {"model": "AMD EPYC 9R14", "flags": ["avx2", "avx512f", "avx512_vnni", "avx512_bf16", "avx_vnni"],
                   "cores": 2}
    assert "amx_int8" not in got["flags"]  # no AMX listed, none reported
    assert bench.cpu_flags("flags : avx2 amx_bf16 amx_int8\n")["flags"] == ["avx2", "amx_bf16", "amx_int8"]


def test_frames_per_second():
    assert bench.frames_per_second(300, 12.0) == 25.0
    assert math.isnan(bench.frames_per_second(300, 0.0))


def test_the_avx2_emulation_caps_every_library_and_the_policy_reads_an_avx2_cpu():
    from advo.depth.engine.precision import resolve_precision

    epyc = set(CPUINFO.split("flags\t\t: ")[1].split("\n")[0].split())
    capped = bench.capped_flags(epyc | {"amx_int8", "amx_bf16", "fma"})
    assert capped == {"fpu", "sse", "avx2", "fma"}
    assert bench.emulation("native") == {}
    env = bench.emulation("avx2")
    assert env["ONEDNN_MAX_CPU_ISA"] == "AVX2" and env["ATEN_CPU_CAPABILITY"] == "avx2"
    assert "AVX512_SKX" in env["OPENCV_CPU_DISABLE"].split(",") and "AVX512F" in env["NPY_DISABLE_CPU_FEATURES"].split()
    # what `advo run` then resolves: no bf16 for AD-VO, which a capped oneDNN would emulate
    assert resolve_precision("auto", "cpu", flags=capped).name == "fp32"
    assert resolve_precision("auto", "cpu", flags=epyc).name == "bf16"


def test_tracker_settings_change_the_fallbacks_tracker_and_refuse_other_keys(monkeypatch):
    from advo.pipeline.classical.fallback_config import RotationFallbackConfig

    assert bench.tracker_settings(["lk_window=15", "lk_levels=4"]) == {"lk_window": 15, "lk_levels": 4}
    for bad in (["lk_window"], ["ransac_threshold=1"]):  # not a TrackerConfig key
        with pytest.raises(SystemExit, match="KEY=VALUE"):
            bench.tracker_settings(bad)
    monkeypatch.setattr(RotationFallbackConfig, "tracker", RotationFallbackConfig.tracker)  # restored after the test
    default = RotationFallbackConfig().tracker
    bench.use_tracker({"lk_window": 15})
    changed = RotationFallbackConfig().tracker
    assert changed.tracker.lk_window == 15 and changed.tracker.lk_window != default.tracker.lk_window
    assert dataclasses.replace(changed, tracker=default.tracker) == default  # nothing else moved
