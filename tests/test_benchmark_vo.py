"""tools/benchmark_vo.py and its package tools/vobench without running a benchmark: the paper-layout table,
the ordering check, the paper's numbers against ../shared/ADVO.md, the mini budget against the devkit's
lengths, projections."""
from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from _paths import SHARED
from _tools import tools_on_path

VOBENCH_MODULES = ("evaluation", "paper", "profiles", "projection", "rows", "runs", "seeds", "sequences", "tables")


@pytest.fixture(scope="module")
def loaded():
    """tools/benchmark_vo.py and its package tools/vobench, loaded once for this file (`_tools.tools_on_path`)."""
    with tools_on_path() as load:
        for module in VOBENCH_MODULES:
            load(f"vobench.{module}")
        yield load("vobench"), load("benchmark_vo")


@pytest.fixture(scope="module")
def vobench(loaded):
    """The `vobench` package with its modules imported."""
    return loaded[0]


@pytest.fixture(scope="module")
def script(loaded):
    """tools/benchmark_vo.py as a module (its flags)."""
    return loaded[1]


def test_paper_numbers_are_advo_md_table(vobench):
    rows = {}
    for line in (SHARED / "ADVO.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and "/" in cells[1]:
            values = [tuple(float(v.strip("* ")) for v in c.split("/")) for c in cells[1:]]
            rows[cells[0]] = tuple(values)
    assert set(rows) == set(vobench.paper.PAPER)
    for name, values in vobench.paper.PAPER.items():
        assert values == rows[name], name


def test_table_in_paper_layout(vobench):
    methods = vobench.paper.paper_methods()
    methods["row with a short sequence"] = {"sequences": {"08": {"t_err_pct": 5.0, "r_err_deg_per_m": 0.01},
                                                          "09": {"t_err_pct": None, "r_err_deg_per_m": None}},
                                            "avg": {"t_err_pct": float("nan"), "r_err_deg_per_m": 0.01}, "std": {}}
    lines = vobench.tables.format_table(methods).splitlines()
    assert lines[0] == "| method | 08 | 09 | 10 | avg | std |"
    assert lines[1] == "|---|---|---|---|---|---|"
    ad = next(line for line in lines if line.startswith("| **AD-VO**"))
    assert ad == "| **AD-VO** (disparity, SO, attention) | 9.21 / 0.0341 | 7.43 / 0.0320 | 7.26 / 0.0317 | 8.59 / 0.0334 | 0.868 / 0.0010 |"
    assert lines[-1] == "| row with a short sequence | 5.00 / 0.0100 | - | - | - | - |"
    exact = vobench.tables.format_table(vobench.paper.paper_methods(), exact=True).splitlines()
    assert "| 26.213 / 0.0247 |" in exact[2] and exact[2].endswith("| 15.305 / 0.015 |")


def test_ordering_check(vobench):
    paper = {k: vobench.paper.paper_methods()[v] for k, v in vobench.paper.PAPER_KEYS.items()}
    ok = vobench.evaluation.check_ordering(paper)
    assert ok["holds"] is True and "HOLDS" in ok["text"]
    assert ok["values"] == {"ad-vo": 8.59, "d-vo-so": 12.44, "d-vo-noso": 16.02}
    assert ok["per_sequence"] == {"08": True, "09": True, "10": True}
    # swap the two D-VO rows: the second inequality breaks, AD-VO is still best
    swapped = {"ad-vo": paper["ad-vo"], "d-vo-so": paper["d-vo-noso"], "d-vo-noso": paper["d-vo-so"]}
    bad = vobench.evaluation.check_ordering(swapped)
    assert bad["holds"] is False
    assert "does NOT hold" in bad["text"] and "D-VO (SO) >= D-VO (no SO)" in bad["text"]
    assert "AD-VO >=" not in bad["text"]
    # a tie is not "<"; a missing row cannot be checked
    tie = {k: {"avg": {"t_err_pct": 10.0}} for k in vobench.evaluation.ORDERING}
    assert vobench.evaluation.check_ordering(tie)["holds"] is False
    missing = vobench.evaluation.check_ordering({"ad-vo": paper["ad-vo"], "d-vo-so": {"avg": {"t_err_pct": None}}})
    assert missing["holds"] is None and "d-vo-so, d-vo-noso" in missing["text"]


def _path_length(seq: str, frames: int) -> float:
    from advo.vo.pose_io import read_kitti_poses

    p = read_kitti_poses(SHARED / "kitti" / "poses" / f"{seq}.txt")[:frames, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_mini_budget(vobench):
    lengths = vobench.sequences.kitti_lengths()
    assert lengths == {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
                       "08": 4071, "09": 1591, "10": 1201}
    mini = vobench.profiles.PROFILES["mini"]
    for seq, frames in vobench.profiles.test_plan(mini, lengths):  # every devkit length 100..800 m has sub-sequences
        assert _path_length(seq, frames) > 800.0, seq
    for seq, frames in vobench.profiles.test_plan(vobench.profiles.PROFILES["smoke"], lengths):
        assert _path_length(seq, frames) > 100.0, seq
    plan = vobench.profiles.train_plan(mini, lengths)
    assert len(plan) == 48 and len({name for name, *_ in plan}) == 48
    assert not {name for name, *_ in plan} & set(vobench.sequences.TEST_SEQS)
    for _, traj, start, frames, _ in plan:
        assert traj in vobench.sequences.TRAIN_SEQS and 0 <= start and start + frames <= lengths[traj]
    work = vobench.profiles.workload(mini, lengths)
    assert work["train_frames"] == 7200 and work["test_frames"] == 930 + 800 + 980
    assert work["triples_per_epoch"] == 48 * 148 and work["depth_steps"] == 5 * 200
    full = vobench.profiles.workload(vobench.profiles.PROFILES["full"], lengths)  # whole trajectories
    assert full["train_frames"] == sum(lengths[s] for s in vobench.sequences.TRAIN_SEQS)
    assert full["test_frames"] == 4071 + 1591 + 1201


def test_projection(vobench):
    steps = {"synth:a": {"seconds": 4.0, "frames": 40}, "synth:b": {"seconds": 6.0, "frames": 60},
             "depth": {"seconds": 12.0, "loop_seconds": 10.0, "images": 20},
             "cache": {"seconds": 5.0, "frames": 100}, "eval": {"seconds": 1.0, "frames": 50},
             "speed": {"seconds": 30.0}}
    for row in vobench.rows.ROWS:
        if row.kind == "baseline":
            steps[f"baseline:{row.key}:08"] = {"seconds": 2.0, "frames": 50}
        elif row.kind == "vo":
            steps[f"vo-train:{row.key}"] = {"seconds": 7.0, "loop_seconds": 5.0, "triples": 10}
            steps[f"vo-run:{row.key}:08"] = {"seconds": 1.0, "frames": 50}
    target = {"synth_frames": 1000, "depth_images": 200, "test_frames": 500, "triples_per_epoch": 100, "vo_epochs": 3}
    p = vobench.projection.project(steps, target, measured_speed_seconds=1.0, target_speed_seconds=2.0)
    s = p["stages_s"]
    assert s["synth"] == 100.0  # 0.1 s/frame x 1000
    assert s["depth_train"] == 2.0 + 0.5 * 200  # start-up + 0.5 s/image
    assert s["cache"] == 50.0 and s["eval"] == 10.0 and s["speed"] == 60.0
    assert s["baseline classical-gt"] == 20.0
    assert s["vo train ad-vo"] == 2.0 + 0.5 * 300 and s["vo run ad-vo"] == 10.0
    assert math.isclose(p["total_s"], sum(s.values()))
    assert p["cpu_bound_s"] == p["total_s"]  # no CPU times recorded: taken as one busy core
    for v in steps.values():  # half a core busy per wall second, on 2 cores: a quarter of the wall time
        v["cpu_seconds"] = v["seconds"] / 2
    cpu_bound = vobench.projection.project(steps, target, 1.0, 2.0, cores=2)["cpu_bound_s"]
    assert math.isclose(cpu_bound, p["total_s"] / 4, rel_tol=1e-3)
    del steps["cache"]
    assert vobench.projection.project(steps, target, 1.0, 1.0) is None


def test_profiles_resolve_overrides(vobench, script):
    args = script.parse_args(["--profile", "mini", "--size", "160x48", "--test-frames", "10", "0", "20", "--depth-steps", "0"])
    prof = vobench.profiles.resolve_profile(args)
    assert prof.size == (160, 48) and prof.test_frames == (10, None, 20) and prof.depth_steps is None
    assert prof.vo_epochs == vobench.profiles.PROFILES["mini"].vo_epochs
    assert re.fullmatch(r"[a-z]+", prof.name)


def test_vo_set_reaches_every_learned_row_and_survives_the_saved_settings(vobench, script):
    args = script.parse_args(["--profile", "smoke", "--vo-set", "normalise_targets=true", "--vo-set", "optim.schedule=cosine"])
    prof = vobench.profiles.resolve_profile(args)
    assert prof.vo_overrides == (("normalise_targets", True), ("optim.schedule", "cosine"))
    for row in vobench.rows.learned_rows(kitti=False):
        conf = vobench.rows.vo_train_conf(row, prof, ["00"], ["08"], "cpu")
        assert conf.normalise_targets is True and conf.optim.schedule == "cosine", row.key
    plain = vobench.rows.vo_train_conf(row, vobench.profiles.PROFILES["smoke"], ["00"], ["08"], "cpu")
    assert plain.normalise_targets is False and plain.optim.schedule == "step"
    # benchmark.json keeps the settings as JSON; a resume compares them and rebuilds the profile.
    saved = json.loads(json.dumps(vobench.profiles.profile_settings(prof, None)))
    assert saved == vobench.profiles.profile_settings(prof, None)
    assert vobench.profiles.profile_from_settings(saved) == prof


def test_time_reversal_reaches_the_per_frame_rows_and_the_flow_row_trains_forwards(vobench, script):
    args = script.parse_args(["--profile", "smoke", "--vo-set", "time_reversal=true"])
    prof = vobench.profiles.resolve_profile(args)
    reversed_rows = {row.key: vobench.rows.vo_train_conf(row, prof, ["00"], ["08"], "cpu").time_reversal
                     for row in vobench.rows.learned_rows(kitti=False)}
    assert reversed_rows.pop("flow-vo") is False
    assert reversed_rows and all(reversed_rows.values()), reversed_rows
    note = vobench.rows.reversal_note(prof, kitti=False)
    assert "Flow-VO" in note and "forwards only" in note
    assert vobench.rows.reversal_note(vobench.profiles.PROFILES["smoke"], kitti=False) is None


def test_constant_row_integrates_the_training_mean_motion(vobench, tmp_path):
    from advo.vo.pose_io import read_kitti_poses, write_kitti_poses
    from advo.vo.skill import frame_motions

    gt_dir = tmp_path / "poses"
    gt_dir.mkdir()
    real = read_kitti_poses(SHARED / "kitti" / "poses" / "07.txt")
    write_kitti_poses(gt_dir / "a.txt", real[:100])
    write_kitti_poses(gt_dir / "b.txt", real[500:550])
    write_kitti_poses(gt_dir / "08.txt", real[:30])
    vobench.runs.run_constant(tmp_path, gt_dir, ["a", "b"], [("08", 30)])
    poses = read_kitti_poses(tmp_path / "runs" / "constant" / "08.txt")
    assert poses.shape == (30, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    euler, trans = frame_motions(poses)
    want = np.concatenate([frame_motions(real[:100])[1], frame_motions(real[500:550])[1]]).mean(0)
    np.testing.assert_allclose(trans, np.tile(want, (29, 1)), atol=1e-6)  # KITTI's 6-digit print format
    assert np.ptp(euler, axis=0).max() < 1e-6


def test_scale_to_gt_path_fixes_a_global_scale_error_only(vobench):
    from advo.vo.geometry import integrate_euler

    rng = np.random.default_rng(0)
    euler = rng.normal(0.0, 0.01, (40, 3))
    trans = np.column_stack([rng.normal(0, 0.05, 40), rng.normal(0, 0.02, 40), rng.uniform(0.8, 1.2, 40)])
    gt = integrate_euler(euler, trans)
    too_long = integrate_euler(euler, 1.5 * trans)  # the right motion, every step 1.5x too long
    scaled, factor = vobench.evaluation.scale_to_gt_path(too_long, np.concatenate([gt, gt[-1:]]))  # gt may be longer
    assert math.isclose(factor, 1 / 1.5, rel_tol=1e-9)
    np.testing.assert_allclose(scaled, gt, atol=1e-9)
    np.testing.assert_array_equal(too_long[:, :3, 3] * 1.0, integrate_euler(euler, 1.5 * trans)[:, :3, 3])  # input kept
    noisy = integrate_euler(euler + rng.normal(0, 0.01, euler.shape), 1.5 * trans)  # a wrong direction stays wrong
    scaled, _ = vobench.evaluation.scale_to_gt_path(noisy, gt)
    assert np.abs(scaled[:, :3, 3] - gt[:, :3, 3]).max() > 0.1
    np.testing.assert_array_equal(scaled[:, :3, :3], noisy[:, :3, :3])
    lines = vobench.tables.format_scaled({"methods": {"ad-vo": {"sequences": {"08": {"t_err_pct": 7.0}}, "avg": {"t_err_pct": 7.0}}},
                                          "factors": {"ad-vo": {"08": 0.6667}}}, ["08"])
    assert lines[-1] == "| **AD-VO** (disparity, SO, attention) | 7.00 | 7.00 | 0.667 |"


def _report(t_errs: dict[str, float], seed: int) -> dict:
    return {"profile": {"vo_overrides": [["seed", seed]]},
            "table": {k: {"avg": {"t_err_pct": v, "r_err_deg_per_m": v / 100}} for k, v in t_errs.items()}}


def test_seeds_combine_mean_std_and_ordering_beyond_the_spread(vobench):
    seeds = vobench.seeds
    runs = [_report({"ad-vo": 10.0, "d-vo-so": 20.0, "d-vo-noso": 21.0}, 0),
            _report({"ad-vo": 12.0, "d-vo-so": 24.0, "d-vo-noso": 29.0}, 1)]
    stats = seeds.row_statistics(runs)
    assert stats["ad-vo"][:2] == pytest.approx((11.0, 2 ** 0.5))  # sample std of 10, 12
    assert stats["d-vo-so"][:2] == pytest.approx((22.0, 8 ** 0.5))
    order = seeds.ordering_beyond_spread(stats)
    # 11 + 1.41 < 22 - 2.83: holds; d-vo-so 22 +- 2.83 against d-vo-noso 25 +- 5.66 overlap: not stated
    assert order == {"ad-vo < d-vo-so": True, "d-vo-so < d-vo-noso": None}
    reversed_runs = [_report({"ad-vo": 30.0, "d-vo-so": 20.0}, 0), _report({"ad-vo": 31.0, "d-vo-so": 21.0}, 1)]
    assert seeds.ordering_beyond_spread(seeds.row_statistics(reversed_runs)) == {
        "ad-vo < d-vo-so": False, "d-vo-so < d-vo-noso": None}  # d-vo-noso missing: nothing stated
    text = seeds.combined_markdown(runs, ["w0", "w1"])
    assert "11.00 +- 1.41" in text and "seed=0; seed=1" in text and "within the spread" in text


def test_seeds_combine_refuses_missing_reports(vobench, script, tmp_path, capsys):
    (tmp_path / "w0").mkdir()
    (tmp_path / "w0" / "report.json").write_text(json.dumps(_report({"ad-vo": 1.0}, 0)))
    assert script.main(["--combine", str(tmp_path / "w0"), str(tmp_path / "w1")]) == 2
    err = capsys.readouterr().err
    assert "w1/report.json" in err and err.count("\n") == 1
    assert script.main(["--combine", str(tmp_path / "w0")]) == 2  # one run is no spread


def test_seed_folders_link_the_shared_steps_and_change_only_the_seed(vobench, tmp_path):
    seeds = vobench.seeds
    prof = vobench.profiles.PROFILES["smoke"]
    assert seeds.base_seed(prof) == 0
    recipe = seeds.with_seed(replace(prof, vo_overrides=(("normalise_targets", True), ("seed", 4))), 5)
    assert dict(recipe.vo_overrides) == {"normalise_targets": True, "seed": 5}
    assert seeds.base_seed(recipe) == 5
    work = tmp_path / "w"
    for name in ("data", "depth", "cache", "runs/classical-gt", "runs/classical-disp", "runs/ad-vo"):
        (work / name).mkdir(parents=True)
    (work / "cache" / "marker").write_text("x")
    out = seeds.seed_work(work, 1)
    assert out == work / "seeds" / "seed-1"
    assert (out / "cache" / "marker").read_text() == "x"  # the link reaches the run's cache
    assert not (out / "cache").resolve().is_relative_to(out) and (out / "runs" / "classical-gt").is_symlink()
    assert not (out / "runs" / "ad-vo").exists()  # a learned row retrains
    assert not str((out / "depth").readlink()).startswith("/")  # relative: the run's folder can move
    assert seeds.seed_work(work, 1) == out  # made once; again is a no-op
    (out / "depth").unlink()
    (out / "depth").mkdir()
    with pytest.raises(Exception, match="expected a link"):
        seeds.seed_work(work, 1)


def test_seeds_flag_runs_each_extra_seed_in_its_folder_then_combines(vobench, script, tmp_path, monkeypatch, capsys):
    calls = []

    def fake_run(prof, work, kitti, device, resume, threads, command):
        work = tmp_path / "w" if work is None else Path(work)
        seed = vobench.seeds.base_seed(prof)
        calls.append((work, seed, resume))
        work.mkdir(parents=True, exist_ok=True)
        for name in ("data", "depth", "cache", "runs/classical-gt"):
            (work / name).mkdir(parents=True, exist_ok=True)
        (work / "report.json").write_text(json.dumps(_report({"ad-vo": 10.0 + seed, "d-vo-so": 20.0}, seed)))
        (work / "report.md").write_text(f"report of seed {seed}\n")
        return work / "report.md"

    monkeypatch.setattr(script, "run_benchmark", fake_run)
    work = tmp_path / "w"
    assert script.main(["--profile", "smoke", "--work", str(work), "--seeds", "3", "--vo-set", "seed=2"]) == 0
    assert calls == [(work, 2, False), (work / "seeds" / "seed-3", 3, True), (work / "seeds" / "seed-4", 4, True)]
    text = (work / "seeds.md").read_text()
    assert "13.00 +- 1.00" in text and "seed=2; seed=3; seed=4" in text  # ad-vo 12, 13, 14
    assert script.main(["--profile", "smoke", "--work", str(work), "--seeds", "0"]) == 2
    assert "--seeds must be >= 1" in capsys.readouterr().err
