"""`advo cache` end to end with a tiny untrained depth checkpoint: values, torchrun sharding (2 CPU
processes, gloo) byte-identical to 1 process, the live source, and bad input (exit 2, nothing written)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from _ckpts import depth_checkpoint

from advo.depth.engine.checkpoint import save_checkpoint
from advo.depth.engine.precision import resolve_precision
from advo.depth.inference import DisparityPredictor
from advo.pipeline import cli
from advo.pipeline.cache import DisparityCache
from advo.pipeline.sources.live import LiveDisparity
from test_cache import make_kitti, tree_bytes

ROOT = Path(__file__).resolve().parents[1]


def tiny_checkpoint(path: Path, seed: int = 0, input_size=(64, 32)) -> Path:
    """An untrained "lite" DepthNet saved in the depth trainer's inference format."""
    return depth_checkpoint(path, tuple(input_size), seed=seed)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cache_cli")
    data = make_kitti(tmp / "kitti", {"00": 5, "01": 3}, size=(96, 48))
    return tmp, data, tiny_checkpoint(tmp / "depth.pt")


def advo(*args: str) -> list[str]:
    return ["cache", *args]


def test_cli_end_to_end_with_a_real_checkpoint(setup, capsys):
    tmp, data, ckpt = setup
    out = tmp / "out"
    argv = advo("--ckpt", str(ckpt), "--data", str(data), "--seqs", "00", "01", "--out", str(out),
                "--batch-size", "2", "--workers", "1", "--device", "cpu")
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    path = Path(printed[-1])
    auto = resolve_precision("auto", torch.device("cpu"), inference=True).name  # bf16 or fp32 (conftest: no int8 here)
    assert path.parent == out and path.name.endswith(f"-64x32-pp-{auto}")  # post-processing on by default
    assert json.loads((path / "cache.json").read_text())["precision"] == auto

    manifest = json.loads((path / "00" / "manifest.json").read_text())
    assert manifest["depth_config"]["model"]["encoder"] == "lite" and manifest["post_process"] is True
    assert manifest["input_size"] == [64, 32] and manifest["frames"] == 5
    assert (path / "config.yaml").is_file()

    predictor = DisparityPredictor.from_checkpoint(ckpt, device="cpu", post_process=True)
    seq = DisparityCache(path).sequence("00")
    for i in (0, 4):
        image = cv2.cvtColor(cv2.imread(str(data / "sequences" / "00" / "image_2" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
        ref = predictor.predict(x)[0, 0].numpy()  # the depth helper's own resize and post-processing
        assert ref.shape == seq.shape == (32, 64)
        np.testing.assert_allclose(seq[i], ref, rtol=2e-3, atol=1e-5)  # float16 storage

    live = LiveDisparity(ckpt, data, device="cpu").sequence("01")
    cached = DisparityCache(path).sequence("01")
    np.testing.assert_allclose(live[0:3], cached[0:3], rtol=1e-3, atol=1e-6)  # other batches: fp16 ulp at most

    snapshot = tree_bytes(path)
    assert cli.main(argv) == 0  # complete: nothing recomputed, nothing changed
    after = tree_bytes(path)
    assert after.keys() == snapshot.keys()
    assert all(after[k] == snapshot[k] for k in after if k != "config.yaml")


def test_torchrun_two_cpu_processes_give_the_same_bytes(setup, capsys):
    tmp, data, ckpt = setup
    common = ["--ckpt", str(ckpt), "--data", str(data), "--seqs", "00", "01", "--batch-size", "2",
              "--workers", "0", "--device", "cpu", "--threads", "1", "--no-post-process", "--precision", "fp32"]
    assert cli.main(advo(*common, "--out", str(tmp / "one"))) == 0
    one = Path(capsys.readouterr().out.strip().splitlines()[-1])
    torch.set_num_threads(2)  # --threads 1 above set it for this process; the conftest default again

    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "advo.pipeline.cli", "cache", *common, "--out", str(tmp / "two")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    # both ranks' own messages first (torchrun's summary names only the rank that failed last)
    assert proc.returncode == 0, "\n".join(ln for ln in proc.stderr.splitlines() if "advo" in ln)[-2000:] + proc.stderr[-1500:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # only rank 0 prints
    two = Path(lines[0])
    assert two.name == one.name and "rank 1/2 does 1" in proc.stderr  # 00: chunks 0,2 -> rank 0, chunk 1 -> rank 1
    for seq in ("00", "01"):
        assert (two / seq / "image_2.npy").read_bytes() == (one / seq / "image_2.npy").read_bytes()
        ours, theirs = (json.loads((d / seq / "manifest.json").read_text()) for d in (one, two))
        assert {k: v for k, v in ours.items() if k not in ("created", "checkpoint")} == \
               {k: v for k, v in theirs.items() if k not in ("created", "checkpoint")}


class _CrashAfter:
    """The real predictor, failing on its second batch."""

    def __init__(self, predictor):
        self.inner, self.input_size, self.post_process, self.calls = predictor, predictor.input_size, predictor.post_process, 0

    def predict(self, x):
        self.calls += 1
        if self.calls > 1:
            raise RuntimeError("injected crash")
        return self.inner.predict(x)


def test_real_network_resume_is_byte_identical(setup):
    tmp, data, ckpt = setup
    from advo.pipeline.cache import CacheConfig, main

    def conf(out):
        return CacheConfig(ckpt=str(ckpt), data=str(data), seqs=("00",), out=str(tmp / out), batch_size=2,
                           workers=1, device="cpu")

    clean = main(conf("real_clean"))
    predictor = DisparityPredictor.from_checkpoint(ckpt, device="cpu", post_process=True)
    with pytest.raises(RuntimeError, match="injected crash"):
        main(conf("real_resumed"), predictor=_CrashAfter(predictor))
    resumed = main(conf("real_resumed"))
    assert resumed.name == clean.name
    assert (resumed / "00" / "image_2.npy").read_bytes() == (clean / "00" / "image_2.npy").read_bytes()


def test_bad_checkpoint_exits_2_and_writes_nothing(setup, capsys, tmp_path):
    _, data, _ = setup
    junk = tmp_path / "junk.pt"
    junk.write_text("this is not a checkpoint\n")
    vo_ckpt = save_checkpoint(tmp_path / "vo.pt", {"kind": "vo", "model": {}})
    for ckpt in (junk, vo_ckpt, tmp_path / "missing.pt"):
        assert cli.main(advo("--ckpt", str(ckpt), "--data", str(data), "--out", str(tmp_path / "out"))) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("advo: error:") and str(ckpt) in err[0]
        assert not (tmp_path / "out").exists()


def test_another_format_version_exits_2_untouched(setup, capsys):
    tmp, data, ckpt = setup
    out = tmp / "versioned"
    argv = advo("--ckpt", str(ckpt), "--data", str(data), "--seqs", "01", "--out", str(out), "--workers", "0",
                "--device", "cpu", "--no-post-process")
    assert cli.main(argv) == 0
    path = Path(capsys.readouterr().out.strip().splitlines()[-1])
    ident = json.loads((path / "cache.json").read_text())
    (path / "cache.json").write_text(json.dumps({**ident, "version": 0}))
    snapshot = tree_bytes(path)
    assert cli.main(argv[:6] + ["00", "01"] + argv[7:]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "format version 0" in err[0]
    assert tree_bytes(path) == snapshot and not (path / "00").exists()


def test_help_has_an_example(capsys):
    with pytest.raises(SystemExit):
        cli.main(["cache", "--help"])
    text = capsys.readouterr().out
    assert "advo cache --ckpt" in text and "torchrun --nproc_per_node" in text


def test_cache_of_a_raw_root_without_seq_takes_every_drive(tmp_path, capsys):
    """The one sequence lister (`advo.pipeline.data.kitti.sequence_names`) knows raw roots, so `advo cache` does too."""
    root = tmp_path / "raw"
    for drive in ("1", "2"):
        assert cli.main(["-q", "synth", "--out", str(root), "--seq", drive, "--procedural", "--frames", "3",
                         "--size", "64x32", "--layout", "raw"]) == 0
    ckpt = depth_checkpoint(tmp_path / "d.pt")
    capsys.readouterr()
    assert cli.main(["-q", "cache", "--ckpt", str(ckpt), "--data", str(root), "--out", str(tmp_path / "c"),
                     "--workers", "0", "--device", "cpu"]) == 0
    cache = DisparityCache(Path(capsys.readouterr().out.strip().splitlines()[-1]))
    assert cache.sequences == ["2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"]
    assert len(cache.sequence("2011_09_26_drive_0002_sync")) == 3


def test_cache_and_run_default_to_the_same_post_processing():
    """The VO is trained on `advo cache`'s disparity and run on `advo run`'s: one default for both."""
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.stages.run import RunConfig

    assert CacheConfig().post_process is RunConfig().post_process is True
