"""tools/bench_transfer.py: the protocol's arithmetic (seed spread, pooling, the rule) on hand-worked values,
its rendering choices, and main end to end with the measuring stubbed (the real drives are a benchmark)."""
import json

import numpy as np
import pytest

from _tools import tools_module  # noqa: F401  (the fixture)


def test_default_held_out_is_the_first_family_the_recipe_does_not_render(tools_module):
    bench = tools_module("bench_transfer")
    assert bench.default_held_out(["streets", "narrow", "open-road"], ("streets",)) == "narrow"
    assert bench.default_held_out(["open-road", "streets"], ("streets",)) == "open-road"
    assert bench.default_held_out(["streets"], ("streets",)) is None
    assert bench.default_held_out(["streets", "city"]) == "city"  # the shipped recipe renders streets only


def test_summarise_mean_over_drives_spread_over_seeds(tools_module):
    bench = tools_module("bench_transfer")
    s = bench.summarise({0: [1.0, 3.0], 1: [5.0, None, 7.0]})  # seed means 2 and 6
    assert (s["mean"], s["spread"], s["min"], s["max"], s["drives"]) == (4.0, 2.0, 1.0, 7.0, 4)
    assert s["seed_means"] == {0: 2.0, 1: 6.0}
    three = bench.summarise({0: [1.0], 1: [4.0], 2: [2.0]})
    assert three["spread"] == 1.5  # half of the highest less the lowest seed mean
    assert bench.summarise({0: [None], 1: []})["mean"] is None


DRIVES = {"streets": {0: {"40": {"t_err_pct": 1.0}, "41": {"t_err_pct": 3.0}}, 1: {"40": {"t_err_pct": 5.0}, "41": {"t_err_pct": 7.0}}},
          "open-road": {0: {"40": {"t_err_pct": 10.0}}, 1: {"40": {"t_err_pct": 14.0}}}}


def test_aggregate_pools_the_own_families_seed_by_seed(tools_module):
    bench = tools_module("bench_transfer")
    one = bench.aggregate(DRIVES, ["streets"], metrics=("t_err_pct",))
    assert one["own families"] == one["streets"] and one["streets"]["t_err_pct"]["mean"] == 4.0
    assert (one["open-road"]["t_err_pct"]["mean"], one["open-road"]["t_err_pct"]["spread"]) == (12.0, 2.0)
    both = bench.aggregate(DRIVES, ["streets", "open-road"], metrics=("t_err_pct",))["own families"]["t_err_pct"]
    # seed 0: (1 + 3 + 10) / 3, seed 1: (5 + 7 + 14) / 3
    assert both["mean"] == pytest.approx(40 / 6) and both["spread"] == pytest.approx((26 / 3 - 14 / 3) / 2)


def summary(own, own_spread, road, road_spread):
    def s(mean, spread):
        return {"t_err_pct": {"mean": mean, "spread": spread}}
    return {"summary": {"streets": s(own, own_spread), "open-road": s(road, road_spread), "own families": s(own, own_spread)},
            "held_out": "open-road"}


def test_the_rule_needs_a_gain_beyond_the_spread_and_no_family_worse_beyond_its_own(tools_module):
    bench = tools_module("bench_transfer")
    ref = summary(4.0, 1.0, 12.0, 2.0)
    v = bench.verdict(ref, summary(2.5, 0.5, 13.5, 1.0))  # gain 1.5 > 1.0; open-road +1.5 <= 2.0
    assert v["adopt"] and v["gain"] == 1.5 and v["spread"] == 1.0 and v["worse"] == []
    assert not bench.verdict(ref, summary(3.5, 0.5, 12.0, 2.0))["adopt"]  # gain 0.5 within the spread
    v = bench.verdict(ref, summary(2.0, 0.5, 14.5, 1.0))  # open-road +2.5 beyond its spread 2.0
    assert not v["adopt"] and v["worse"] == ["open-road"]
    assert not bench.verdict(ref, summary(2.5, 1.6, 12.0, 2.0))["adopt"]  # the larger spread counts (the candidate's)
    # a transfer gain: the held-out family better beyond its spread, the own family no worse beyond its own
    v = bench.verdict(ref, summary(4.5, 1.0, 9.0, 2.0))
    assert v["adopt"] and v["held_out_gain"] == 3.0 and v["held_out_spread"] == 2.0
    assert not bench.verdict(ref, summary(5.5, 1.0, 9.0, 2.0))["adopt"]  # the own family worse beyond its spread
    assert not bench.verdict(ref, summary(4.0, 1.0, 10.5, 2.0))["adopt"]  # held-out gain 1.5 within its spread
    # only the held-out family driven (no own family's mean): the rule on the held-out family alone
    alone = {"summary": {"open-road": summary(0, 0, 12.0, 2.0)["summary"]["open-road"],
                         "own families": {"t_err_pct": {"mean": None, "spread": None}}}, "held_out": "open-road"}
    v = bench.verdict(alone, dict(alone, summary=dict(alone["summary"], **{"open-road": {"t_err_pct": {"mean": 9.0, "spread": 1.0}}})))
    assert v["adopt"] and v["gain"] is None and v["held_out_gain"] == 3.0


def test_render_family_drives_the_validation_windows_in_the_family(tools_module, tmp_path, monkeypatch):
    bench = tools_module("bench_transfer")
    calls = []
    monkeypatch.setattr(bench, "synth", lambda *a, **k: calls.append((a, k)))
    assert bench.render_family(tmp_path, "narrow", 150, "320x96", 1) == list(bench.train_demo_weights.VALIDATION_WINDOWS)
    assert [(a[1], k["trajectory"], k["start"]) for a, k in calls] == [
        (seq, traj, start) for seq, (traj, start) in bench.train_demo_weights.VALIDATION_WINDOWS.items()]
    assert {(k["family"], k["streets"], k["seed"]) for _, k in calls} == {("streets", "narrow", 1)}
    calls.clear()
    bench.render_family(tmp_path, "open-road", 150, "320x96", 0)
    assert {(k["family"], k["streets"]) for _, k in calls} == {("open-road", "drawn")}


def test_path_ratio_against_the_true_path(tools_module, tmp_path):
    bench = tools_module("bench_transfer")
    (tmp_path / "poses").mkdir()
    rows = [np.hstack([np.eye(3), [[0.0], [0.0], [z]]]).ravel() for z in (0.0, 1.0, 3.0)]  # 3 m along z
    np.savetxt(tmp_path / "poses" / "40.txt", rows)
    assert bench.path_ratio(tmp_path, "40", 1.5) == pytest.approx(0.5)


def test_bad_arguments_stop_before_any_work(tools_module):
    bench = tools_module("bench_transfer")
    for argv in (["--world-seeds", "0"], ["--world-seeds", "0", "0"], ["--world-seeds", "0", "100"],
                 ["--families", "streets", "--held-out", "city"], ["--families", "mars"], ["--frames", "1"]):
        with pytest.raises(SystemExit):
            bench.parse_args(argv)


def test_main_writes_the_report_and_applies_the_rule(tools_module, tmp_path, monkeypatch, capsys):
    bench = tools_module("bench_transfer")
    errors = {"shipped": {"streets": 4.0, "open-road": 12.0}, "better": {"streets": 2.0, "open-road": 12.5}}

    def measure(world, out, classical, seqs, args, run_base):
        family, seed = world.name.rsplit("-s", 1)
        base = errors[args.label][family] + (1.0 if seed == "1" else 0.0)  # seed 1 reads 1 % worse: spread 0.5
        return {seq: {"t_err_pct": base + i, "path_ratio": 1.0, "depth_20-40": 0.2} for i, seq in enumerate(seqs)}

    monkeypatch.setattr(bench, "render_family", lambda world, family, frames, size, seed: ["40", "41"])
    monkeypatch.setattr(bench, "measure_world", measure)
    common = ["--work", str(tmp_path), "--families", "streets", "open-road", "--frames", "10"]
    assert bench.main(common) == 0
    ref = json.loads((tmp_path / "shipped" / "transfer.json").read_text())
    assert ref["held_out"] == "open-road" and ref["families"] == ["streets", "open-road"]
    own = ref["summary"]["own families"]["t_err_pct"]
    assert own["mean"] == pytest.approx(5.0) and own["spread"] == pytest.approx(0.5)  # streets only: 4, 5 | 5, 6
    assert ref["summary"]["open-road"]["t_err_pct"]["mean"] == pytest.approx(13.0)
    table = (tmp_path / "shipped" / "transfer.md").read_text()
    assert "| open-road (held out) | 4 |" in table and "Rule: a change is adopted only where" in table
    assert "5.00 ± 0.50 [4.00, 6.00]" in table
    capsys.readouterr()
    assert bench.main(common + ["--label", "better", "--compare", str(tmp_path / "shipped" / "transfer.json")]) == 0
    printed = capsys.readouterr().out
    assert "own-family gain 2.000 against spread 0.500" in printed and "-> ADOPT" in printed
    verdict = json.loads((tmp_path / "better" / "transfer.json").read_text())["verdict"]
    assert verdict["adopt"] and verdict["worse"] == []


def test_only_depth_measures_the_depth_net_alone_and_keeps_the_full_report(tools_module, tmp_path, monkeypatch, capsys):
    bench = tools_module("bench_transfer")
    (tmp_path / "shipped").mkdir()
    (tmp_path / "shipped" / "transfer.json").write_text("{}")  # a full report of the label: left alone
    monkeypatch.setattr(bench, "render_family", lambda world, family, frames, size, seed: ["40"])
    monkeypatch.setattr(bench, "measure_world", lambda *a: pytest.fail("--only depth ran a drive"))
    rel = {"streets": 0.1, "open-road": 0.3}

    def depth_rows(world, seqs, args, post_process, precision="auto"):
        family, seed = world.name.rsplit("-s", 1)
        return {seq: {"depth_abs_rel": rel[family] + 0.02 * int(seed), "depth_0-10": 0.05} for seq in seqs}

    monkeypatch.setattr(bench, "depth_rows", depth_rows)
    common = ["--work", str(tmp_path), "--families", "streets", "open-road", "--frames", "10", "--only", "depth"]
    assert bench.main(common) == 0
    assert (tmp_path / "shipped" / "transfer.json").read_text() == "{}"
    report = json.loads((tmp_path / "shipped" / "transfer-depth.json").read_text())
    s = report["summary"]
    assert s["streets"]["depth_abs_rel"]["mean"] == pytest.approx(0.11) and s["streets"]["depth_abs_rel"]["spread"] == pytest.approx(0.01)
    assert s["open-road"]["t_err_pct"]["mean"] is None
    table = (tmp_path / "shipped" / "transfer-depth.md").read_text()
    assert "| streets | 2 | 0.110 ± 0.010" in table and "t_err" not in table
    rel["open-road"] = 0.2  # the held-out family improves by 0.1, the own one not at all: no gain beyond the spread
    capsys.readouterr()
    assert bench.main(common + ["--label", "new", "--compare", str(tmp_path / "shipped" / "transfer-depth.json")]) == 0
    assert "depth_abs_rel own-family gain 0.000 against spread 0.010" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # a run's metric cannot decide a depth-only report
        bench.parse_args(common + ["--metric", "t_err_pct"])


def test_a_ground_baseline_is_reused_only_at_the_drives_own_camera_height_and_code(tools_module, tmp_path, monkeypatch):
    from types import SimpleNamespace

    import advo.pipeline.data.kitti as kitti
    import advo.pipeline.stages.classical_vo as stage
    from advo.depth.engine.config import save_config

    shipped = tools_module("bench_shipped")
    seq_dir = tmp_path / "world" / "sequences" / "40"
    seq_dir.mkdir(parents=True)
    (seq_dir / "synth_config.yaml").write_text("camera_height_m: 1.5\n")
    monkeypatch.setattr(kitti, "open_sequence", lambda data, seq=None: SimpleNamespace(path=seq_dir))
    ran = []

    def baseline(conf):  # what the stage saves: the config with the height it resolved
        conf = stage.with_camera_height(conf, seq_dir)
        ran.append(conf.ground.camera_height)
        save_config(conf, tmp_path / "out" / "40_baseline.yaml")
        (tmp_path / "out" / "40.txt").write_text("")

    monkeypatch.setattr(stage, "main", baseline)
    for _ in range(2):
        shipped.classical_drive(tmp_path / "world", "40", tmp_path / "out", scale="ground")
    assert ran == [1.5]  # the second call reused the first
    (seq_dir / "synth_config.yaml").write_text("camera_height_m: 1.6\n")  # re-rendered at another height
    shipped.classical_drive(tmp_path / "world", "40", tmp_path / "out", scale="ground")
    assert ran == [1.5, 1.6]
    shipped.classical_drive(tmp_path / "world", "40", tmp_path / "out")  # the GT scale is another config
    assert len(ran) == 3
    for _ in range(2):
        shipped.classical_drive(tmp_path / "world", "40", tmp_path / "out", scale="ground")
    assert len(ran) == 4  # back to the ground's config once, then reused
    monkeypatch.setattr(shipped, "classical_code", lambda: "another tracker")  # the classical code changed
    shipped.classical_drive(tmp_path / "world", "40", tmp_path / "out", scale="ground")
    assert len(ran) == 5 and (tmp_path / "out" / "40_code.txt").read_text() == "another tracker"
