"""Stage one as a tool of its own: train, predict with and evaluate the disparity network.

- `train_main(DepthTrainStageConfig, out_dir, resume)`: stereo pairs from KITTI / the synthetic world
  (`pipeline.data.stereo_pairs`) -> `depth.train.train` -> ``out_dir/model.pt`` (+ checkpoints, history,
  ``config.yaml``).
- `predict_main(DepthPredictConfig)`: a sequence or image files -> per frame ``disparity/STEM.npy``
  (float32 PIXELS at the input resolution), ``preview/STEM.png`` (coloured) and, when the
  calibration is known, ``depth/STEM.npy`` (float32 metres, depth = fx * baseline / disparity).
- `eval_main(DepthEvalConfig)`: Eigen/Godard depth metrics against the synthetic world's exact depth,
  projected KITTI velodyne scans or KITTI 2015 disparities -> ``metrics.json``.

Baseline of depth = fx * baseline / disparity: `depth.rig.choose_baseline`: ``baseline`` when given, else
the training rig's (stored in the checkpoint: the network's disparities are those that rig would see),
else the input's calib (the camera and its stereo partner, `depth.rig.stereo_partner`).
"""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from depth.engine.atomic import atomic_open, atomic_write_text
from depth.engine.config import load_yaml, save_config, to_dict
from depth.engine.ranges import check_ranges
from depth.metrics import GODARD_EIGEN_K, METRIC_NAMES, evaluate_depth, mean_metrics
from depth.rig import choose_baseline, disparity_to_depth, training_rig
from depth.train import DepthTrainConfig
from pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, rig_meta
from depth.errors import InputError
from pipeline.data.calib import read_odometry_calib
from pipeline.data.kitti import IMAGE_EXTS, open_sequence, sequence_names

log = logging.getLogger(__name__)

NOT_COMPARABLE = ("synthetic-world numbers are NOT comparable with Godard et al.'s KITTI Eigen-split result "
                  "(K-only, 80 m cap, Garg crop: abs rel 0.148, sq rel 1.344, RMSE 5.927, RMSE log 0.247, d<1.25 0.803)")


# ------------------------------------------------------------------------------------------- training
@dataclass(frozen=True)
class DepthTrainStageConfig:
    data: StereoDataConfig = field(default_factory=StereoDataConfig)
    train: DepthTrainConfig = field(default_factory=DepthTrainConfig)


def is_main_process() -> bool:
    return int(os.environ.get("RANK", 0)) == 0


def train_main(conf: DepthTrainStageConfig, out_dir: str | Path, resume: bool = False) -> Path:
    """Train the network on ``conf.data``; returns ``out_dir/model.pt``. Refuses to overwrite a run."""
    from depth.engine import distributed
    from depth.engine.device import resolve_device
    from depth.engine.precision import resolve_precision
    from depth.train import train

    # The saved config records the precision that runs (auto -> bf16 here), so a resume keeps it.
    precision = resolve_precision(conf.train.precision, resolve_device(conf.train.device), conf.train.channels_last)
    conf = replace(conf, train=replace(conf.train, precision=precision.name))
    out_dir = Path(out_dir)
    if not resume and (out_dir / "checkpoints" / "last.pt").exists():
        raise InputError(f"{out_dir}: already holds a training run (use --resume to continue it, or another --out)")
    dataset = StereoPairDataset.from_config(conf.data, (conf.train.width, conf.train.height))
    if len(dataset) == 0:
        raise InputError(f"{conf.data.root}: no stereo pairs selected")
    meta = rig_meta(dataset.sequences, conf.data.cams) | {"sequences": [s.name for s in dataset.sequences]}
    saved = out_dir / "config.yaml"
    if resume and saved.is_file():
        if load_yaml(saved) != to_dict(conf):  # data and training config alike; never rewrite the run's config
            raise InputError(f"{saved}: resuming with another config than the run's own; drop the changed flags")
    elif is_main_process():
        save_config(conf, saved)
    try:
        return train(conf.train, dataset, out_dir, resume=resume, meta=meta)
    finally:
        distributed.shutdown()


# ------------------------------------------------------------------------------------------ inference
@dataclass(frozen=True)
class DepthPredictConfig:
    ckpt: str = ""
    input: str = ""  # a KITTI sequence / raw drive folder, an odometry root (+ seq), a folder of images or one image
    out: str = ""
    seq: str | None = None  # sequence name under an odometry / raw root
    cam: int | None = None  # camera of a sequence; default 2, or 0 where only the grey cameras exist
    calib: str | None = None  # KITTI calib.txt for plain images (needed for depth/)
    baseline: float | None = None  # metres; see the module docstring
    batch_size: int = 4
    post_process: bool = True
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision); saved resolved
    max_frames: int | None = None
    previews: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, {"batch_size": ">=1", "max_frames": ">=1", "baseline": ">0"})


@dataclass
class FrameSource:
    """Frames to predict: names, a loader, and (fx / W, baseline) where a calibration is known."""

    names: list[str]
    load: callable  # index -> (H, W, 3) uint8 RGB
    fx_over_width: float | None
    baseline_m: float | None
    description: str


def open_frames(conf: DepthPredictConfig) -> FrameSource:
    """Resolve ``conf.input`` (see `DepthPredictConfig`) without writing anything."""
    import cv2

    path = Path(conf.input)
    if not conf.input or not path.exists():
        raise InputError(f"{conf.input or '--input'}: no such file or directory")
    files: list[Path] = []
    if path.is_file():
        if path.suffix.lower() not in IMAGE_EXTS:
            raise InputError(f"{path}: not an image ({', '.join(IMAGE_EXTS)}) nor a sequence folder")
        files = [path]
    elif not (path / "calib.txt").exists() and conf.seq is None:
        files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXTS)
    if files:
        files = files[: conf.max_frames]
        fx_w = baseline = None
        if conf.calib:
            first = cv2.imread(str(files[0]))
            if first is None:
                raise InputError(f"{files[0]}: cannot read image")
            size = (first.shape[1], first.shape[0])
            calib = read_odometry_calib(conf.calib, {c: size for c in range(4)})
            fx_w, baseline = calib.fx_over_width(2), calib.stereo_baseline(2)

        def load_file(i: int) -> np.ndarray:
            image = cv2.imread(str(files[i]), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError(f"{files[i]}: cannot read image")
            return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

        return FrameSource([f.stem for f in files], load_file, fx_w, baseline, f"{len(files)} image(s) in {path}")
    seq = open_sequence(path, conf.seq)
    cam = seq.camera(conf.cam)
    if not seq.has_camera(cam):
        raise InputError(f"{seq.path}: no images for camera {cam}")
    count = len(seq) if conf.max_frames is None else min(len(seq), conf.max_frames)
    names = [seq.image_path(i, cam).stem for i in range(count)]
    fx_w = seq.calib.fx_over_width(cam)
    return FrameSource(names, lambda i: seq.image(i, cam), fx_w, seq.calib.stereo_baseline(cam),
                       f"sequence {seq.name} camera {cam} ({count} frames)")


def predict_batches(predictor, load, count: int, batch_size: int) -> Iterator[tuple[int, list[np.ndarray], np.ndarray]]:
    """Yield (first index, images, disparity fraction at each image's size (B, H, W)) per batch."""
    import torch
    import torch.nn.functional as F

    for start in range(0, count, batch_size):
        images = [load(i) for i in range(start, min(start + batch_size, count))]
        shapes = {im.shape for im in images}
        if len(shapes) > 1:
            raise InputError(f"frames {start}..{start + len(images) - 1} differ in size {sorted(shapes)}: predict them separately")
        batch = torch.from_numpy(np.stack(images).transpose(0, 3, 1, 2).copy()).float().div_(255.0)
        disp = predictor.predict(batch)
        height, width = images[0].shape[:2]
        disp = F.interpolate(disp, size=(height, width), mode="bilinear", align_corners=False)
        yield start, images, disp[:, 0].cpu().numpy()


def colourise(disp: np.ndarray) -> np.ndarray:
    """(H, W) disparity -> (H, W, 3) uint8 RGB, magma scaled to the 95th percentile (as Monodepth's previews)."""
    from matplotlib import colormaps

    vmax = float(np.percentile(disp, 95)) or 1.0
    return (colormaps["magma"](np.clip(disp / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)


def save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_open(path, "wb") as handle:
        np.save(handle, array)


def save_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    with atomic_open(path, "wb") as handle:
        handle.write(data.tobytes())


def predict_main(conf: DepthPredictConfig) -> Path:
    """Write disparity (pixels), previews and depth for every frame; returns the output folder."""
    from tqdm import tqdm

    from depth.inference import DisparityPredictor

    if not conf.out:
        raise InputError("--out: no output folder given")
    predictor = DisparityPredictor.from_checkpoint(conf.ckpt, device=conf.device, post_process=conf.post_process,
                                                   precision=conf.precision)
    conf = replace(conf, precision=predictor.precision.name)  # the config saved below records what ran
    frames = open_frames(conf)
    baseline, baseline_source = choose_baseline(conf.baseline, training_rig(predictor.meta), frames.baseline_m)
    out = Path(conf.out)
    stats = []
    with tqdm(total=len(frames.names), desc="depth predict", disable=None) as bar:
        for start, images, disp_frac in predict_batches(predictor, frames.load, len(frames.names), conf.batch_size):
            for k, frac in enumerate(disp_frac):
                name = frames.names[start + k]
                disp_px = (frac * frac.shape[1]).astype(np.float32)
                save_npy(out / "disparity" / f"{name}.npy", disp_px)
                if conf.previews:
                    save_png(out / "preview" / f"{name}.png", colourise(disp_px))
                if frames.fx_over_width is not None and baseline is not None:
                    save_npy(out / "depth" / f"{name}.npy", disparity_to_depth(frac, frames.fx_over_width, baseline, invalid=np.inf))
                stats.append((float(disp_px.min()), float(np.median(disp_px)), float(disp_px.max())))
            bar.update(len(images))
    summary = {"input": frames.description, "frames": len(stats), "checkpoint": str(conf.ckpt),
               "network_input_size": list(predictor.input_size), "disparity_units": "pixels at input resolution",
               "disparity_px": {"min": min(s[0] for s in stats), "median": float(np.median([s[1] for s in stats])),
                                "max": max(s[2] for s in stats)},
               "depth": None if baseline is None or frames.fx_over_width is None else
               {"fx_over_width": frames.fx_over_width, "baseline_m": baseline, "baseline_from": baseline_source}}
    save_config(conf, out / "config.yaml")  # last, with the summary: a failed run rewrites neither
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    log.info("wrote %d disparity maps to %s (disparity %.1f..%.1f px)", len(stats), out,
             summary["disparity_px"]["min"], summary["disparity_px"]["max"])
    return out


# ----------------------------------------------------------------------------------------- evaluation
GT_SOURCES = ("auto", "synthetic", "velodyne", "kitti2015")


@dataclass(frozen=True)
class DepthEvalConfig:
    ckpt: str = ""
    data: str = ""  # synthetic world / KITTI odometry or raw root, a sequence folder, or a KITTI 2015 folder
    sequences: tuple[str, ...] = ()  # empty: the one sequence at data, or every one under it
    gt: str = "auto"  # auto | synthetic | velodyne | kitti2015
    cam: int = 2
    stride: int = 1
    max_frames: int | None = None  # per sequence
    caps: tuple[float, ...] = (80.0, 50.0)  # max depth of the evaluated ground truth, metres
    min_depth: float = 1e-3
    garg_crop: bool = False
    median_scaling: bool = False  # off: stereo training gives metric depth
    post_process: bool = True
    baseline: float | None = None
    batch_size: int = 4
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision); saved resolved
    out: str | None = None  # folder for metrics.json (+ config.yaml)

    def __post_init__(self) -> None:
        if self.gt not in GT_SOURCES:
            raise InputError(f"gt: unknown ground truth {self.gt!r} (choose from {', '.join(GT_SOURCES)})")
        if not self.caps or any(c <= self.min_depth for c in self.caps):
            raise InputError(f"caps: need max depths above min_depth {self.min_depth}, got {list(self.caps)}")
        check_ranges(self, {"stride": ">=1", "max_frames": ">=1", "batch_size": ">=1", "baseline": ">0"})


@dataclass
class EvalSet:
    """One evaluated image set: frame loader, ground-truth loader, (fx / W, baseline) of its rig."""

    name: str
    gt_source: str
    count: int
    image: callable
    depth: callable
    fx_over_width: float
    baseline_m: float


def eval_sets(conf: DepthEvalConfig) -> list[EvalSet]:
    """Resolve ``conf.data`` into image sets with ground truth (InputError when none is available)."""
    from pipeline.data.depth_gt import KITTI2015_BASELINE, kitti2015_depth, kitti2015_frames, velodyne_depth

    root = Path(conf.data)
    if not conf.data or not root.exists():
        raise InputError(f"{conf.data or '--data'}: no such file or directory")
    is_2015 = (root / "training" / "disp_occ_0").is_dir() or (root / "disp_occ_0").is_dir()
    if conf.gt == "kitti2015" or (conf.gt == "auto" and is_2015):
        pairs = kitti2015_frames(root)[: conf.max_frames]
        _, fx_w = kitti2015_depth(pairs[0][1])
        return [EvalSet("kitti2015", "kitti2015", len(pairs), lambda i: _read_rgb(pairs[i][0]),
                        lambda i: kitti2015_depth(pairs[i][1])[0], fx_w, KITTI2015_BASELINE)]
    names = list(conf.sequences)
    if not names:
        try:
            seqs = [open_sequence(root)]
        except InputError:
            names = sequence_names(root)
            if not names:
                raise
            seqs = [open_sequence(root, n) for n in names]
    else:
        seqs = [open_sequence(root, n) for n in names]
    sets = []
    for seq in seqs:
        if not seq.has_camera(conf.cam):
            raise InputError(f"{seq.path}: no images for camera {conf.cam}")
        frames = list(range(0, len(seq), conf.stride))[: conf.max_frames]
        source = conf.gt
        if source == "auto":
            if seq.depth(0, conf.cam) is not None:
                source = "synthetic"
            elif (Path(seq.path) / "velodyne_points" / "data").is_dir():
                source = "velodyne"
            else:
                raise InputError(f"{seq.path}: no ground truth (no depth_{conf.cam}/ folder of the synthetic world, no velodyne_points/)")
        if source == "synthetic":
            def gt(i, seq=seq, frames=frames):
                depth = seq.depth(frames[i], conf.cam)
                if depth is None:
                    raise InputError(f"{seq.path}: frame {frames[i]} has no depth file for camera {conf.cam}")
                return depth
        else:
            def gt(i, seq=seq, frames=frames):
                return velodyne_depth(seq, frames[i], conf.cam)
        sets.append(EvalSet(seq.name, source, len(frames), lambda i, seq=seq, frames=frames: seq.image(frames[i], conf.cam), gt,
                            seq.calib.fx_over_width(conf.cam), seq.calib.stereo_baseline(conf.cam)))
    return sets


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"{path}: cannot read image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def evaluate_set(predictor, s: EvalSet, conf: DepthEvalConfig, baseline: float | None) -> dict[float, list[dict]]:
    """Per-image metrics of one set for every cap; images without valid ground truth are skipped."""
    from tqdm import tqdm

    per_cap: dict[float, list[dict]] = {cap: [] for cap in conf.caps}
    b = baseline if baseline is not None else s.baseline_m
    for start, _, disp_frac in tqdm(predict_batches(predictor, s.image, s.count, conf.batch_size),
                                    total=-(-s.count // conf.batch_size), desc=f"eval {s.name}", disable=None):
        for k, frac in enumerate(disp_frac):
            gt = s.depth(start + k)
            if gt.shape != frac.shape:
                raise InputError(f"{s.name} frame {start + k}: ground truth {gt.shape} and image {frac.shape} differ in size")
            pred = disparity_to_depth(frac, s.fx_over_width, b, invalid=np.inf)
            for cap in conf.caps:
                m = evaluate_depth(gt, pred, cap, conf.min_depth, conf.garg_crop, conf.median_scaling)
                if m is not None:
                    per_cap[cap].append(m)
    return per_cap


def eval_main(conf: DepthEvalConfig) -> dict:
    """Evaluate and return {"caps": {"80": metrics, ...}, "sequences": {...}, ...}; writes metrics.json if ``out``."""
    from depth.inference import DisparityPredictor

    predictor = DisparityPredictor.from_checkpoint(conf.ckpt, device=conf.device, post_process=conf.post_process,
                                                   precision=conf.precision)
    conf = replace(conf, precision=predictor.precision.name)  # the config saved below records what ran
    sets = eval_sets(conf)
    baseline, baseline_source = choose_baseline(conf.baseline, training_rig(predictor.meta), None)
    pooled: dict[float, list[dict]] = {cap: [] for cap in conf.caps}
    per_set = {}
    for s in sets:
        result = evaluate_set(predictor, s, conf, baseline)
        per_set[s.name] = {f"{cap:g}": mean_metrics(v) if v else None for cap, v in result.items()}
        for cap, v in result.items():
            pooled[cap] += v
    if not any(pooled.values()):
        raise InputError(f"{conf.data}: no frame with valid ground truth under the caps {list(conf.caps)}")
    report = {
        "caps": {f"{cap:g}": mean_metrics(v) for cap, v in pooled.items() if v},
        "frames": {f"{cap:g}": len(v) for cap, v in pooled.items()},
        "sequences": per_set, "ground_truth": sorted({s.gt_source for s in sets}),
        "garg_crop": conf.garg_crop, "median_scaling": conf.median_scaling, "post_process": conf.post_process,
        "baseline_m": baseline if baseline is not None else "per data set", "baseline_from": baseline_source if baseline is not None else "data calibration",
        "anchor_godard_eigen_k_80m_garg": GODARD_EIGEN_K,
        "note": NOT_COMPARABLE if "synthetic" in {s.gt_source for s in sets} else "anchor is Godard's Eigen-split result; compare only on the same split and protocol",
        "metric_names": list(METRIC_NAMES),
    }
    if conf.out:
        out = Path(conf.out)
        save_config(conf, out / "config.yaml")
        atomic_write_text(out / "metrics.json", json.dumps(report, indent=2) + "\n")
    return report


def format_report(report: dict) -> str:
    """A small text table of the pooled metrics per cap, with the comparability note."""
    head = "cap    " + "  ".join(f"{n:>8}" for n in METRIC_NAMES)
    rows = [head] + [f"{cap + ' m':<7}" + "  ".join(f"{m[n]:8.4f}" for n in METRIC_NAMES) for cap, m in report["caps"].items()]
    rows.append(f"({', '.join(f'{c} m: {n} frames' for c, n in report['frames'].items())}; ground truth: {', '.join(report['ground_truth'])}; "
                f"garg crop {'on' if report['garg_crop'] else 'off'}, median scaling {'on' if report['median_scaling'] else 'off'})")
    rows.append("note: " + report["note"])
    return "\n".join(rows)
