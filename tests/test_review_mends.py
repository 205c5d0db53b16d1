"""Mends of the session's review, each by the behaviour it fixes: the int8 net's calibration frames, a KITTI folder
with stray pictures, --camera-height with another scale, a malformed road search range, a retired key that never
mattered."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from advo.depth.errors import InputError


def test_calibration_frames_are_spread_evenly_over_every_stream_first_and_last_included():
    from advo.pipeline.cache.calibration import calibration_frames

    assert calibration_frames([10, 3], total=4) == [[0, 9], [0, 2]]
    assert calibration_frames([5], total=32) == [[0, 1, 2, 3, 4]]  # a short stream gives what it has
    assert calibration_frames([100, 100, 100], total=6) == [[0, 99]] * 3


class _Frames:
    """A sequence whose frame i (any camera) is the constant image i / 100 at 8x4."""

    def __init__(self, n: int, path: str):
        self.n, self.path = n, path

    def __len__(self) -> int:
        return self.n

    def image(self, i: int, cam: int) -> np.ndarray:
        return np.full((4, 8, 3), i + 10 * cam, np.uint8)

    def image_path(self, i: int, cam: int) -> str:
        return f"{self.path}/{cam}/{i}.png"


class _Recorder:
    post_process, int8 = True, None

    def calibrate(self, images: torch.Tensor) -> None:
        self.images = images


def test_int8_calibration_reads_the_same_frames_of_every_stream_and_their_mirrors():
    from advo.pipeline.cache.calibration import calibrate_int8

    a, b = _Recorder(), _Recorder()
    seqs = [_Frames(10, "s0"), _Frames(4, "s1")]
    calibrate_int8(a, seqs, (2, 3), (8, 4))
    calibrate_int8(b, seqs, (2, 3), (8, 4))  # another rank, or a resumed run
    assert torch.equal(a.images, b.images)
    n = a.images.shape[0] // 2
    assert n == 2 + 2 + 2 + 2  # 4 streams, ceil(8 / 4) = 2 frames each asked: the first and the last
    assert torch.equal(a.images[n:], a.images[:n].flip(-1))  # post-processing reads the mirrored frames too
    levels = sorted({round(float(x.max()) * 255) for x in a.images[:n]})
    assert levels[0] == 20 and levels[-1] == 39  # camera 2's frame 0 and camera 3's frame 9 are in


def test_calibration_frames_without_int8_are_refused():
    from advo.depth.inference import DisparityPredictor
    from advo.depth.networks.model import DepthNet  # noqa: F401  (the module the predictor builds from)
    from advo.pipeline.weights import shipped

    with pytest.raises(InputError, match="calibration frames are for precision int8, not fp32"):
        DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", precision="fp32", calibration=torch.zeros(1, 3, 96, 320))


def test_a_kitti_sequence_folder_with_stray_pictures_opens_as_the_sequence(tmp_path):
    import cv2

    from advo.pipeline.data.inputs import open_input

    seq = tmp_path / "00"
    (seq / "image_2").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), np.full((32, 64, 3), 40 * i, np.uint8))
    (seq / "calib.txt").write_text("".join(f"P{k}: 50 0 32 0 0 50 16 0 0 0 1 0\n" for k in range(4)))
    cv2.imwrite(str(seq / "preview.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(seq / "shot_1.jpg"), np.zeros((8, 8, 3), np.uint8))
    opened = open_input(str(seq))
    assert len(opened) == 3 and opened.image(2, 2).shape[:2] == (32, 64)


def test_camera_height_with_another_scale_is_a_usage_error(tmp_path, capsys):
    from advo.pipeline import cli

    out = tmp_path / "out"
    assert cli.main(["-q", "baseline", "--data", str(tmp_path), "--seq", "00", "--out", str(out), "--scale", "gt",
                     "--camera-height", "1.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "advo: error: --camera-height applies to --scale ground, not --scale gt" and not out.exists()


@pytest.mark.parametrize("bad", [(1.0, 2.0, 3.0), (5.0,)])
def test_a_road_search_range_of_other_than_two_distances_is_one_line(bad):
    from advo.pipeline.classical.ground import GroundConfig

    with pytest.raises(InputError, match="search_range must be two distances"):
        GroundConfig(search_range=bad)


def test_skip_pair_weight_was_unused_without_skip_ordering_so_any_value_loads():
    from advo.vo.retired import RETIRED_TRAIN, without_retired

    kept = without_retired({"skip_ordering": False, "skip_pair_weight": 0.5, "lr": 1}, RETIRED_TRAIN, "old.pt")
    assert kept == {"skip_ordering": False, "lr": 1}
    with pytest.raises(InputError, match="skip_pair_weight"):
        without_retired({"skip_ordering": True, "skip_pair_weight": 0.5}, RETIRED_TRAIN, "old.pt")


def test_a_summary_listing_another_folders_files_claims_none_of_this_one(tmp_path):
    import json

    from advo.pipeline.data.outputs import previous_outputs

    out, other = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"outputs": [str(other / "metrics.json"), str(out / "trajectory.txt")]}))
    assert previous_outputs(out) == {"trajectory.txt", "run_config.yaml", "summary.json"}  # not metrics.json


def test_a_frame_count_estimate_off_by_one_is_no_truncation_but_a_missing_half_is():
    from advo.pipeline.data.video import short_video_warning

    assert short_video_warning("v.mp4", 299, 300, None) is None  # containers often state duration x rate
    assert "decoded 150 of the 300 frames" in short_video_warning("v.mp4", 150, 300, None)
    assert short_video_warning("v.mp4", 40, 300, 40) is None  # --max-frames asked for 40
