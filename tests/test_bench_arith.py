"""bench_arith's share of the peak, hand-worked, its peak measured on a small product, and its table."""
import pytest

from _tools import tools_module  # noqa: F401  (the fixture)


@pytest.fixture
def bench(tools_module):  # noqa: F811
    return tools_module("bench_arith")


def test_share_of_the_peak_is_the_rate_over_the_peak(bench):
    # 5 GFLOP in 10 ms is 500 GOP/s: half of a 1000 GOP/s peak
    assert bench.share(10.0, 5.0, 1000.0) == pytest.approx(0.5)
    assert bench.share(20.0, 5.0, 1000.0) == pytest.approx(0.25)


@pytest.mark.parametrize("kind", ["int8", "fp32", "bf16"])
def test_a_small_products_peak_is_a_positive_rate(bench, kind):
    assert bench.peak(kind, 64, repeats=2) > 0


def test_the_table_has_a_row_per_net_and_count(bench):
    rows = [{"threads": 1, "net": "depth", "precision": "int8", "ms_per_pass": 10.0, "gflop_per_pass": 5.0,
             "peak_gops": 1000.0, "share": 0.5},
            {"threads": 2, "net": "AD-VO", "precision": "bf16", "ms_per_pass": 1.0, "gflop_per_pass": 0.2,
             "peak_gops": 400.0, "share": 0.5}]
    lines = bench.markdown({"rows": rows}).splitlines()
    assert len(lines) == 4
    assert lines[2] == "| 1 | depth (int8) | 10.00 | 5.000 | 500 | 1000 | 50 % |"
    assert lines[3] == "| 2 | AD-VO (bf16) | 1.00 | 0.200 | 200 | 400 | 50 % |"
