"""The recipe benchmarks' arm grammar: every token changes the one config field it names, the base stays
untouched, and a misspelt arm stops before any work."""
import sys

import pytest

from _paths import REPO
from _tools import tools_module  # noqa: F401  (the fixture)


def test_depth_arms_change_what_they_name(tools_module):
    from advo.depth.networks import DepthNetConfig
    from advo.depth.train import DepthTrainConfig

    bench = tools_module("bench_depth_recipe")
    base = DepthTrainConfig(model=DepthNetConfig(encoder="lite"), lr=1e-4)
    conf = bench.arm_config("resnet18+fullres+lr3e-4+cosine+init0.05+bs4", base)
    assert (conf.model.encoder, conf.model.init_disparity, conf.loss.full_resolution) == ("resnet18", 0.05, True)
    assert (conf.lr, conf.lr_schedule, conf.batch_size) == (3e-4, "cosine", 4)
    assert bench.arm_config("godard", base) == base  # the old names stay spellings of the new grammar
    assert bench.arm_config("resnet18-fullres", base) == bench.arm_config("resnet18+fullres", base)
    with pytest.raises(SystemExit, match="unknown change 'fulres'"):
        bench.arm_config("resnet18+fulres", base)
    # pairsN narrows the data, not the training config
    assert bench.arm_config("resnet18+pairs60", base) == bench.arm_config("resnet18", base)
    assert (bench.arm_pairs("resnet18+pairs60+cosine"), bench.arm_pairs("resnet18+cosine")) == (60, None)
    with pytest.raises(SystemExit, match="unknown change 'pairsX'"):
        bench.arm_config("resnet18+pairsX", base)


def test_vo_arms_change_what_they_name(tools_module):
    from advo.vo.train import OptimConfig, VOTrainConfig

    bench = tools_module("bench_vo_recipe")
    base = VOTrainConfig(optim=OptimConfig(lr=5e-4))
    conf = bench.arm_config("norm+cosine+lr1e-3", base)
    assert conf.normalise_targets and (conf.optim.schedule, conf.optim.lr) == ("cosine", 1e-3)
    assert bench.arm_config("mini", base) == base
    with pytest.raises(SystemExit, match="unknown change"):
        bench.arm_config("norm+gn", base)
    conf = bench.arm_config("tr+alpha3500+cosine+wu0.2", base)
    assert conf.time_reversal and conf.alpha == 3500 and (conf.optim.schedule, conf.optim.warmup_fraction) == ("cosine", 0.2)
    assert conf.optim.lr == base.optim.lr and not conf.normalise_targets  # nothing else moves
    assert bench.arm_config("bn", base).net.norm == "batch" and conf.net == base.net
    with pytest.raises(SystemExit, match="bad number"):
        bench.arm_config("alphaX", base)
    for removed in ("bn+turn2", "bn+sqrt", "bn+skipw0.25", "bn+freeze0.2", "bn+ema"):  # options no longer in the code
        with pytest.raises(SystemExit, match="unknown change"):
            bench.arm_config(removed, base)
    conf = bench.arm_config("bn+size160x48+x3", base)
    assert (conf.net.norm, conf.net.input_size) == ("batch", (160, 48)) and conf.optim == base.optim
    assert bench.steps_factor("bn+size160x48+x3") == 3.0 and bench.steps_factor("bn") == 1.0
    assert bench.arm_config("bn+bs16+x0.5", base).batch_size == 16 and bench.steps_factor("bs16+x0.5") == 0.5
    with pytest.raises(SystemExit, match="bad size"):
        bench.arm_config("size160", base)
    with pytest.raises(SystemExit, match="bad number"):
        bench.arm_config("bn+xx", base)


def test_demo_weights_export_in_float16_halves_the_file_and_predicts_alike(tools_module, tmp_path):
    import torch

    from _ckpts import depth_checkpoint, vo_checkpoint
    from advo.depth.inference import DisparityPredictor
    from advo.vo.inference import PosePredictor
    from advo.vo.network import VONetConfig

    script = tools_module("train_demo_weights")
    depth = depth_checkpoint(tmp_path / "depth.pt", encoder="lite")
    vo = vo_checkpoint(tmp_path / "vo.pt", VONetConfig(input_size=(64, 32)))
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.depth_train import DepthTrainStageConfig

    parsed = script.parse_overrides(["train.lr_schedule=cosine", "train.lr=3e-4", "train.loss.full_resolution=true"], "--depth-set")
    conf = resolve_config(DepthTrainStageConfig, None, parsed)  # YAML 1.1 reads 3e-4 as text; the config coerces it
    assert (conf.train.lr_schedule, conf.train.lr, conf.train.loss.full_resolution) == ("cosine", 3e-4, True)
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        script.parse_overrides(["train.lr"], "--depth-set")
    sizes = {}
    made = {"kind": "disparity-cache", "cache": "disp-x", "post_process": True}
    for dtype in ("float32", "float16"):
        script.export(depth, vo, tmp_path / dtype, {"what": "test"}, dtype, vo_inputs=made)
        sizes[dtype] = sum((tmp_path / dtype / name).stat().st_size for name in ("depth.pt", "vo.pt"))
    # how the disparities were made is stamped into a VO checkpoint that lacks it, and only there
    assert torch.load(tmp_path / "float16" / "vo.pt", weights_only=True)["inputs"] == made
    assert "inputs" not in torch.load(tmp_path / "float16" / "depth.pt", weights_only=True)
    assert PosePredictor.from_checkpoint(tmp_path / "float16" / "vo.pt", device="cpu").trained_on == made
    script.export(depth, tmp_path / "float16" / "vo.pt", tmp_path / "again", {"what": "test"}, vo_inputs={"kind": "other"})
    assert torch.load(tmp_path / "again" / "vo.pt", weights_only=True)["inputs"] == made  # a recorded one is kept
    assert sizes["float16"] < 0.6 * sizes["float32"]
    image = torch.rand(1, 3, 32, 64)
    full = DisparityPredictor.from_checkpoint(tmp_path / "float32" / "depth.pt", device="cpu", precision="fp32").predict(image)
    half = DisparityPredictor.from_checkpoint(tmp_path / "float16" / "depth.pt", device="cpu", precision="fp32").predict(image)
    torch.testing.assert_close(half, full, rtol=1e-2, atol=1e-4)  # weights rounded to fp16, maths in fp32
    a = PosePredictor.from_checkpoint(tmp_path / "float16" / "vo.pt", device="cpu", precision="fp32")
    b = PosePredictor.from_checkpoint(tmp_path / "float32" / "vo.pt", device="cpu", precision="fp32")
    x = torch.rand(2, 1, 32, 64) * 0.1
    for ours, theirs in zip(a.predict_pairs(x[:1], x[1:]), b.predict_pairs(x[:1], x[1:])):
        torch.testing.assert_close(ours, theirs, rtol=2e-2, atol=1e-4)


@pytest.mark.parametrize("slices", [4, 8, 16, 32])
def test_validation_windows_miss_every_training_slice(tools_module, slices):
    """bench_shipped's validation windows of 00-07 share no frame with the slices train_demo_weights keeps, and turn."""
    import numpy as np

    from _paths import SHARED
    from advo.vo.pose_io import read_kitti_poses

    train = tools_module("train_demo_weights")
    bench = tools_module("bench_shipped")
    frames = train.VALIDATION_FRAMES
    assert bench.VALIDATION_WINDOWS is train.VALIDATION_WINDOWS  # one definition, imported
    hard = bench.hard_windows()  # --split hard: the same windows (narrow streets), under names of their own
    assert sorted(hard.values()) == sorted(train.VALIDATION_WINDOWS.values())
    assert not set(hard) & (set(train.VALIDATION_WINDOWS) | {"08", "09", "10"})
    left_out = 0
    for seq, (traj, start) in train.VALIDATION_WINDOWS.items():
        assert traj in train.TRAIN_SEQS and seq not in ("08", "09", "10")
        poses = read_kitti_poses(SHARED / "kitti" / "poses" / f"{traj}.txt")
        assert start + frames <= len(poses)
        for first in train.slice_starts(len(poses), 150, slices):
            overlaps = not (first + 150 <= start or start + frames <= first)
            if overlaps:
                assert train.held_out(traj, first, 150), (seq, traj, first)
                left_out += 1
        yaw = np.unwrap(np.arctan2(poses[start:start + frames, 0, 2], poses[start:start + frames, 2, 2]))
        assert np.degrees(np.abs(np.diff(yaw)).sum()) > 90  # windows with turns: rotation is what they test
    # 4 and 8 slices lose nothing; 16 lose the two on each side of every window, 32 (the shipped VO's) four
    assert left_out == {4: 0, 8: 0, 16: 8, 32: 16}[slices]
    assert not train.held_out("01", 0, 10_000) and train.held_out("00", 1321, 150) and not train.held_out("00", 1322, 150)


def test_every_script_spreads_its_slices_by_one_rule(tools_module):
    """The recipe scripts and the benchmark's mini profile all start their slices where `slice_starts` says."""
    from dataclasses import replace

    slices_mod = tools_module("world_slices")
    assert slices_mod.slice_starts(1000, 100, 3) == [150, 450, 750]  # (1000 - 100) * (s + 0.5) / 3
    train = tools_module("train_demo_weights")
    assert train.slice_starts is slices_mod.slice_starts
    profiles = tools_module("vobench.profiles")
    prof = replace(profiles.PROFILES["mini"], train_frames=150, train_slices=4)
    plan = profiles.train_plan(prof, {seq: 1101 + 10 * k for k, seq in enumerate(profiles.TRAIN_SEQS)})
    for k, seq in enumerate(profiles.TRAIN_SEQS):
        starts = [start for _, traj, start, _, _ in plan if traj == seq]
        assert starts == slices_mod.slice_starts(1101 + 10 * k, 150, 4)


def test_vo_recipe_seed_summary_pairs_arms_by_seed(tools_module):
    bench = tools_module("bench_vo_recipe")
    val = lambda f, y, t, r: {"forward_skill": f, "yaw_skill": y, "trans_err_m": t, "rot_err_deg": r}  # noqa: E731
    rows = [{"arm": "a", "seed": 0, "validation": val(0.5, 0.6, 0.30, 0.3)},
            {"arm": "a", "seed": 1, "validation": val(0.7, 0.8, 0.20, 0.3)},
            {"arm": "b", "seed": 0, "validation": val(0.6, 0.6, 0.28, 0.3)},
            {"arm": "b", "seed": 1, "validation": val(0.6, 0.9, 0.24, 0.3)}]
    a, b = bench.seed_summary(rows, ["a", "b"])
    assert a["seeds"] == [0, 1] and a["forward_skill"] == pytest.approx([0.6, 0.1 * 2 ** 0.5])
    assert "forward_skill_diff" not in a  # the first arm is the reference
    # b - a per seed: forward +0.1, -0.1; yaw 0, +0.1; trans -0.02, +0.04
    assert b["forward_skill_diff"] == pytest.approx([0.0, 0.1 * 2 ** 0.5, 1])
    assert b["yaw_skill_diff"] == pytest.approx([0.05, 0.05 * 2 ** 0.5, 1])
    assert b["trans_err_m_diff"] == pytest.approx([0.01, 0.03 * 2 ** 0.5, 1])
    assert bench.seed_summary(rows[:1], ["a"])[0]["forward_skill"] == [0.5, 0.0]


def test_train_demo_weights_bad_input_is_one_line_and_exit_2(tmp_path):
    import subprocess

    work = tmp_path / "work"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "train_demo_weights.py"), "--work", str(work), "--size", "nonsense"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "train_demo_weights.py: --size 'nonsense': expected WIDTHxHEIGHT, e.g. 640x192"
    assert not work.exists()  # nothing written before the input was checked


def test_bench_shipped_world_seed_renders_the_kitti_drives_only_at_that_seed(tools_module, tmp_path, monkeypatch):
    """--world-seed N: the validation/hard windows and 08-10 are rendered at seed N, the procedural drives keep their
    own seeds, and a seed among the training slices' (100+) is refused."""
    bench = tools_module("bench_shipped")
    calls = []
    monkeypatch.setattr(bench, "synth", lambda root, seq, frames, size, seed, trajectory=None, start=0, streets="drawn":
                        calls.append((seq, seed, trajectory)))
    names = bench.render(tmp_path, 10, "64x32", 2, "hard", world_seed=7)
    windows = {seq: seed for seq, seed, traj in calls if traj is not None}
    assert sorted(windows) == sorted(names["kitti"]) and set(windows.values()) == {7}
    assert [seed for _, seed, traj in calls if traj is None] == [bench.HARD_PROCEDURAL_SEED, bench.HARD_PROCEDURAL_SEED + 1]
    calls.clear()
    bench.render(tmp_path, 10, "64x32", 0, "test", world_seed=3)
    assert calls == [("08", 3, "08"), ("09", 3, "09"), ("10", 3, "10")]
    calls.clear()
    bench.render(tmp_path, 10, "64x32", 0, "val")
    assert {seed for _, seed, _ in calls} == {0}  # the default: the seed every choice was made on
    with pytest.raises(ValueError, match="world_seed"):
        bench.render(tmp_path, 10, "64x32", 0, "val", world_seed=100)
    with pytest.raises(SystemExit):
        bench.main(["--world-seed", "100", "--work", str(tmp_path)])


def test_bench_shipped_hard_frames_on_a_rendered_drive(tools_module, tmp_path_factory, tmp_path):
    """bench_shipped's per-frame table: the facing depth is the rendered depth's, and a trajectory whose
    turns are read at half their size scores a yaw gain of 0.5 (every condition partitions the frames)."""
    import json

    import cv2
    import numpy as np

    from _synth_short import FRAMES, SEQ, synth_short
    from advo.vo import geometry as G
    from advo.vo.pose_io import read_kitti_poses, write_kitti_poses
    from advo.vo.skill import frame_motions

    bench = tools_module("bench_shipped")
    world = synth_short(tmp_path_factory)
    near = bench.facing_depth(world, SEQ, FRAMES)
    raw = cv2.imread(str(world / "sequences" / SEQ / "depth_2" / "000003.png"), cv2.IMREAD_UNCHANGED) / 256.0
    centre = raw[24:72, 80:240]
    assert near.shape == (FRAMES,) and near[3] == pytest.approx(np.median(centre[centre > 0]))
    gt = read_kitti_poses(world / "poses" / f"{SEQ}.txt")
    euler, trans = frame_motions(gt)
    euler[:, 1] *= 0.5  # the "net": turns at half their size, everything else exact
    write_kitti_poses(tmp_path / f"{SEQ}.txt", G.integrate_euler(euler, trans))  # relative motions: the start is free
    rows = bench.hard_frames(world, [SEQ], tmp_path)
    assert rows["all"]["frames"] == FRAMES - 1
    assert rows["all"]["yaw_gain"] == pytest.approx(0.5, abs=1e-3)
    assert rows["all"]["forward_rmse_m"] == pytest.approx(0.0, abs=1e-3)
    assert rows["turning"]["frames"] == rows["turning, facing < 10 m"]["frames"] + rows["turning, facing >= 10 m"]["frames"]
    json.dumps(rows, allow_nan=False)  # a condition no frame meets is null, not NaN: report.json stays strict JSON
    counts = bench.condition_counts(world)  # the training-world census: the same conditions, no prediction
    assert counts == {"frames": FRAMES - 1, "turning": rows["turning"]["frames"],
                      "turning, facing < 10 m": rows["turning, facing < 10 m"]["frames"]}
    with pytest.raises(SystemExit, match="no sequences"):
        bench.condition_counts(tmp_path)


def test_bench_shipped_evaluates_a_depth_net_once_per_checkpoint_and_world(tools_module, tmp_path, monkeypatch):
    """A second bench run with the same depth checkpoint bytes, drives and post-processing reuses the saved
    depth report; other bytes, another rendering of a drive or the raw output are evaluated anew."""
    import advo.pipeline.stages.depth_eval as depth_eval

    bench = tools_module("bench_shipped")
    calls = []

    def fake_evaluate(conf):  # writes OUT/metrics.json as `evaluate` does
        import json
        from pathlib import Path

        calls.append((conf.ckpt, conf.sequences, conf.post_process))
        report = {"caps": {"80": {"abs_rel": 0.1 * len(calls)}}}
        Path(conf.out).mkdir(parents=True, exist_ok=True)
        (Path(conf.out) / "metrics.json").write_text(json.dumps(report))
        return report

    monkeypatch.setattr(depth_eval, "evaluate", fake_evaluate)
    world, ckpt = tmp_path / "world", tmp_path / "depth.pt"
    (world / "sequences").mkdir(parents=True)
    bench.render_stamp(world, "40").write_text("--seq 40 --frames 300")
    ckpt.write_bytes(b"weights A")
    first = bench.depth_error(world, ["40"], str(ckpt), tmp_path / "work", True)
    assert bench.depth_error(world, ["40"], str(ckpt), tmp_path / "work", True) == first and len(calls) == 1
    bench.depth_error(world, ["40"], str(ckpt), tmp_path / "work", False)
    assert len(calls) == 2
    ckpt.write_bytes(b"weights B")
    bench.depth_error(world, ["40"], str(ckpt), tmp_path / "work", True)
    assert len(calls) == 3
    bench.render_stamp(world, "40").write_text("--seq 40 --frames 200")
    second = bench.depth_error(world, ["40"], str(ckpt), tmp_path / "work", True)
    assert len(calls) == 4 and second["caps"]["80"]["abs_rel"] == pytest.approx(0.4)


def test_bench_shipped_reuses_a_run_only_for_the_config_and_checkpoints_it_would_run_now(tools_module, tmp_path):
    """A finished `advo run` is reused while its saved (resolved) run_config.yaml is what bench_shipped asks for:
    a value it asks the run to resolve (None, "auto") matches what the run saved; any other difference, a key
    only one side has, or other checkpoint bytes rerun it."""
    import dataclasses
    import json

    import yaml

    from advo.depth.engine.config import save_config, to_dict
    from advo.pipeline.stages.run import RunConfig

    bench = tools_module("bench_shipped")
    out, timing = tmp_path / "runs" / "40", tmp_path / "runs" / "40_wall.json"
    out.mkdir(parents=True)
    wanted = RunConfig(input="world", seq="40", out=str(out))
    assert wanted.depth_ckpt is None and wanted.precision == "auto"  # what the run resolves and saves resolved
    save_config(dataclasses.replace(wanted, depth_ckpt="/shipped/depth.pt", precision="fp32"), out / "run_config.yaml")
    (out / "summary.json").write_text("{}")
    shas = {"depth": "a", "vo": "b"}
    timing.write_text(json.dumps({"wall_s": 1.0, "checkpoints": shas}))
    assert bench.finished_run(out, timing, wanted, shas)
    assert not bench.finished_run(out, timing, dataclasses.replace(wanted, post_process=not wanted.post_process), shas)
    assert not bench.finished_run(out, timing, dataclasses.replace(wanted, precision="bf16"), shas)
    assert not bench.finished_run(out, timing, wanted, {"depth": "a", "vo": "c"})  # another vo.pt, same path
    saved = to_dict(dataclasses.replace(wanted, precision="fp32")) | {"removed_option": 1}
    (out / "run_config.yaml").write_text(yaml.safe_dump(saved))
    assert not bench.finished_run(out, timing, wanted, shas)
    (out / "summary.json").unlink()
    assert not bench.finished_run(out, timing, wanted, shas)


def test_bench_shipped_headline_sets_the_hybrid_beside_both_classical_baselines(tools_module):
    bench = tools_module("bench_shipped")
    row = lambda t, r: {"08": {"t_err_pct": t, "r_err_deg_per_m": r}}  # noqa: E731
    scores = {"advo run": row(9.934, 0.01), bench.CLASSICAL_DISPARITY: row(10.5, 0.02), bench.CLASSICAL_GT: row(11.71, 0.03)}
    lines = bench.headline(scores, ["08"], {"08": 7.5}).splitlines()
    assert "advo run t_err %" in lines[0] and "classical (disparity scale) t_err %" in lines[0] and "classical (GT scale)" in lines[0]
    assert lines[2] == "| 08 | 9.93 | 0.0100 | 10.50 | 0.0200 | 11.71 | 0.0300 | 7.5 |"
    assert lines[1].count("---") == 8
