"""Inputs read as the user meant them: frame order, the intrinsics check, --max-frames, the video frame cache.

Tiny images (48x32) and short videos (MJPG AVI written by OpenCV) keep every case fast.
"""
from __future__ import annotations

import json
import os
import random

import cv2
import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.data.calib import check_intrinsics
from advo.pipeline.data.frames import frame_key, list_frames, name_pattern
from advo.pipeline.data.inputs import open_input
from advo.pipeline.data.video import MANIFEST, decode_video

CAMERA = dict(intrinsics=(40.0, 40.0, 24.0, 16.0), baseline=0.5)


def _photo(seed: int, w: int = 48, h: int = 32) -> np.ndarray:
    """A smooth random picture (neighbouring pixels alike, as in photographs), BGR uint8."""
    noise = np.random.default_rng(seed).random((h, w, 3)).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def _touch_images(folder, names):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"")  # the listing reads names only
    return folder


# ------------------------------------------------------------------------------------------ frame order
def test_name_pattern_and_key_by_hand():
    assert name_pattern("frame_0012_left") == "frame_#_left" and frame_key("frame_0012_left") == (12,)
    assert frame_key("000123") == (123,) and frame_key("2011_09_26_0005") == (2011, 9, 26, 5)


def test_numbers_order_frames_and_hidden_files_are_skipped(tmp_path):
    folder = _touch_images(tmp_path / "f", [f"frame_{i}.png" for i in range(30)] + [".thumb.png", "notes.txt"])
    (folder / "sub.png").mkdir()  # a folder named like an image is no frame
    assert [p.name for p in list_frames(folder)] == [f"frame_{i}.png" for i in range(30)]
    plain = _touch_images(tmp_path / "plain", ["b.png", "a.png", "c.png"])
    assert [p.name for p in list_frames(plain)] == ["a.png", "b.png", "c.png"]
    assert list_frames(tmp_path / "nowhere") == []


@pytest.mark.parametrize("names, text", [
    (["frame_1.png", "frame_2.png", "img_3.png"], "frame names of 2 patterns: frame_#.png (2: frame_1.png, frame_2.png); img_#.png (1: img_3.png)"),
    (["7.png", "007.png", "8.png"], "007.png and 7.png carry the same frame number"),
    (["1.png", "2.jpg"], "mixed image types"),
    (["1.png", "a.png"], "frame names of 2 patterns"),
])
def test_ambiguous_names_are_refused_naming_files_that_exist(tmp_path, names, text):
    folder = _touch_images(tmp_path / "f", names)
    with pytest.raises(InputError) as info:
        list_frames(folder)
    msg = str(info.value)
    assert msg.startswith(f"{folder}: ") and text in msg and "\n" not in msg
    for token in msg.replace(",", " ").replace(";", " ").replace("(", " ").replace(")", " ").split():
        if token.endswith((".png", ".jpg")) and "#" not in token and not token.startswith("."):
            assert (folder / token).exists(), f"{token}: the message names a file that does not exist"


def test_frame_order_property_over_random_names(tmp_path):
    """Random prefixes, paddings, counts and creation orders: the listing is the numeric order."""
    rng = random.Random(1234)
    for trial in range(40):
        folder = tmp_path / f"t{trial}"
        prefix = rng.choice(["", "frame_", "img-", "cam2_", "x"])
        suffix = rng.choice(["", "_left", ".rect"])
        pad = rng.choice([0, 0, 3, 6])
        numbers = rng.sample(range(0, 5000), rng.randint(1, 25))
        names = [f"{prefix}{n:0{pad}d}{suffix}.png" for n in numbers]
        rng.shuffle(names)
        _touch_images(folder, names + rng.choice([[], [".hidden.png"], [".DS_Store"]]))
        listed = [p.name for p in list_frames(folder)]
        assert listed == [f"{prefix}{n:0{pad}d}{suffix}.png" for n in sorted(numbers)], (trial, names)


def test_kitti_sequences_use_the_same_listing(tmp_path):
    from advo.pipeline.data.kitti import open_sequence

    seq = tmp_path / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    for i in (0, 1, 2, 10, 11):
        cv2.imwrite(str(seq / "image_2" / f"{i}.png"), _photo(i))
    cv2.imwrite(str(seq / "image_2" / ".thumb.png"), _photo(99))
    (seq / "calib.txt").write_text("".join(f"P{c}: 40 0 24 0 0 40 16 0 0 0 1 0\n" for c in range(4)))
    s = open_sequence(seq)
    assert [s.image_path(i).name for i in range(len(s))] == ["0.png", "1.png", "2.png", "10.png", "11.png"]


# ----------------------------------------------------------------------------------------- intrinsics
@pytest.mark.parametrize("values, text", [
    ((185, 183.5, 1e9, 47.3), "principal point cx=1e+09 cy=47.3 lies outside the 48x32 image"),
    ((185, 183.5, -3, 10), "principal point cx=-3"),
    ((185, 183.5, 10, 32), "need 0 <= cx < 48, 0 <= cy < 32"),
    ((0, 183.5, 10, 10), "focal lengths fx=0 fy=183.5 must be positive"),
    ((185, float("nan"), 10, 10), "must be finite"),
    ((185, 183.5, 10), "exactly four numbers FX FY CX CY, got 3"),
    ((185, 183.5, 10, 10, 1), "got 5"),
    (("a", 1, 2, 3), "must be four numbers"),
])
def test_intrinsics_check(values, text):
    with pytest.raises(InputError, match="^src: ") as info:
        check_intrinsics(values, (48, 32), "src")
    assert text in str(info.value)


def test_intrinsics_inside_the_image_pass():
    assert check_intrinsics([40, 41, 0, 31.9], (48, 32), "src") == (40.0, 41.0, 0.0, 31.9)
    assert check_intrinsics((40, 41, 1e6, -5), None, "src")[2] == 1e6  # size unknown: no principal-point check


def test_camera_options_are_checked_once_for_every_input(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:06d}.png"), _photo(i))
    with pytest.raises(InputError, match="principal point cx=1e\\+09"):
        open_input(folder, intrinsics=(40, 40, 1e9, 16), baseline=0.5)
    calib = tmp_path / "calib.txt"
    calib.write_text("".join(f"P{c}: 40 0 -24 0 0 40 16 0 0 0 1 0\n" for c in range(4)))
    with pytest.raises(InputError, match=f"^{calib}: P0: principal point cx=-24"):
        open_input(folder, calib_file=calib)
    with pytest.raises(InputError, match="--intrinsics and --calib .* both given"):
        open_input(folder, intrinsics=CAMERA["intrinsics"], calib_file=calib, baseline=0.5)
    with pytest.raises(InputError, match="exactly four numbers"):
        open_input(folder, intrinsics=(40, 40, 24), baseline=0.5)
    kitti = tmp_path / "sequences" / "00"
    shutil_copy_images(folder, kitti / "image_2")
    (kitti / "calib.txt").write_text("".join(f"P{c}: 40 0 24 0 0 40 16 0 0 0 1 0\n" for c in range(4)))
    with pytest.raises(InputError, match="brings its own calibration .*--intrinsics applies to image folders"):
        open_input(kitti, **CAMERA)


def shutil_copy_images(src, dst):
    import shutil

    shutil.copytree(src, dst)


# -------------------------------------------------------------------------------------------- max frames
def test_max_frames_caps_every_kind_of_input(tmp_path):
    from advo.pipeline.data.kitti import open_sequence

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(6):
        cv2.imwrite(str(folder / f"{i:06d}.png"), _photo(i))
    assert len(open_input(folder, **CAMERA, max_frames=4)) == 4
    assert len(open_input(folder, **CAMERA, max_frames=40)) == 6
    kitti = tmp_path / "data" / "sequences" / "00"
    shutil_copy_images(folder, kitti / "image_2")
    (kitti / "calib.txt").write_text("".join(f"P{c}: 40 0 24 {-20 * (c == 3)} 0 40 16 0 0 0 1 0\n" for c in range(4)))
    (kitti / "times.txt").write_text("".join(f"{0.1 * i}\n" for i in range(6)))
    (tmp_path / "data" / "poses").mkdir()
    (tmp_path / "data" / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 6)
    full = open_sequence(tmp_path / "data", "00")
    cut = open_input(tmp_path / "data", seq="00", max_frames=3)
    assert len(cut) == 3 and cut.poses.shape == (3, 4, 4) and cut.timestamps.shape == (3,)
    assert [cut.image_path(i) for i in range(3)] == [full.image_path(i) for i in range(3)]
    video = _video(tmp_path / "v.avi", [_photo(i) for i in range(5)])
    assert len(open_input(video, **CAMERA, work_dir=tmp_path / "out", max_frames=2)) == 2


# ------------------------------------------------------------------------------------- the video cache
def _video(path, frames, fps=10.0):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path


def _mean_levels(files):
    return [float(cv2.imread(str(f)).mean()) for f in files]


def test_a_video_replaced_in_place_is_decoded_again(tmp_path):
    frames = [np.full((32, 48, 3), 20 * (i + 1), np.uint8) for i in range(5)]
    video = _video(tmp_path / "v.avi", frames)
    out = tmp_path / "frames"
    first = _mean_levels(decode_video(video, out))
    assert first == sorted(first) and len(first) == 5
    stat = video.stat()
    _video(video, frames[::-1])  # same path, same size (MJPG of the same frames), same mtime restored
    os.utime(video, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    again = _mean_levels(decode_video(video, out))
    assert again == first[::-1]


def test_the_frame_cache_reuses_and_never_removes_a_users_file(tmp_path):
    video = _video(tmp_path / "v.avi", [_photo(i) for i in range(6)])
    out = tmp_path / "frames"
    files = decode_video(video, out)
    assert [f.name for f in files] == [f"{i:06d}.png" for i in range(6)]
    (out / "notes.txt").write_text("mine\n")
    (out / "999999.png").write_bytes(b"my picture")
    stamp = files[0].stat().st_mtime_ns
    assert decode_video(video, out) == files and files[0].stat().st_mtime_ns == stamp  # reused, not rewritten
    short = decode_video(video, out, max_frames=3)  # a shorter decode removes only its own extra frames
    assert [f.name for f in short] == ["000000.png", "000001.png", "000002.png"]
    assert not (out / "000004.png").exists()
    assert (out / "notes.txt").read_text() == "mine\n" and (out / "999999.png").read_bytes() == b"my picture"
    assert json.loads((out / MANIFEST).read_text())["files"] == [f.name for f in short]
    (out / "000004.png").write_bytes(b"mine too")  # a user's file in the way of a frame: refused, kept
    with pytest.raises(InputError, match="000004.png: a file advo did not write is in the way"):
        decode_video(video, out)
    assert (out / "000004.png").read_bytes() == b"mine too" and len(list((out).glob("0000*.png"))) == 4


def test_a_video_without_a_camera_is_refused_before_decoding(tmp_path):
    video = _video(tmp_path / "v.avi", [_photo(i) for i in range(3)])
    with pytest.raises(InputError, match=f"^{video}: a video needs --intrinsics"):
        open_input(video, work_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------ weak-input warnings
def _folder_of(tmp_path, frames, name="w", ext=".png"):
    folder = tmp_path / name
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:06d}{ext}"), f)
    return folder


def _warnings_of(folder, caplog, **kw):
    import logging

    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.data.inputs"):
        open_input(folder, **kw)
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_good_frames_give_no_warning(tmp_path, caplog):
    assert _warnings_of(_folder_of(tmp_path, [_photo(i) for i in range(3)]), caplog, **CAMERA) == []


def test_noise_blank_tiny_and_12_bit_frames_are_warned_about_in_one_line_each(tmp_path, caplog):
    rng = np.random.default_rng(0)
    noise = _folder_of(tmp_path, [rng.integers(0, 256, (32, 48, 3), dtype=np.uint8) for _ in range(3)], "noise")
    (line,) = _warnings_of(noise, caplog, **CAMERA)
    assert line.startswith(f"{noise}/000000.png: the frame looks like noise (neighbouring pixels correlate ")
    assert abs(float(line.split("correlate ")[1].split(",")[0])) < 0.1
    blank = _folder_of(tmp_path, [np.full((32, 48, 3), 90, np.uint8)] * 3, "blank")
    (line,) = _warnings_of(blank, caplog, **CAMERA)
    assert "nearly uniform (grey-level spread 0.0 of 255)" in line
    tiny = _folder_of(tmp_path, [_photo(i, 16, 16) for i in range(3)], "tiny")
    (line,) = _warnings_of(tiny, caplog, intrinsics=(20, 20, 8, 8), baseline=0.5)
    assert line == (f"{tiny}: frames are 16x16, under 32 px a side: the depth net and the tracker see too little detail; "
                    "the trajectory may be poor")
    twelve = [(_photo(i).astype(np.uint16) * 16) for i in range(3)]  # 0..4080: 12-bit data in 16-bit PNGs
    dark = _folder_of(tmp_path, twelve, "dark")
    lines = _warnings_of(dark, caplog, **CAMERA)
    assert any(f"{dark}/000000.png: a 16-bit image whose values stay below 4096" in w and "brightest pixel is 15 of 255" in w
               for w in lines), lines
    assert all("\n" not in w for w in lines)


def test_neighbour_correlation_by_hand():
    from advo.pipeline.data.quality import neighbour_correlation

    ramp = np.tile(np.arange(8.0), (4, 1))  # a gradient: neighbours move together
    assert neighbour_correlation(ramp) == pytest.approx(1.0)
    checker = (np.indices((4, 8)).sum(0) % 2) * 255.0  # every neighbour opposite
    assert neighbour_correlation(checker) == pytest.approx(-1.0)


def test_a_truncated_video_is_warned_about(tmp_path, caplog):
    import logging

    video = _video(tmp_path / "v.avi", [_photo(i) for i in range(12)])
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])  # the header still states 12 frames
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.data.video"):
        files = decode_video(video, tmp_path / "frames")
    assert 0 < len(files) < 12
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith(f"{video}: decoded {len(files)} of the 12 frames its container states")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.data.video"):
        decode_video(video, tmp_path / "frames")  # reused: said again
    assert len(caplog.records) == 1
