"""Fault injection through the real CLI: every malformed input gives exit status 2, exactly one line
``advo...: error: ...`` on stderr, no traceback, and leaves the results already in the output folder
byte-identical.

One tiny synthetic world (4 frames of 64x32) and its disparity cache are built once per module; each
case damages a copy (truncated / zero-byte / non-image PNGs, a frame of another size, NaN weights, a NaN
cached frame) or passes a bad flag (unwritable --out, a device that does not exist, a zero count).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from advo.pipeline import cli

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "pipeline" / "weights"

# Results a successful earlier run of each subcommand left in its output folder (plus notes.txt): a
# failing run must leave them as they were. ("export-ply" and "eval" write files named by the flags.)
RESULTS = {
    "run": ["trajectory.txt", "trajectory_tum.txt", "trajectory.png", "cloud.ply", "cloud.png", "metrics.json", "summary.json",
            "run_config.yaml"],
    "demo": ["trajectory.txt", "cloud.ply", "metrics.json", "run_config.yaml"],
    "synth": ["poses/00.txt", "sequences/00/times.txt"],
    "cache": ["disp-0123456789ab-320x96-pp-fp32/00/manifest.json"],
    "depth train": ["model.pt", "history.jsonl"],
    "depth predict": ["summary.json", "config.yaml"],
    "depth eval": ["metrics.json", "config.yaml"],
    "vo train": ["model.pt", "metrics.jsonl"],
    "vo run": ["00.txt", "00_tum.txt", "00_run.json"],
    "export-ply": ["x.ply", "x.yaml"],
    "baseline": ["00.txt", "00_tum.txt", "00_baseline.yaml", "00_baseline.json"],
    "eval": ["eval.json", "plots/xz.png"],
}


# ------------------------------------------------------------------------------------------- fixtures
def _copy_with(src: Path, dst: Path, damage) -> Path:
    shutil.copytree(src, dst)
    damage(dst / "sequences" / "00")
    return dst


def _truncate(seq: Path) -> None:
    png = seq / "image_2" / "000002.png"
    png.write_bytes(png.read_bytes()[: png.stat().st_size // 2])


def _zero_bytes(seq: Path) -> None:
    (seq / "image_2" / "000001.png").write_bytes(b"")


def _not_an_image(seq: Path) -> None:
    (seq / "image_2" / "000003.png").write_text("this is not a PNG\n")


def _other_size(seq: Path) -> None:
    png = seq / "image_2" / "000002.png"
    cv2.imwrite(str(png), cv2.resize(cv2.imread(str(png)), (48, 24)))


def _nan_checkpoint(src: Path, dst: Path) -> Path:
    state = torch.load(src, weights_only=True)
    name = sorted(k for k, v in state["model"].items() if v.is_floating_point())[0]
    state["model"][name] = state["model"][name].clone()
    state["model"][name].view(-1)[0] = float("nan")
    torch.save(state, dst)
    return dst


def _input_faults(root: Path, frames: Path) -> dict[str, Path]:
    """Inputs read wrongly before: a plain image folder, folders of ambiguous names, a video, bad configs."""
    imgs = root / "imgs"
    shutil.copytree(frames, imgs)
    mixed = root / "mixed"
    shutil.copytree(frames, mixed)
    shutil.copy(frames / "000001.png", mixed / "img_9.png")
    dupes = root / "dupes"
    shutil.copytree(frames, dupes)
    shutil.copy(frames / "000001.png", dupes / "1.png")
    video = root / "drive.avi"
    first = cv2.imread(str(frames / "000000.png"))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (first.shape[1], first.shape[0]))
    for png in sorted(frames.glob("*.png")):
        writer.write(cv2.imread(str(png)))
    writer.release()
    configs = {"binary_cfg": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00", "latin_cfg": "out: caf\xe9\n".encode("latin-1"),
               "short_intrinsics_cfg": b"intrinsics: [40.0, 40.0, 32.0]\n"}
    paths = {}
    for name, content in configs.items():
        paths[name] = root / f"{name}.yaml"
        paths[name].write_bytes(content)
    bad_calib = root / "bad_calib.txt"  # a principal point left of the image
    bad_calib.write_text("".join(f"P{c}: 40 0 -24 {-20.0 * (c % 2)} 0 40 16 0 0 0 1 0\n" for c in range(4)))
    return {"imgs": imgs, "mixed": mixed, "dupes": dupes, "video": video, "bad_calib": bad_calib, **paths}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("faults")
    data = root / "data"
    assert cli.main(["-q", "synth", "--out", str(data), "--seq", "00", "--procedural", "--frames", "4",
                     "--size", "64x32"]) == 0
    assert cli.main(["-q", "cache", "--ckpt", str(WEIGHTS / "depth.pt"), "--data", str(data),
                     "--out", str(root / "cache"), "--workers", "0", "--device", "cpu"]) == 0
    nancache = root / "nancache"
    shutil.copytree(root / "cache", nancache)
    frames = np.load(next(nancache.glob("*/00/image_2.npy")), mmap_mode="r+")
    frames[2, 5, 7] = np.nan
    frames.flush()
    del frames
    inputs = _input_faults(root, data / "sequences" / "00" / "image_2")
    return {
        **inputs,
        "data": data, "cache": root / "cache", "nancache": nancache,
        "truncated": _copy_with(data, root / "truncated", _truncate),
        "zero": _copy_with(data, root / "zero", _zero_bytes),
        "text": _copy_with(data, root / "text", _not_an_image),
        "sizes": _copy_with(data, root / "sizes", _other_size),
        "nan_depth": _nan_checkpoint(WEIGHTS / "depth.pt", root / "nan_depth.pt"),
        "nan_vo": _nan_checkpoint(WEIGHTS / "vo.pt", root / "nan_vo.pt"),
        "depth": WEIGHTS / "depth.pt", "vo": WEIGHTS / "vo.pt",
    }


@pytest.fixture(autouse=True, scope="module")
def _quick_worker_shutdown():
    """A DataLoader abandoned by an error is shut down when the garbage collector finds it, and its
    worker is then joined for up to MP_STATUS_CHECK_INTERVAL (5 s) before it is terminated; in one
    long test process that stall would land in a later case. Only the parent's join timeout changes."""
    import torch.utils.data._utils as data_utils

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(data_utils, "MP_STATUS_CHECK_INTERVAL", 0.2)
        yield


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _prepare(tmp: Path, command: str) -> tuple[Path, Path]:
    """An output folder holding an earlier run's results, and a regular file (for --out FILE cases)."""
    out = tmp / "out"
    for name in RESULTS[command] + ["notes.txt"]:
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(f"earlier result {name}\n".encode())
    afile = tmp / "afile"
    afile.write_text("a regular file, not a folder\n")
    return out, afile


def _advo(capsys, argv: list[str]) -> tuple[int, str]:
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    return rc, capsys.readouterr().err


def _check_one_line(rc, err: str, expect: str) -> str:
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert lines[0].startswith("advo") and ": error: " in lines[0], err
    assert expect in lines[0], err
    return lines[0]


# --------------------------------------------------------------------------------------------- cases
# (id, subcommand key of RESULTS, argv with {placeholders}, text the one line must contain, paths under
# {out} that must not exist afterwards: the work the failure must have prevented)
SYNTH = "synth --out {out} --seq 00 --procedural --frames 2 --size 64x32"
RUN = "run --input {data} --seq 00 --out {out}"
CACHE = "cache --ckpt {depth} --data {data} --out {out} --workers 0"
TRAIN = "depth train --data {data} --out {out} --encoder lite --size 64 32 --epochs 1 --batch-size 2 --device cpu"
PREDICT = "depth predict --ckpt {depth} --input {data}/sequences/00 --out {out}"
DEVAL = "depth eval --ckpt {depth} --data {data} --out {out}"
VOTRAIN = "vo train --config ad-vo --oracle {data} --sequences 00 --out {out} --epochs 1 --workers 0"
VORUN = "vo run --ckpt {vo} --cache {cache} --seq 00 --out {out}"
EXPORT = "export-ply --data {data} --seq 00 --exact-depth --poses gt --out {out}/x.ply"
BASELINE = "baseline --data {data} --seq 00 --out {out}"
EVAL = "eval --gt {data}/poses/00.txt --pred {data}/poses/00.txt"

CANNOT = "cannot write"
CASES = [
    # 1. output paths that cannot be written
    ("eval-json-under-file", "eval", EVAL + " --json {afile}/x.json", CANNOT, []),
    ("eval-plots-is-file", "eval", EVAL + " --plots {afile}", "--plots names a file", []),
    ("eval-plots-under-file", "eval", EVAL + " --plots {afile}/plots", CANNOT, []),
    ("synth-out-is-file", "synth", SYNTH.replace("{out}", "{afile}"), CANNOT, []),
    ("synth-out-under-file", "synth", SYNTH.replace("{out}", "{afile}/sub"), CANNOT, []),
    ("cache-out-is-file", "cache", CACHE.replace("{out}", "{afile}"), CANNOT, []),
    ("export-ply-under-file", "export-ply", EXPORT.replace("{out}", "{afile}"), CANNOT, []),
    ("export-ply-out-is-folder", "export-ply", EXPORT.replace("{out}/x.ply", "{out}"), "is a folder", []),
    ("baseline-out-is-file", "baseline", BASELINE.replace("{out}", "{afile}"), CANNOT, []),
    ("demo-out-is-file", "demo", "demo --out {afile} --frames 4", CANNOT, []),
    ("run-out-is-file", "run", RUN.replace("{out}", "{afile}"), CANNOT, []),
    ("depth-train-out-is-file", "depth train", TRAIN.replace("{out}", "{afile}"), CANNOT, []),
    ("depth-predict-out-is-file", "depth predict", PREDICT.replace("{out}", "{afile}"), CANNOT, []),
    ("depth-eval-out-is-file", "depth eval", DEVAL.replace("{out}", "{afile}"), CANNOT, []),
    ("vo-train-out-is-file", "vo train", VOTRAIN.replace("{out}", "{afile}"), CANNOT, []),
    ("vo-run-out-is-file", "vo run", VORUN.replace("{out}", "{afile}"), CANNOT, []),
    ("vo-run-attention-is-file", "vo run", VORUN + " --attention {afile}", CANNOT, []),
    # 2. unreadable frames, also read in DataLoader workers
    ("cache-truncated-png-worker", "cache", CACHE.replace("{data}", "{truncated}") + " --workers 1",
     "000002.png: cannot read image", []),
    ("cache-zero-byte-png-worker", "cache", CACHE.replace("{data}", "{zero}") + " --workers 1",
     "000001.png: cannot read image", []),
    ("cache-not-an-image-worker", "cache", CACHE.replace("{data}", "{text}") + " --workers 1",
     "000003.png: cannot read image", []),
    ("depth-train-truncated-png-worker", "depth train", TRAIN.replace("{data}", "{truncated}") + " --workers 1",
     "000002.png: cannot read image", []),
    ("run-truncated-png", "run", RUN.replace("{data}", "{truncated}"), "000002.png: cannot read image", []),
    ("baseline-zero-byte-png", "baseline", BASELINE.replace("{data}", "{zero}"), "000001.png: cannot read image", []),
    ("vo-train-rgb-not-an-image-worker", "vo train", "vo train --config rgb-vo --data {text} --sequences 00 "
     "--out {out} --epochs 1 --batch-size 1 --workers 1", "000003.png: cannot read image", []),
    # 3. devices that do not exist: refused before any work
    ("demo-device", "demo", "demo --out {out} --frames 4 --device bogus", "device 'bogus'", ["data"]),
    ("run-device", "run", RUN + " --device bogus", "device 'bogus'", ["cache"]),
    ("cache-device", "cache", CACHE + " --device bogus", "device 'bogus'", []),
    ("depth-train-device", "depth train", TRAIN.replace("cpu", "bogus"), "device 'bogus'", []),
    ("depth-predict-device", "depth predict", PREDICT + " --device bogus", "device 'bogus'", []),
    ("depth-eval-device", "depth eval", DEVAL + " --device bogus", "device 'bogus'", []),
    ("vo-train-device", "vo train", VOTRAIN + " --device bogus", "device 'bogus'", []),
    ("vo-run-device", "vo run", VORUN + " --device bogus", "device 'bogus'", []),
    ("export-ply-device", "export-ply", EXPORT + " --device bogus", "device 'bogus'", []),
    ("run-device-tpu", "run", RUN + " --device tpu", "device 'tpu'", ["cache"]),
    # 4. zero or negative counts, non-finite sizes
    ("run-batch-size-0", "run", RUN + " --set batch_size=0", "batch_size = 0", ["cache"]),
    ("run-max-frames-0", "run", RUN + " --max-frames 0", "max_frames = 0", ["cache"]),
    ("run-cloud-stride-0", "run", RUN + " --set cloud.stride=0", "stride must be >= 1", ["cache"]),
    ("run-voxel-negative", "run", RUN + " --set cloud.voxel_size=-1", "voxel", ["cache"]),
    ("run-voxel-nan", "run", RUN + " --set cloud.voxel_size=.nan", "cloud.voxel_size = nan", ["cache"]),
    ("run-max-width-1", "run", RUN + " --set cloud.max_width=1", "cloud.max_width = 1 shrinks them", ["cache"]),
    ("synth-frames-0", "synth", SYNTH.replace("--frames 2", "--frames 0"), "--frames 0", []),
    ("demo-frames-0", "demo", "demo --out {out} --frames 0", "frames = 0", ["data"]),
    ("cache-batch-size-0", "cache", CACHE + " --batch-size 0", "batch_size = 0", []),
    ("cache-workers-negative", "cache", CACHE + " --workers -1", "workers = -1", []),
    ("cache-threads-negative", "cache", CACHE + " --threads -1", "threads = -1", []),
    ("depth-train-epochs-0", "depth train", TRAIN.replace("--epochs 1", "--epochs 0"), "epochs", []),
    ("depth-train-int8", "depth train", TRAIN + " --precision int8", "invalid value 'int8'", []),
    ("depth-train-batch-size-0", "depth train", TRAIN.replace("--batch-size 2", "--batch-size 0"), "batch_size", []),
    ("depth-train-workers-negative", "depth train", TRAIN + " --workers -1", "num_workers", []),
    ("depth-predict-max-frames-0", "depth predict", PREDICT + " --max-frames 0", "max_frames = 0", []),
    ("depth-predict-batch-size-0", "depth predict", PREDICT + " --batch-size 0", "batch_size = 0", []),
    ("depth-eval-stride-0", "depth eval", DEVAL + " --stride 0", "stride = 0", []),
    ("depth-eval-batch-size-0", "depth eval", DEVAL + " --batch-size 0", "batch_size = 0", []),
    ("vo-train-workers-negative", "vo train", VOTRAIN.replace("--workers 0", "--workers -1"), "data.num_workers = -1", []),
    ("vo-train-max-steps-0", "vo train", VOTRAIN + " --max-steps 0", "max_steps = 0", []),
    ("vo-run-batch-size-0", "vo run", VORUN + " --batch-size 0", "batch_size = 0", []),
    ("vo-run-workers-negative", "vo run", VORUN + " --workers -1", "num_workers = -1", []),
    ("export-ply-stride-0", "export-ply", EXPORT + " --stride 0", "stride", []),
    ("export-ply-voxel-negative", "export-ply", EXPORT + " --voxel -1", "voxel", []),
    ("export-ply-voxel-nan", "export-ply", EXPORT + " --voxel nan", "cloud.voxel_size = nan", []),
    ("baseline-max-width-negative", "baseline", BASELINE + " --max-width -1", "tracker.max_width = -1", []),
    # 5. non-finite numbers: NaN weights, a NaN cached frame
    ("depth-predict-nan-weights", "depth predict", PREDICT.replace("{depth}", "{nan_depth}"), "weights are not finite", []),
    ("depth-eval-nan-weights", "depth eval", DEVAL.replace("{depth}", "{nan_depth}"), "weights are not finite", []),
    ("cache-nan-weights", "cache", CACHE.replace("{depth}", "{nan_depth}"), "weights are not finite", []),
    ("vo-run-nan-weights", "vo run", VORUN.replace("{vo}", "{nan_vo}"), "weights are not finite", []),
    ("run-nan-vo-weights", "run", RUN + " --vo-ckpt {nan_vo}", "weights are not finite", ["cache"]),
    ("run-nan-depth-weights", "run", RUN + " --depth-ckpt {nan_depth}", "weights are not finite", ["cache"]),
    ("vo-run-nan-cache", "vo run", VORUN.replace("{cache}", "{nancache}"), "frame 2 holds NaN", []),
    ("vo-run-nan-cache-worker", "vo run", VORUN.replace("{cache}", "{nancache}") + " --workers 1", "frame 2 holds NaN", []),
    ("vo-train-nan-cache", "vo train", VOTRAIN.replace("--oracle", "--cache {nancache} --data"), "frame 2 holds NaN", []),
    ("export-ply-nan-cache", "export-ply", EXPORT.replace("--exact-depth", "--cache {nancache}"), "frame 2 holds NaN", []),
    ("baseline-nan-cache", "baseline", BASELINE + " --scale disparity --cache {nancache}", "frame 2 holds NaN", []),
    # 6. frames of different sizes in one sequence
    ("cache-frame-size", "cache", CACHE.replace("{data}", "{sizes}"), "frame is 48x24, the sequence's frames are 64x32", []),
    ("cache-frame-size-worker", "cache", CACHE.replace("{data}", "{sizes}") + " --workers 1", "frame is 48x24", []),
    ("run-frame-size", "run", RUN.replace("{data}", "{sizes}"), "frame is 48x24", []),
    ("baseline-frame-size", "baseline", BASELINE.replace("{data}", "{sizes}"), "frame is 48x24", []),
    ("depth-predict-frame-size", "depth predict", PREDICT.replace("{data}", "{sizes}"), "frame is 48x24", []),
    # 7. inputs read as the user meant them (issue 45): ambiguous names, cameras, configs, cloud settings
    ("run-mixed-frame-names", "run", "run --input {mixed} --intrinsics 40 40 32 16 --out {out}",
     "frame names of 2 patterns: #.png (4: 000000.png, 000001.png, ...); img_#.png (1: img_9.png)", ["cache"]),
    ("depth-predict-mixed-frame-names", "depth predict", PREDICT.replace("{data}/sequences/00", "{mixed}"),
     "frame names of 2 patterns", []),
    ("depth-predict-duplicate-frame-numbers", "depth predict", PREDICT.replace("{data}/sequences/00", "{dupes}"),
     "000001.png and 1.png carry the same frame number", []),
    ("run-principal-point-outside", "run", "run --input {imgs} --intrinsics 185 183.5 1e9 47.3 --out {out}",
     "principal point cx=1e+09 cy=47.3 lies outside the 64x32 image", ["cache"]),
    ("run-intrinsics-and-calib", "run", "run --input {imgs} --intrinsics 40 40 32 16 --calib {data}/sequences/00/calib.txt "
     "--out {out}", "--intrinsics and --calib", ["cache"]),
    ("run-intrinsics-on-kitti", "run", RUN + " --intrinsics 40 40 32 16", "brings its own calibration", ["cache"]),
    ("run-calib-principal-point", "run", "run --input {imgs} --calib {bad_calib} --out {out}",
     "bad_calib.txt: P0: principal point cx=-24", ["cache"]),
    ("run-config-intrinsics-length", "run", "run --input {imgs} --config {short_intrinsics_cfg} --out {out}",
     "exactly four numbers FX FY CX CY, got 3", ["cache"]),
    ("run-config-binary", "run", RUN + " --config {binary_cfg}", "a binary file, not a YAML config", ["cache"]),
    ("run-config-latin-1", "run", RUN + " --config {latin_cfg}", "line 1: not UTF-8 text", ["cache"]),
    ("baseline-config-binary", "baseline", BASELINE + " --config {binary_cfg}", "a binary file, not a YAML config", []),
    ("export-ply-config-latin-1", "export-ply", EXPORT + " --config {latin_cfg}", "not UTF-8 text", []),
    ("run-voxel-too-fine", "run", RUN + " --set cloud.voxel_size=1.0e-6", "cloud.voxel_size = 1e-06 m is too fine", ["cache"]),
    ("export-ply-max-width-1", "export-ply", EXPORT + " --max-width 1", "cloud.max_width = 1 shrinks them to 1x1", []),
    ("export-ply-voxel-too-fine", "export-ply", EXPORT + " --voxel 1e-6", "too fine", []),
    ("run-video-without-camera", "run", "run --input {video} --out {out}", "drive.avi: a video needs --intrinsics",
     ["cache", "frames"]),
    ("depth-predict-out-in-frames", "depth predict", "depth predict --ckpt {depth} --input {imgs} --out {imgs}/pred",
     "lies inside the input image folder", []),
    # 10. usage errors: one line and a hint
    ("usage-unknown-flag", "synth", SYNTH + " --bogus", "advo synth: error: unrecognized arguments: --bogus", []),
    ("usage-bad-int", "depth train", "depth train --out {out} --epochs abc", "advo depth train: error: argument --epochs", []),
    ("usage-missing-action", "vo train", "vo", "advo vo: error: the following arguments are required", []),
    ("usage-missing-value", "eval", "eval --gt", "(see 'advo eval --help')", []),
    ("usage-missing-required", "run", "run --out {out}", "advo run: error: the following arguments are required: --input", []),
    ("usage-bad-choice", "cache", CACHE + " --cams 5", "advo cache: error: argument --cams", []),
]


@pytest.mark.parametrize("case_id, command, template, expect, absent", CASES, ids=[c[0] for c in CASES])
def test_fault_gives_one_line_and_keeps_results(world, tmp_path, capsys, case_id, command, template, expect, absent):
    out, afile = _prepare(tmp_path, command)
    before = _snapshot(tmp_path)
    argv = template.format(out=out, afile=afile, **world).split()
    rc, err = _advo(capsys, argv)
    _check_one_line(rc, err, expect)
    after = _snapshot(tmp_path)
    assert {k: after.get(k) for k in before} == before  # every earlier result byte-identical
    for name in absent:
        assert not (out / name).exists(), f"{name}: work was done before the failure"


def test_worker_error_is_one_line_through_the_console_script(world, tmp_path):
    """The installed `advo`, a real DataLoader worker process, a truncated PNG: the original message only."""
    out = tmp_path / "run"
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "advo"), "-q", "depth", "train", "--data", str(world["truncated"]),
                           "--out", str(out), "--encoder", "lite", "--size", "64", "32", "--epochs", "1",
                           "--batch-size", "2", "--workers", "1", "--device", "cpu"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    png = world["truncated"] / "sequences" / "00" / "image_2" / "000002.png"
    assert proc.stderr == f"advo: error: {png}: cannot read image\n"
    assert not (out / "model.pt").exists()


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write into read-only folders")
def test_read_only_output_folder_is_refused_before_work(world, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, err = _advo(capsys, SYNTH.format(out=ro / "sub").split())
        _check_one_line(rc, err, "is not writable")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------------- the mechanisms
def test_output_checks(tmp_path):
    from advo.depth.errors import InputError
    from advo.pipeline.data.outputs import check_writable_dir, check_writable_file

    afile = tmp_path / "afile"
    afile.write_text("x")
    assert check_writable_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert check_writable_file(tmp_path / "new" / "x.json") == tmp_path / "new" / "x.json"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    for call, path, text in [(check_writable_dir, afile, "it is an existing file"),
                             (check_writable_dir, afile / "a" / "b", f"{afile} is a file"),
                             (check_writable_file, afile / "x.json", f"{afile} is an existing file"),
                             (check_writable_file, tmp_path, "it is a folder")]:
        with pytest.raises(InputError, match="cannot write") as info:
            call(path)
        assert str(info.value).startswith(f"{path}: ") and text in str(info.value)
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(InputError, match="dangling link"):
        check_writable_dir(tmp_path / "dangling")


@pytest.mark.parametrize("name", ["bogus", "tpu", "cuda", "cuda:7", "cpu:x"])
def test_resolve_device_refuses_devices_that_do_not_exist(name):
    from advo.depth.engine.device import resolve_device
    from advo.depth.errors import InputError

    if name == "cuda" and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    if name == "cuda:7" and torch.cuda.device_count() > 7:
        pytest.skip("eight CUDA devices here")
    with pytest.raises(InputError, match=f"device {name!r}"):
        resolve_device(name)


def test_range_checks_hold_for_library_users_too():
    from advo.depth.engine.ranges import check_value
    from advo.depth.errors import InputError
    from advo.pipeline.classical.config import ClassicalVOConfig, TrackerConfig
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.stages.demo import DemoConfig
    from advo.pipeline.stages.depth_eval import DepthEvalConfig
    from advo.pipeline.stages.depth_predict import DepthPredictConfig
    from advo.pipeline.stages.run import RunConfig
    from advo.vo.train import DataConfig, VOTrainConfig

    for make, text in [(lambda: CacheConfig(batch_size=0), "batch_size = 0"),
                       (lambda: CacheConfig(workers=-1), "workers = -1"),
                       (lambda: RunConfig(max_frames=0), "max_frames = 0"),
                       (lambda: DemoConfig(frames=1), "frames = 1"),
                       (lambda: DepthPredictConfig(batch_size=0), "batch_size = 0"),
                       (lambda: DepthEvalConfig(stride=0), "stride = 0"),
                       (lambda: DataConfig(num_workers=-2), "data.num_workers = -2"),
                       (lambda: VOTrainConfig(cpu_threads=-1), "cpu_threads = -1"),
                       (lambda: TrackerConfig(max_width=-1), "tracker.max_width = -1"),
                       (lambda: ClassicalVOConfig(baseline=float("nan")), "baseline = nan")]:
        with pytest.raises(InputError, match="must be a number") as info:
            make()
        assert str(info.value).startswith(text)
    for value in (None, 1, 2.5):
        check_value("k", value, ">=1")
    for value in (0, -1, float("nan"), float("inf"), True, "3"):
        with pytest.raises(InputError):
            check_value("k", value, ">=1")
    assert RunConfig().batch_size >= 1 and CacheConfig().workers >= 0  # the defaults pass


def test_cached_sequence_refuses_non_finite_frames_on_every_read_path(world):
    from advo.depth.errors import InputError
    from advo.pipeline.cache import DisparityCache

    seq = DisparityCache(world["nancache"]).sequence("00")
    good = DisparityCache(world["cache"]).sequence("00")
    assert np.isfinite(good[0:4]).all()
    np.testing.assert_array_equal(seq[[0, 1, 3]], good[[0, 1, 3]])  # the other frames still read
    for index in (2, -2, slice(1, 4), slice(None, None, 2), [3, 2], np.array([2])):
        with pytest.raises(InputError, match=r"image_2\.npy: frame 2 holds NaN"):
            seq[index]


def test_checkpoint_loaders_refuse_non_finite_weights(world):
    from advo.depth.errors import InputError
    from advo.depth.inference import DisparityPredictor
    from advo.vo.inference import PosePredictor

    with pytest.raises(InputError, match=f"{world['nan_depth']}: weights are not finite: .+ has 1 NaN"):
        DisparityPredictor.from_checkpoint(world["nan_depth"], device="cpu")
    with pytest.raises(InputError, match=f"{world['nan_vo']}: weights are not finite"):
        PosePredictor.from_checkpoint(world["nan_vo"], device="cpu")
    assert PosePredictor.from_checkpoint(world["vo"], device="cpu").input_kind == "disparity"


def test_sequence_refuses_a_frame_of_another_size(world):
    from advo.depth.errors import InputError
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(world["sizes"], "00")
    assert seq.image(1).shape == (32, 64, 3)
    with pytest.raises(InputError, match=r"000002\.png: frame is 48x24, the sequence's frames are 64x32"):
        seq.image(2)


def test_worker_exception_message_is_unwrapped():
    from advo.depth.errors import InputError

    class Faulty(torch.utils.data.Dataset):
        def __len__(self):
            return 2

        def __getitem__(self, i):
            raise InputError(f"frames/{i:06d}.png: cannot read image")

    with pytest.raises(InputError) as info:
        next(iter(torch.utils.data.DataLoader(Faulty(), num_workers=1)))
    assert "DataLoader worker process" in str(info.value)  # torch's wrapper, as the CLI receives it
    assert cli._one_line(info.value) == "frames/000000.png: cannot read image"
    assert cli._one_line(InputError("plain: message")) == "plain: message"


def test_os_failure_mid_run_is_one_line_with_status_1(tmp_path, capsys, monkeypatch):
    """Not pre-checkable (a full disk): one line naming the file, exit status 1, no traceback."""
    import errno

    import advo.pipeline.commands.synth_cmd as synth_cmd

    def full_disk(args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "out" / "000001.png"))

    monkeypatch.setattr(synth_cmd, "run", full_disk)
    rc, err = _advo(capsys, SYNTH.format(out=tmp_path / "out").split())
    assert rc == 1 and err == f"advo: error: {tmp_path / 'out' / '000001.png'}: {os.strerror(errno.ENOSPC)}\n"


# ------------------------------------------------------------------- issue 45: CLI behaviours beyond exit 2
def _console(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([str(REPO / ".venv" / "bin" / "advo"), "-q", *args], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_mapping(proc: subprocess.Popen, needle: str, timeout: float = 120.0) -> bool:
    """Poll the process's memory map until a library path containing ``needle`` is mapped (its import began)."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            if needle in Path(f"/proc/{proc.pid}/maps").read_text():
                return True
        except OSError:
            return False
        time.sleep(0.005)
    return False


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc to see the import of open3d")
def test_ctrl_c_during_the_import_of_open3d_is_one_line(world, tmp_path):
    import signal

    # with a mesh (Open3D's TSDF): a streamed cloud alone never imports Open3D
    proc = _console(["export-ply", "--data", str(world["data"]), "--seq", "00", "--exact-depth", "--poses", "gt",
                     "--mesh", "--out", str(tmp_path / "x.ply")], tmp_path)
    assert _wait_for_mapping(proc, "open3d"), proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err and "MemoryManager" not in err, err
    if proc.returncode == 130:  # else the import and the export had already finished (exit 0)
        assert err == "advo: interrupted\n", err
    else:
        assert proc.returncode == 0, err
    assert not list(tmp_path.glob(".x.ply.*"))  # no staging file left behind


def _sigint_disposition(pid: int) -> str | None:
    try:
        fields = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    except (OSError, ValueError):
        return None
    bit = 1 << (2 - 1)  # SIGINT's bit in the masks
    return "caught" if int(fields["SigCgt"], 16) & bit else "ignored" if int(fields["SigIgn"], 16) & bit else "default"


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to read the signal dispositions")
def test_ctrl_c_is_never_left_to_kill_the_process_once_the_console_script_has_started(world, tmp_path):
    """Python resets its SIGINT handler to the default action as it finalises; an interrupt in the extensions'
    exit code after that (Open3D's, torch's: a fraction of a second) killed the process by the signal with
    no message. Sampled every millisecond: once caught, SIGINT is never again left to its default action."""
    import time

    proc = _console(["export-ply", "--data", str(world["data"]), "--seq", "00", "--exact-depth", "--poses", "gt",
                     "--out", str(tmp_path / "x.ply")], tmp_path)
    seen = []
    while proc.poll() is None:
        state = _sigint_disposition(proc.pid)
        if state and (not seen or seen[-1] != state):
            seen.append(state)
        time.sleep(0.001)
    _, err = proc.communicate()
    assert proc.returncode == 0, err
    assert "caught" in seen and "default" not in seen[seen.index("caught"):], seen


@pytest.mark.parametrize("delay", [0.3, 0.4, 1.0])
def test_ctrl_c_at_any_moment_after_start_is_one_line(world, tmp_path, delay):
    import signal
    import time

    proc = _console(["export-ply", "--data", str(world["data"]), "--seq", "00", "--exact-depth", "--poses", "gt",
                     "--out", str(tmp_path / "x.ply")], tmp_path)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err and "Memory Statistics" not in out + err, (out, err)  # no extension's exit hooks
    assert proc.returncode in (0, 130) and (proc.returncode == 0 or err == "advo: interrupted\n"), (proc.returncode, err)


def test_an_empty_cloud_is_said_to_be_empty(world, tmp_path, capsys, caplog):
    import logging

    out = tmp_path / "x.ply"
    with caplog.at_level(logging.WARNING):
        rc, err = _advo(capsys, EXPORT.format(out=tmp_path, **world).split() + ["--max-depth", "0.6"])
    assert rc == 0, err
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "the cloud is empty: no pixel" in said and "could not write" not in said + err
    assert out.read_bytes().startswith(b"ply\n") and b"element vertex 0\n" in out.read_bytes()


def test_a_users_file_in_the_decoded_frames_survives_and_a_replaced_video_is_read_again(world, tmp_path, capsys):
    out = tmp_path / "pred"
    argv = f"depth predict --ckpt {world['depth']} --input {{video}} --out {out} --no-previews --device cpu".split()
    video = tmp_path / "drive.avi"
    shutil.copy(world["video"], video)
    rc, err = _advo(capsys, [a.format(video=video) for a in argv])
    assert rc == 0, err
    (out / "frames" / "mine.png").write_bytes(b"a user's picture")
    (out / "frames" / "notes.txt").write_text("mine\n")
    first = np.load(out / "disparity" / "000000.npy")
    frames = sorted(world["imgs"].glob("*.png"))[::-1]  # the same video reversed, at the same path
    img = cv2.imread(str(frames[0]))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (img.shape[1], img.shape[0]))
    for png in frames:
        writer.write(cv2.imread(str(png)))
    writer.release()
    rc, err = _advo(capsys, [a.format(video=video) for a in argv])
    assert rc == 0, err
    assert (out / "frames" / "mine.png").read_bytes() == b"a user's picture"
    assert (out / "frames" / "notes.txt").read_text() == "mine\n"
    np.testing.assert_array_equal(np.load(out / "disparity" / "000003.npy"), first)  # the old first frame is now last


def test_out_equal_to_the_input_folder_is_refused_and_the_frames_stay(world, tmp_path, capsys):
    folder = tmp_path / "frames"
    shutil.copytree(world["imgs"], folder)
    before = _snapshot(tmp_path)
    for argv in (f"run --input {folder} --intrinsics 40 40 32 16 --out {folder}",
                 f"depth predict --ckpt {world['depth']} --input {folder} --out {folder}"):
        rc, err = _advo(capsys, argv.split())
        _check_one_line(rc, err, f"{folder}: --out is the input image folder {folder}")
        assert _snapshot(tmp_path) == before
