"""tools/bench_fallback.py: a finished `advo run` replayed from its dumped parts gives the run's own trajectory, a
changed trajectory makes the dump stale, and the settings a dump cannot replay are refused."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _ckpts import depth_checkpoint, vo_checkpoint
from _tools import tools_module  # noqa: F401  (the fixture)
from advo.pipeline.cli import main as cli
from advo.vo.network import VONetConfig
from advo.vo.pose_io import read_kitti_poses

SIZE = (64, 32)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """One `advo run` with the classical fallback on a short synthetic drive, laid out as bench_transfer leaves it."""
    root = tmp_path_factory.mktemp("fallback")
    depth = depth_checkpoint(root / "depth.pt", SIZE)
    vo = vo_checkpoint(root / "vo.pt", VONetConfig(input="disparity", attention=True, input_size=SIZE))
    world = root / "world"
    assert cli(["synth", "--out", str(world), "--seq", "00", "--procedural", "--frames", "10", "--size", "192x64",
                "--seed", "3"]) == 0
    out = root / "label" / "streets-s1" / "runs" / "00"
    assert cli(["run", "--input", str(world), "--seq", "00", "--out", str(out), "--depth-ckpt", str(depth),
                "--vo-ckpt", str(vo), "--no-cloud", "--no-plot", "--precision", "fp32"]) == 0
    return out


def test_the_dump_replays_the_runs_trajectory_and_goes_stale_with_it(tools_module, finished_run):
    bench = tools_module("bench_fallback")
    assert bench.run_dirs([finished_run.parents[2]]) == [finished_run]
    assert bench.dump([finished_run.parents[2]]) == 0  # dump_one checked the replay against the trajectory
    parts = bench.load_parts(finished_run)
    assert parts is not None and len(parts["advo"]) == 9 and parts["poses_gt"].shape == (10, 4, 4)
    conf = bench.run_config(finished_run).fallback
    ran = read_kitti_poses(finished_run / "trajectory.txt")
    np.testing.assert_allclose(bench.combine(parts, conf), np.linalg.inv(ran[0]) @ ran, atol=1e-6)
    # the whole step from the tracker where it read the pair: a candidate that differs from the run
    moved = bench.combine(parts, bench.dataclasses.replace(conf, blend=1.0, max_direction_deg=1e-6))
    assert (parts["status"] == "ok").any() and np.abs(moved[:, :3, 3] - ran[:, :3, 3]).max() > 1e-6

    poses = ran.copy()
    poses[1:, 0, 3] += 0.5  # another trajectory in the run's place: the dump no longer matches it
    keep = (finished_run / "trajectory.txt").read_text()
    try:
        np.savetxt(finished_run / "trajectory.txt", poses[:, :3, :].reshape(len(poses), 12))
        assert bench.load_parts(finished_run) is None
        with pytest.raises(ValueError, match="do not give the run's trajectory"):
            bench.dump_one(finished_run)
    finally:
        (finished_run / "trajectory.txt").write_text(keep)
    assert bench.load_parts(finished_run) is not None


def test_groups_seeds_and_settings(tools_module, tmp_path):
    bench = tools_module("bench_fallback")
    assert bench.group_of(Path("w/label/open-road-s2/runs/41")) == ("open-road", 2)
    assert bench.group_of(Path("w/val-label/runs/40")) == ("val-label", 0)
    assert bench.parse_settings(["blend=0.75", "max_direction_deg=180"]) == {"blend": 0.75, "max_direction_deg": 180}
    for bad in (["blend"], ["nonsense=1"], ["scale_source=depth"], ["ground=1"]):  # the road's reads are the run's
        with pytest.raises(SystemExit, match="KEY=VALUE"):
            bench.parse_settings(bad)
    assert bench.dump([tmp_path]) == 2  # no finished runs there
