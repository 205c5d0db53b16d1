"""tools/bench_int8.py on a tiny untrained net and a short rendered drive: every arm it can build runs, the
report holds the accuracy and speed keys, and fp32's ratio to itself is exactly 1."""
import json

import pytest

from _ckpts import depth_checkpoint
from advo.depth.engine.precision import int8_unavailable
from _synth_short import SEQ, synth_short
from _tools import tools_module  # noqa: F401  (the fixture)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    return synth_short(tmp_path_factory)


def test_bench_int8_on_a_tiny_net(tools_module, synth_root, tmp_path, capsys):  # noqa: F811
    bench = tools_module("bench_int8")
    ckpt = depth_checkpoint(tmp_path / "d.pt", (64, 32), meta={"baseline_m": 0.54})
    seq = str(synth_root / "sequences" / SEQ)
    out = tmp_path / "r.json"
    assert bench.main(["--ckpt", str(ckpt), "--calib", seq, "--data", seq, "--calib-frames", "4", "--frames", "4",
                       "--batch", "2", "--rounds", "2", "--arms", "fp32", "int8", "--pp-arms", "int8",
                       "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert "avx512_vnni" in report["machine"]["flags"] and "avx512_vnni" in capsys.readouterr().out
    assert report["speed"]["fp32"]["speed_vs_fp32_median"] == 1.0 and report["accuracy"]["fp32"]["abs_rel_80m"] > 0
    if int8_unavailable("cpu") is not None:  # a CPU without int8 arithmetic: the arms are left out, said so
        assert set(report["speed"]) == {"fp32"}
        return
    assert set(report["accuracy"]) == {"fp32", "int8", "int8+pp"} and set(report["speed"]) == {"fp32", "int8"}
    assert 0 < report["accuracy"]["int8"]["disp_median_rel_diff"] < 0.2
