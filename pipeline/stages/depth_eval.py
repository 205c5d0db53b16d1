"""``advo depth eval``: Eigen/Godard depth metrics of the disparity network.

`main(DepthEvalConfig) -> OUT/metrics.json`: against the synthetic world's exact depth, projected KITTI
velodyne scans or KITTI 2015 disparities (`advo.pipeline.data.depth_gt`); `evaluate` returns the same report
(and writes it only with ``out``: ``advo depth eval`` without ``--out`` prints it).
Depth = (fx / W) * baseline / disparity with the baseline of `advo.depth.rig.choose_baseline` (``baseline``,
else the checkpoint's training rig, else each data set's own calibration).
Beside the capped metrics, abs rel by distance band (``bands``: edges in metres, default 0-10, 10-20, 20-40,
40-80 m; `advo.depth.metrics.abs_rel_by_band`, pooled over pixels) for every set and for all of them together.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.engine.config import save_config
from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.depth.metrics import (DEPTH_BANDS, GODARD_EIGEN_K, METRIC_NAMES, abs_rel_by_band, band_names, evaluate_depth,
                                mean_metrics, pool_bands, valid_pairs)
from advo.depth.rig import choose_baseline, disparity_to_depth, training_rig
from advo.pipeline.data.kitti import open_sequence, sequence_names
from advo.pipeline.stages.depth_predict import predict_batches

NOT_COMPARABLE = ("synthetic-world numbers are NOT comparable with Godard et al.'s KITTI Eigen-split result "
                  "(K-only, 80 m cap, Garg crop: abs rel 0.148, sq rel 1.344, RMSE 5.927, RMSE log 0.247, d<1.25 0.803)")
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
    bands: tuple[float, ...] = DEPTH_BANDS  # edges of the abs-rel distance bands, metres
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
        try:
            band_names(self.bands)
        except ValueError as err:
            raise InputError(f"bands: {err}") from None
        if self.bands[0] < 0:
            raise InputError(f"bands: edges must not be negative, got {list(self.bands)}")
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
    from advo.pipeline.data.depth_gt import KITTI2015_BASELINE, kitti2015_depth, kitti2015_frames, velodyne_depth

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


def evaluate_set(predictor, s: EvalSet, conf: DepthEvalConfig, baseline: float | None) -> tuple[dict[float, list[dict]], list[dict]]:
    """Per-image metrics of one set for every cap, and per-image `abs_rel_by_band` results; images without
    valid ground truth are skipped."""
    from tqdm import tqdm

    per_cap: dict[float, list[dict]] = {cap: [] for cap in conf.caps}
    bands: list[dict] = []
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
            pairs = valid_pairs(gt, pred, conf.bands[-1], max(conf.min_depth, conf.bands[0]), conf.garg_crop, conf.median_scaling)
            if pairs is not None:
                bands.append(abs_rel_by_band(*pairs, conf.bands))
    return per_cap, bands


def main(conf: DepthEvalConfig) -> Path:
    """The stage: `evaluate` into ``conf.out`` (required); returns ``OUT/metrics.json`` (the report; ``json.load`` reads it back)."""
    if not conf.out:
        raise InputError("depth eval: no output folder (out) for metrics.json; evaluate(conf) returns the report")
    evaluate(conf)
    return Path(conf.out) / "metrics.json"


def evaluate(conf: DepthEvalConfig) -> dict:
    """Evaluate and return {"caps": {"80": metrics, ...}, "sequences": {...}, ...}; with ``out`` also writes
    ``OUT/metrics.json`` (this report) and ``OUT/config.yaml``."""
    from advo.depth.inference import DisparityPredictor
    from advo.pipeline.cache.calibration import quantize_on_checkpoint_ranges

    predictor = DisparityPredictor.from_checkpoint(conf.ckpt, device=conf.device, post_process=conf.post_process,
                                                   precision=conf.precision)
    quantize_on_checkpoint_ranges(predictor)  # int8: the converted net from the user's store, not traced again
    conf = replace(conf, precision=predictor.precision.name)  # the config saved below records what ran
    sets = eval_sets(conf)
    baseline, baseline_source = choose_baseline(conf.baseline, training_rig(predictor.meta), None)
    pooled: dict[float, list[dict]] = {cap: [] for cap in conf.caps}
    pooled_bands: list[dict] = []
    per_set, per_set_bands = {}, {}
    for s in sets:
        result, bands = evaluate_set(predictor, s, conf, baseline)
        per_set[s.name] = {f"{cap:g}": mean_metrics(v) if v else None for cap, v in result.items()}
        per_set_bands[s.name] = pool_bands(bands) if bands else None
        pooled_bands += bands
        for cap, v in result.items():
            pooled[cap] += v
    if not any(pooled.values()):
        raise InputError(f"{conf.data}: no frame with valid ground truth under the caps {list(conf.caps)}")
    report = {
        "caps": {f"{cap:g}": mean_metrics(v) for cap, v in pooled.items() if v},
        "frames": {f"{cap:g}": len(v) for cap, v in pooled.items()},
        "sequences": per_set, "bands": pool_bands(pooled_bands) if pooled_bands else None,
        "sequence_bands": per_set_bands, "ground_truth": sorted({s.gt_source for s in sets}),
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
    if report.get("bands"):
        rows.append("abs rel by band: " + ", ".join(f"{name} m {'-' if b['abs_rel'] is None else format(b['abs_rel'], '.4f')}"
                                                    for name, b in report["bands"].items()))
    rows.append(f"({', '.join(f'{c} m: {n} frames' for c, n in report['frames'].items())}; ground truth: {', '.join(report['ground_truth'])}; "
                f"garg crop {'on' if report['garg_crop'] else 'off'}, median scaling {'on' if report['median_scaling'] else 'off'})")
    rows.append("note: " + report["note"])
    return "\n".join(rows)
