"""bench_precision's ratios and tables, hand-worked: a machine without a fast bf16 path times fp32 only,
and its tables say "-" for what was not timed instead of failing or inventing a number."""
import pytest

from _tools import tools_module  # noqa: F401  (the fixture)


@pytest.fixture
def bench(tools_module):  # noqa: F811
    return tools_module("bench_precision")


def fp32_row(bench, **extra):
    row = {"encoder": "resnet18", "size": "320x96", "infer_fps_fp32-nchw": 8.0, "infer_fps_fp32": 12.0,
           "train_steps_per_s_fp32-nchw": 0.5, "train_steps_per_s_fp32": 0.4,
           "infer_peak_fraction_fp32": 0.25, "train_peak_fraction_fp32": 0.125} | extra
    return row


def test_speedups_against_the_nchw_baseline(bench):
    row = fp32_row(bench)
    bench.speedups(row, "infer_fps", ("fp32-nchw", "fp32"))
    assert row["infer_channels_last_speedup"] == pytest.approx(1.5) and row["infer_speedup"] is None
    row["infer_fps_bf16"] = 24.0
    bench.speedups(row, "infer_fps", bench.NET_MODES)
    assert row["infer_speedup"] == pytest.approx(3.0) and row["infer_channels_last_speedup"] == pytest.approx(1.5)


def test_fp32_only_tables_mark_bf16_as_not_timed(bench):
    row = fp32_row(bench)
    modes = ("fp32-nchw", "fp32")
    for key in ("infer_fps", "train_steps_per_s"):
        bench.speedups(row, key, modes)
    stages = {"cache_fps_fp32": 10.5, "run_fps_fp32": 7.25, "cache_speedup": None, "run_speedup": None,
              "run_metrics_fp32": {"t_err_pct": 20.4, "r_err_deg_per_m": 0.07, "ate_m": None}}
    table = bench.markdown({"modes": list(modes), "depth": [row], "stages": stages})
    lines = table.splitlines()
    assert "% of peak (fp32)" in lines[0]
    net = [line for line in lines if line.startswith("| depth resnet18")][0].rstrip(" |").split(" | ")
    assert net[2:6] == ["8.0 / 12.0 / -", "-", "1.50", "25"]
    assert net[6:10] == ["0.50 / 0.40 / -", "-", "0.80", "12"]
    assert "| cache, frames/s | 10.5 | - | - |" in lines
    assert "| advo run t_err_pct | 20.4 | - | |" in lines and "| advo run ate_m | - | - | |" in lines
