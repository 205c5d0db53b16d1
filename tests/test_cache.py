"""Disparity cache (stage two) with a fake, deterministic predictor: layout, manifest, reader, resume
(in-process crashes at every chunk, and a real SIGKILL), identity checks and the live source."""
from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from advo.depth.errors import InputError
from advo.pipeline.cache import CacheConfig, DisparityCache, main
from advo.pipeline.sources.live import LiveDisparity
from advo.pipeline.cache.frames import prepare_image

from _paths import SHARED  # noqa: E402
CALIB = SHARED / "kitti" / "real" / "sequences" / "00" / "calib.txt"
TESTS = Path(__file__).resolve().parent


# --------------------------------------------------------------------------------------------- helpers
def make_kitti(root: Path, frames: dict[str, int], size=(64, 32), cams=(2,), seed=0) -> Path:
    """A tiny odometry layout: ROOT/sequences/NN/image_C/%06d.png (random RGB) + the real calib.txt."""
    rng = np.random.default_rng(seed)
    for seq, n in frames.items():
        seq_dir = root / "sequences" / seq
        for cam in cams:
            (seq_dir / f"image_{cam}").mkdir(parents=True, exist_ok=True)
            for i in range(n):
                image = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
                cv2.imwrite(str(seq_dir / f"image_{cam}" / f"{i:06d}.png"), image)
        shutil.copy(CALIB, seq_dir / "calib.txt")
    return root


class FakePredictor:
    """Deterministic stand-in for DisparityPredictor: depends on pixel values and on position."""

    post_process = False

    def __init__(self, input_size=(32, 16), delay: float = 0.0, fail_after: int | None = None):
        self.input_size, self.delay, self.fail_after, self.calls = tuple(input_size), delay, fail_after, 0

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        if self.fail_after is not None and self.calls >= self.fail_after:
            raise RuntimeError("injected crash")
        self.calls += 1
        if self.delay:
            time.sleep(self.delay)
        width = x.shape[-1]
        ramp = torch.arange(width, dtype=torch.float32) / width
        return 0.01 + 0.25 * x.mean(1, keepdim=True) + 0.01 * ramp


def expected(root: Path, seq: str, i: int, cam: int = 2, fake=None) -> np.ndarray:
    fake = fake or FakePredictor()
    image = cv2.cvtColor(cv2.imread(str(root / "sequences" / seq / f"image_{cam}" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
    return fake.predict(prepare_image(image, fake.input_size)[None])[0, 0].numpy().astype(np.float16)


def placeholder_ckpt(path: Path, content: bytes = b"fake checkpoint A") -> Path:
    path.write_bytes(content)  # names the cache; the fake predictor replaces the network
    return path


def conf_for(tmp: Path, data: Path, **kw) -> CacheConfig:
    base = dict(ckpt=str(tmp / "fake.pt"), data=str(data), out=str(tmp / "out"), batch_size=3, workers=0, precision="fp32")
    base.update(kw)
    return CacheConfig(**base)


def fill(conf: CacheConfig, predictor=None) -> Path:
    return main(conf, predictor=predictor or FakePredictor())


def tree_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------------------------- tests
def test_decoding_workers_can_be_spawned(tmp_path, monkeypatch):
    """``worker_start="spawn"`` (advo run beside its tracker thread: fork copies only the calling thread) reaches the
    DataLoader and writes the same bytes as the default start."""
    import torch

    data = make_kitti(tmp_path / "kitti", {"00": 5})
    placeholder_ckpt(tmp_path / "fake.pt")
    forked = fill(conf_for(tmp_path, data, workers=1)) / "00"
    seen = []
    original = torch.utils.data.DataLoader.__init__

    def recording(self, *a, **k):
        seen.append(k.get("multiprocessing_context"))
        original(self, *a, **k)

    monkeypatch.setattr(torch.utils.data.DataLoader, "__init__", recording)
    spawned = main(conf_for(tmp_path, data, workers=1, out=str(tmp_path / "spawned")), predictor=FakePredictor(),
                   worker_start="spawn") / "00"
    assert seen == ["spawn"]
    assert (spawned / "image_2.npy").read_bytes() == (forked / "image_2.npy").read_bytes()


def test_write_and_read_back(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 7, "01": 4})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, workers=1))
    assert path.parent == tmp_path / "out" and path.name.startswith("disp-") and path.name.endswith("-32x16-fp32")
    sha = json.loads((path / "cache.json").read_text())["checkpoint_sha256"]
    assert path.name == f"disp-{sha[:12]}-32x16-fp32" and len(sha) == 64
    assert sorted(p.name for p in (path / "00").iterdir()) == ["image_2.npy", "manifest.json"]  # .partial removed

    manifest = json.loads((path / "00" / "manifest.json").read_text())
    assert manifest["frames"] == 7 and manifest["shape"] == [16, 32] and manifest["dtype"] == "float16"
    assert manifest["version"] == 3 and manifest["precision"] == "fp32" and manifest["cams"] == [2] and manifest["bytes_per_frame"] == 16 * 32 * 2
    assert manifest["input_size"] == [32, 16] and manifest["output_size"] == [32, 16] and manifest["chunk"] == 3
    assert manifest["post_process"] is False and "created" in manifest and manifest["checkpoint_sha256"] == sha
    raw = np.load(path / "00" / "image_2.npy")
    assert raw.dtype == np.float16 and raw.shape == (7, 16, 32)
    # file = NPY header + frames, nothing else: bytes per frame is exactly H*W*2
    assert (path / "00" / "image_2.npy").stat().st_size - 7 * 1024 == 128

    cache = DisparityCache(tmp_path / "out")  # the --out parent resolves to its only cache
    assert cache.path == path and cache.sequences == ["00", "01"] and cache.shape == (16, 32)
    seq = cache.sequence("00")
    assert len(seq) == 7 and seq.shape == (16, 32)
    for i in range(7):
        assert seq[i].dtype == np.float32
        np.testing.assert_array_equal(seq[i], expected(data, "00", i).astype(np.float32))
    np.testing.assert_array_equal(seq[-1], seq[6])
    np.testing.assert_array_equal(seq[2:5], np.stack([seq[2], seq[3], seq[4]]))
    np.testing.assert_array_equal(seq[[5, 0, 5]], np.stack([seq[5], seq[0], seq[5]]))
    np.testing.assert_array_equal(seq[np.array([1, 3])], np.stack([seq[1], seq[3]]))
    before = seq[:]
    seq.release_pages()  # out of resident memory, not out of the file: read again alike
    np.testing.assert_array_equal(seq[:], before)
    with pytest.raises(IndexError):
        seq[7]
    np.testing.assert_array_equal(cache.sequence("01")[3], expected(data, "01", 3).astype(np.float32))
    blob = pickle.dumps(seq)
    assert len(blob) < 2000  # a path, not the frames (spawned DataLoader workers)
    np.testing.assert_array_equal(pickle.loads(blob)[4], seq[4])
    with pytest.raises(InputError, match="not cached"):
        cache.sequence("02")
    with pytest.raises(InputError, match="camera 3 not cached"):
        cache.sequence("00", cam=3)


def test_output_size_and_second_camera_added_later(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 5}, cams=(2, 3))
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, size=(20, 10)))
    assert path.name.endswith("-20x10-fp32")
    seq = DisparityCache(path).sequence("00")
    assert seq.shape == (10, 20)
    full = torch.from_numpy(expected(data, "00", 2).astype(np.float32))[None, None]
    resized = torch.nn.functional.interpolate(full, size=(10, 20), mode="bilinear", align_corners=False)
    np.testing.assert_allclose(seq[2], resized[0, 0].numpy(), atol=2e-4)  # float16 of a float32 resize

    before = (path / "00" / "image_2.npy").read_bytes()
    again = fill(conf_for(tmp_path, data, size=(20, 10), cams=(2, 3)))
    assert again == path
    assert (path / "00" / "image_2.npy").read_bytes() == before  # cam 2 untouched
    cache = DisparityCache(path)
    assert json.loads((path / "00" / "manifest.json").read_text())["cams"] == [2, 3]
    cam3 = cache.sequence("00", cam=3)[4]
    ref = torch.from_numpy(expected(data, "00", 4, cam=3).astype(np.float32))[None, None]
    np.testing.assert_allclose(cam3, torch.nn.functional.interpolate(ref, size=(10, 20), mode="bilinear",
                                                                     align_corners=False)[0, 0].numpy(), atol=2e-4)


@pytest.mark.parametrize("crash_after", [0, 1, 2, 3, 4])
def test_resume_after_crash_at_every_chunk_is_byte_identical(tmp_path, crash_after):
    data = make_kitti(tmp_path / "kitti", {"00": 7, "01": 5})  # chunks of 3: 3 + 2 chunks
    placeholder_ckpt(tmp_path / "fake.pt")
    clean = fill(conf_for(tmp_path, data, out=str(tmp_path / "clean")), predictor=FakePredictor())

    crashing = FakePredictor(fail_after=crash_after)
    with pytest.raises(RuntimeError, match="injected crash"):
        fill(conf_for(tmp_path, data), predictor=crashing)
    partial = tmp_path / "out" / clean.name
    cache = DisparityCache(partial)
    if crash_after < 3:  # sequence 00 was not finished: never visible as complete
        assert not (partial / "00" / "manifest.json").exists() and "00" not in cache
        with pytest.raises(InputError, match="incomplete"):
            cache.sequence("00")
    resumed = FakePredictor()
    assert fill(conf_for(tmp_path, data), predictor=resumed) == partial
    assert resumed.calls == 5 - crash_after  # only the chunks not marked done were computed again
    for seq in ("00", "01"):
        assert (partial / seq / "image_2.npy").read_bytes() == (clean / seq / "image_2.npy").read_bytes()
        assert not (partial / seq / ".partial").exists()


def test_resume_keeps_the_chunk_size_it_started_with(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 7})
    placeholder_ckpt(tmp_path / "fake.pt")
    clean = fill(conf_for(tmp_path, data, out=str(tmp_path / "clean")))
    with pytest.raises(RuntimeError):
        fill(conf_for(tmp_path, data), predictor=FakePredictor(fail_after=1))
    path = fill(conf_for(tmp_path, data, batch_size=5), predictor=FakePredictor())
    assert json.loads((path / "00" / "manifest.json").read_text())["chunk"] == 3
    assert (path / "00" / "image_2.npy").read_bytes() == (clean / "00" / "image_2.npy").read_bytes()


def test_resume_reads_the_union_of_every_ranks_progress(tmp_path):
    """A run sharded over 2 ranks, killed, resumed by 1 process: rank 1's finished chunks are kept."""
    data = make_kitti(tmp_path / "kitti", {"00": 7})  # chunks [0,3) [3,6) [6,7)
    placeholder_ckpt(tmp_path / "fake.pt")
    clean = fill(conf_for(tmp_path, data, out=str(tmp_path / "clean")))
    with pytest.raises(RuntimeError):
        fill(conf_for(tmp_path, data), predictor=FakePredictor(fail_after=1))  # chunk 0 done as rank 0
    path = tmp_path / "out" / clean.name
    # what a rank 1 would have left: the bytes of chunk 2 (frame 6) written, then its own bitmap
    npy = path / "00" / "image_2.npy"
    frame = 16 * 32 * 2
    with open(npy, "r+b") as handle, open(clean / "00" / "image_2.npy", "rb") as ref:
        ref.seek(128 + 6 * frame)
        handle.seek(128 + 6 * frame)
        handle.write(ref.read(frame))
    (path / "00" / ".partial" / "image_2.rank1.bin").write_bytes(bytes([0, 0, 1]))
    resumed = FakePredictor()
    fill(conf_for(tmp_path, data), predictor=resumed)
    assert resumed.calls == 1  # only chunk 1
    assert npy.read_bytes() == (clean / "00" / "image_2.npy").read_bytes()


SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from test_cache import FakePredictor
import advo.depth.engine.precision as policy
policy.AUTO_INT8 = False  # as the conftest pins it in the test process, whose resume must find the same cache
from advo.pipeline.cache import CacheConfig, main
conf = CacheConfig(ckpt={ckpt!r}, data={data!r}, out={out!r}, batch_size=2, workers=1, sync_seconds=0)
print(main(conf, predictor=FakePredictor(delay=float(sys.argv[1]))))
"""


def test_sigkill_mid_run_then_resume_is_byte_identical(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 16})  # 8 chunks of 2
    ckpt = placeholder_ckpt(tmp_path / "fake.pt")
    script = tmp_path / "fill.py"
    script.write_text(SCRIPT.format(tests=str(TESTS), ckpt=str(ckpt), data=str(data), out=str(tmp_path / "out")))
    proc = subprocess.Popen([sys.executable, str(script), "0.25"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    bitmap = None
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            found = list((tmp_path / "out").glob("disp-*/00/.partial/image_2.rank0.bin"))
            if found and np.frombuffer(found[0].read_bytes(), np.uint8).sum() >= 2:
                bitmap = found[0]
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"finished before it could be killed: {proc.communicate()}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and bitmap is not None
    cache_dir = bitmap.parents[2]
    marked = int(np.frombuffer(bitmap.read_bytes(), np.uint8).sum())
    assert 2 <= marked < 8
    assert not (cache_dir / "00" / "manifest.json").exists()
    with pytest.raises(InputError, match="incomplete"):
        DisparityCache(cache_dir).sequence("00")

    resumed = FakePredictor()
    conf = CacheConfig(ckpt=str(ckpt), data=str(data), out=str(tmp_path / "out"), batch_size=2, workers=0)
    assert main(conf, predictor=resumed) == cache_dir
    assert resumed.calls == 8 - marked
    clean = main(CacheConfig(ckpt=str(ckpt), data=str(data), out=str(tmp_path / "clean"), batch_size=2, workers=0),
                 predictor=FakePredictor())
    assert (cache_dir / "00" / "image_2.npy").read_bytes() == (clean / "00" / "image_2.npy").read_bytes()
    ours, theirs = (json.loads((d / "00" / "manifest.json").read_text()) for d in (cache_dir, clean))
    for manifest in (ours, theirs):
        manifest.pop("created")
    assert ours == theirs


def test_another_checkpoint_never_mixes_in(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 4})
    placeholder_ckpt(tmp_path / "fake.pt", b"checkpoint A")
    first = fill(conf_for(tmp_path, data))
    snapshot = tree_bytes(first)
    placeholder_ckpt(tmp_path / "fake.pt", b"checkpoint B")
    second = fill(conf_for(tmp_path, data), predictor=FakePredictor(input_size=(16, 8)))
    assert second != first and second.parent == first.parent and second.name.endswith("-16x8-fp32")
    assert tree_bytes(first) == snapshot
    with pytest.raises(InputError, match="holds 2 caches"):
        DisparityCache(tmp_path / "out")


def test_cache_of_another_version_or_identity_is_refused_untouched(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 4, "01": 3})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, seqs=("00",)))
    ident = json.loads((path / "cache.json").read_text())

    (path / "cache.json").write_text(json.dumps({**ident, "version": 99}))
    snapshot = tree_bytes(path)
    with pytest.raises(InputError, match="format version 99"):
        fill(conf_for(tmp_path, data))  # would add sequence 01: refused, nothing written
    assert tree_bytes(path) == snapshot
    with pytest.raises(InputError, match="format version 99"):
        DisparityCache(path)

    (path / "cache.json").write_text(json.dumps({**ident, "checkpoint_sha256": "0" * 64}))
    snapshot = tree_bytes(path)
    with pytest.raises(InputError, match="checkpoint_sha256"):
        fill(conf_for(tmp_path, data))
    assert tree_bytes(path) == snapshot
    with pytest.raises(InputError, match="checkpoint_sha256"):
        DisparityCache(path).sequence("00")  # the manifest disagrees with the cache identity


def test_missing_frames_are_refused_before_writing(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 6}, cams=(2, 3))
    placeholder_ckpt(tmp_path / "fake.pt")
    (data / "sequences" / "00" / "image_3" / "000004.png").unlink()
    with pytest.raises(InputError, match=r"image_3/000004\.png"):
        fill(conf_for(tmp_path, data, cams=(2, 3)))
    (data / "sequences" / "00" / "image_2" / "000002.png").unlink()
    with pytest.raises(InputError, match=r"image_2/000002\.png: frame missing"):
        fill(conf_for(tmp_path, data))
    (data / "sequences" / "00" / "image_2" / "000003.png").write_bytes(b"not a png")
    (data / "sequences" / "00" / "image_2" / "000002.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"000002\.png: cannot read"):
        fill(conf_for(tmp_path, data))
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*/00/manifest.json"))
    with pytest.raises(InputError, match="no sequence|no such sequence"):
        fill(conf_for(tmp_path, data, seqs=("05",)))


def test_live_source_matches_the_cache(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 5})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, size=(24, 12)))
    cached = DisparityCache(path).sequence("00")
    live = LiveDisparity(FakePredictor(), data, size=(24, 12), batch_size=2, keep=3).sequence("00")
    assert len(live) == 5 and live.shape == (12, 24)
    np.testing.assert_array_equal(live[3], cached[3])
    np.testing.assert_array_equal(live[[4, 0, 1, 2]], cached[[4, 0, 1, 2]])  # more than the LRU keeps
    np.testing.assert_array_equal(live[1:4], cached[1:4])
    exact = LiveDisparity(FakePredictor(), data, size=(24, 12), round_fp16=False).sequence("00")[3]
    assert exact.dtype == np.float32 and np.abs(exact - cached[3]).max() < 1e-3 and not np.array_equal(exact, cached[3])


# ------------------------------------------------------------------- the rig and the input's identity
class RigPredictor(FakePredictor):
    meta = {"baseline_m": 0.54, "fx_over_width": 0.58, "sequences": ["00"]}  # as depth training records it


def test_identity_and_manifest_record_the_training_rig(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 3})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = main(conf_for(tmp_path, data), predictor=RigPredictor())
    rig = {"baseline_m": 0.54, "fx_over_width": 0.58}
    assert json.loads((path / "cache.json").read_text())["training_rig"] == rig
    assert json.loads((path / "00" / "manifest.json").read_text())["training_rig"] == rig
    assert DisparityCache(path).training_rig == rig
    # a checkpoint without that record (FakePredictor has no meta, the placeholder is no checkpoint): null
    other = fill(conf_for(tmp_path, data, out=str(tmp_path / "plain")))
    assert json.loads((other / "cache.json").read_text())["training_rig"] is None
    assert DisparityCache(other).training_rig is None


def test_training_rig_is_read_from_a_real_checkpoint(tmp_path):
    from _ckpts import depth_checkpoint

    data = make_kitti(tmp_path / "kitti", {"00": 2})

    ckpt = depth_checkpoint(tmp_path / "depth.pt", (32, 16), meta={"baseline_m": 0.3, "fx_over_width": 0.9})
    path = main(conf_for(tmp_path, data, ckpt=str(ckpt), post_process=False, batch_size=2))
    assert DisparityCache(path).training_rig == {"baseline_m": 0.3, "fx_over_width": 0.9}


def test_a_cache_of_another_input_with_the_same_name_and_count_is_refused(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 4})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data))
    manifest = json.loads((path / "00" / "manifest.json").read_text())
    assert set(manifest["input_fingerprint"]) == {"2"} and len(manifest["input_fingerprint"]["2"]) == 64
    again = fill(conf_for(tmp_path, data))  # the same input: reused, nothing rewritten
    assert again == path and json.loads((path / "00" / "manifest.json").read_text()) == manifest
    snapshot = tree_bytes(path)

    # another input with the same sequence name and frame count (other pixels, same file names)
    other = make_kitti(tmp_path / "other", {"00": 4}, seed=7)
    with pytest.raises(InputError, match="the input changed") as err:
        fill(conf_for(tmp_path, other))
    assert str(path / "00" / "manifest.json") in str(err.value) and "use another --out" in str(err.value)
    assert "\n" not in str(err.value) and tree_bytes(path) == snapshot

    # one frame replaced in place (same name), or only touched: refused too
    frame = data / "sequences" / "00" / "image_2" / "000002.png"
    os.utime(frame, ns=(frame.stat().st_atime_ns, frame.stat().st_mtime_ns + 10**9))
    with pytest.raises(InputError, match="the input changed"):
        fill(conf_for(tmp_path, data))
    assert tree_bytes(path) == snapshot
    # a new folder computes it; the values are those of the new input
    fresh = fill(conf_for(tmp_path, other, out=str(tmp_path / "out2")))
    np.testing.assert_array_equal(DisparityCache(fresh).sequence("00")[1], expected(other, "00", 1).astype(np.float32))


def test_recompute_mode_replaces_another_inputs_sequence(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 4}, cams=(2, 3))
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, cams=(2, 3)))
    other = make_kitti(tmp_path / "other", {"00": 4}, seed=7)  # camera 2 only
    again = main(conf_for(tmp_path, other), predictor=FakePredictor(), on_changed_input="recompute")
    assert again == path
    manifest = json.loads((path / "00" / "manifest.json").read_text())
    assert manifest["cams"] == [2] and manifest["source"] == str(other / "sequences" / "00")
    assert not (path / "00" / "image_3.npy").exists()  # the other input's camera 3 is gone with it
    for i in range(4):
        np.testing.assert_array_equal(DisparityCache(path).sequence("00")[i], expected(other, "00", i).astype(np.float32))


def test_a_version_2_cache_is_refused_with_one_line(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 3})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data))
    for name in ("cache.json", "00/manifest.json"):  # what advo 2 wrote: no training rig, no fingerprint
        doc = json.loads((path / name).read_text())
        doc.pop("training_rig"), doc.pop("input_fingerprint", None)
        (path / name).write_text(json.dumps({**doc, "version": 2}))
    snapshot = tree_bytes(path)
    for call in (lambda: fill(conf_for(tmp_path, data)), lambda: DisparityCache(path)):
        with pytest.raises(InputError, match="format version 2 \\(this advo reads and writes version 3\\)") as err:
            call()
        assert "\n" not in str(err.value)
    assert tree_bytes(path) == snapshot


def test_a_rerun_that_fails_keeps_the_config_of_the_last_complete_run(tmp_path):
    data = make_kitti(tmp_path / "kitti", {"00": 4, "01": 3})
    placeholder_ckpt(tmp_path / "fake.pt")
    path = fill(conf_for(tmp_path, data, seqs=("00",)))
    saved = (path / "config.yaml").read_bytes()
    (data / "sequences" / "01" / "image_2" / "000002.png").write_bytes(b"truncated")  # found while filling 01
    with pytest.raises(InputError, match="000002.png"):
        fill(conf_for(tmp_path, data, seqs=("00", "01")))
    assert (path / "config.yaml").read_bytes() == saved
