"""``advo export-ply``: ``cloud.ply`` from artifacts on disk: a KITTI-layout sequence, a depth source, a trajectory.

    conf = ExportConfig(data="data/synth", seq="09", poses="gt", exact_depth=True, out="out/cloud.ply")
    main(conf)  # -> Path("out/cloud.ply"); its resolved config goes to out/cloud.yaml

Depth sources (exactly one): a disparity cache written by ``advo cache`` (``cache``), a depth checkpoint
run on the fly (``checkpoint``), or the synthetic world's exact depth (``exact_depth``: ``depth_2/``).
Trajectory: a KITTI pose file (12 values per line, one line per frame, or the indexed 13-value form,
whose missing frames are skipped), or ``"gt"`` for the sequence's own ground truth.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from advo.pipeline.cloud.config import CloudConfig
from advo.depth.errors import InputError
from advo.pipeline.data.kitti import CameraImages

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportConfig:
    data: str = ""  # KITTI root (odometry or raw layout) or a sequence folder; the synthetic world too
    seq: str | None = None  # sequence name under data (None: data is the sequence, or holds only one)
    poses: str = ""  # trajectory file (KITTI 12 / indexed 13 columns) or "gt"
    cache: str | None = None  # disparity cache folder (advo cache --out, or the disp-... folder in it)
    checkpoint: str | None = None  # depth checkpoint, run on the frames used
    exact_depth: bool = False  # the synthetic world's exact depth (depth_<cam>/)
    cam: int | None = None  # camera of the images (None: 2 when present, else 0)
    baseline: float | None = None  # metres the disparities encode (None: the training rig's, else the calib's pair; depth.rig)
    device: str = "auto"  # for --checkpoint
    out: str = "cloud.ply"
    cloud: CloudConfig = field(default_factory=CloudConfig)


class _ExactDepth(CameraImages):
    def __getitem__(self, i: int) -> np.ndarray:
        depth = self.seq.depth(i, self.cam)
        if depth is None:
            raise InputError(f"{self.seq.path}: no exact depth for frame {i} of camera {self.cam} (depth_{self.cam}/); "
                             "--exact-depth needs the synthetic world")
        return depth


def load_trajectory(spec: str, seq) -> tuple[np.ndarray, list[int]]:
    """``spec`` (a file or "gt") -> (poses (N, 4, 4) T_w_cam0 with NaN rows for frames it lacks,
    frame indices it has). N = len(seq); a 12-column file must have exactly one row per frame."""
    from advo.vo.pose_io import read_poses

    n = len(seq)
    if not spec:
        raise InputError("no trajectory given: pass a pose file (KITTI 12-column) or 'gt' for the ground truth")
    if spec == "gt":
        if seq.poses is None:
            raise InputError(f"{seq.path}: sequence {seq.name} has no ground-truth poses; pass a trajectory file")
        return np.asarray(seq.poses, dtype=np.float64), list(range(n))
    frames, poses = read_poses(spec)
    if frames is None:
        if len(poses) != n:
            raise InputError(f"{spec}: {len(poses)} poses but sequence {seq.name} has {n} frames")
        return poses, list(range(n))
    if frames[-1] >= n:
        raise InputError(f"{spec}: frame index {frames[-1]} beyond sequence {seq.name} ({n} frames)")
    full = np.full((n, 4, 4), np.nan)
    full[frames] = poses
    return full, [int(f) for f in frames]


def _intrinsics(seq, cam: int) -> np.ndarray:
    """K of camera ``cam`` at the size of its image files."""
    from advo.depth.rig import scale_intrinsics

    calib = seq.calib
    K = calib.K(cam)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"{calib.source or seq.path}: camera {cam} has no valid intrinsics (P{cam})")
    H, W = seq.image(0, cam).shape[:2]
    size = calib.image_size(cam)
    return K if size == (W, H) else scale_intrinsics(K, size, (W, H))


def resolve_inputs(conf: ExportConfig):
    """Open everything `main` needs, failing early with one-line InputErrors. Returns a dict of
    build_cloud keyword arguments plus ``frames`` and ``seq``."""
    from advo.pipeline.data.kitti import open_sequence

    sources = [conf.cache is not None, conf.checkpoint is not None, bool(conf.exact_depth)]
    if sum(sources) != 1:
        raise InputError("give exactly one depth source: --cache DIR, --checkpoint CKPT or --exact-depth")
    if not conf.data:
        raise InputError("no --data given (a KITTI root or sequence folder)")
    seq = open_sequence(conf.data, conf.seq)
    if len(seq) == 0:
        raise InputError(f"{seq.path}: no frames")
    cam = seq.camera(conf.cam)
    poses, have = load_trajectory(conf.poses, seq)
    stride = conf.cloud.stride
    frames = [i for i in have if i % stride == 0] or have[:1]
    K = _intrinsics(seq, cam)
    kwargs = dict(images=CameraImages(seq, cam), poses=poses, K=K, T_cam_cam0=seq.calib.T_cam_cam0(cam))
    if conf.exact_depth:
        kwargs["depths"] = _ExactDepth(seq, cam)
    else:
        if conf.cache is not None:
            from advo.pipeline.cache import DisparityCache

            source = DisparityCache(conf.cache)
            disp = source.sequence(seq.name, cam)
        else:
            from advo.pipeline.sources.live import LiveDisparity, LiveSequence

            source = LiveDisparity(conf.checkpoint, conf.data, cam=cam, device=conf.device)
            disp = LiveSequence(source, seq, cam)
        kwargs["baseline"], _ = seq.calib.disparity_baseline(cam, conf.baseline, source.training_rig,
                                                             str(conf.cache or conf.checkpoint))
        if len(disp) != len(seq):
            raise InputError(f"{conf.cache or conf.checkpoint}: {len(disp)} disparity maps but sequence {seq.name} has {len(seq)} frames")
        kwargs["disparities"] = disp
    return seq, frames, kwargs


def _depth_size(kwargs: dict) -> tuple[int, int]:
    """(w, h) of the depth maps `build_cloud` will read: a disparity source's shape, or the images' (exact depth)."""
    maps = kwargs.get("disparities")
    if maps is not None and hasattr(maps, "shape"):
        h, w = maps.shape
        return w, h
    h, w = kwargs["images"][0].shape[:2]
    return w, h


def main(conf: ExportConfig) -> Path:
    """Write the cloud (and ``<stem>_mesh.ply`` with ``cloud.mesh``) and ``<stem>.yaml``; returns the PLY path."""
    from advo.depth.engine.config import save_config
    from advo.pipeline.cloud.build import build_cloud, write_cloud

    conf.cloud.check()
    out = Path(conf.out)
    if out.suffix.lower() != ".ply":
        raise InputError(f"{out}: the output must be a .ply file")
    seq, frames, kwargs = resolve_inputs(conf)
    conf.cloud.check_input(_depth_size(kwargs))  # settings that cannot work on these maps: before any frame is read
    log.info("cloud of %s: %d of %d frames, camera %s", seq.name, len(frames), len(seq), conf.cam if conf.cam is not None else "auto")
    result = build_cloud(conf=conf.cloud, frames=frames, materialise=False, **kwargs)  # streamed into the file
    write_cloud(result, out)
    save_config(conf, out.with_suffix(".yaml"))
    log.info("wrote %s (%d points)", out, result.stats["points"])
    return out
