"""The synthetic KITTI-format world: stereo sequences with exact depth along real or procedural drives.

    from advo.pipeline.synth import SynthConfig, main
    seq_dir = main(SynthConfig(out="data", seq="08", trajectory="../shared/kitti/poses/08.txt",
                               start=0, frames=100, size=(640, 192)))

writes ``data/sequences/08/{image_2,image_3,depth_2,depth_3}/000000.png ...``, ``calib.txt``,
``times.txt``, ``synth_config.yaml`` and ``data/poses/08.txt`` (see `advo.pipeline.synth.writer` for both
layouts) and returns the sequence folder.

Pieces: `families` (the scene family: what lines the road, in which ranges) and `camera` (its
height, pitch, focal length) -> `trajectory` (a KITTI file slice or a procedural drive) -> `path` (the
road centreline) -> `world` (layout, chunked triangle meshes: `street`, `buildings`, `props`,
`landscape`) + `textures`/`materials` (seeded world-fixed materials) -> `render` (Embree ray casting,
shading, z-depth) -> `appearance` (the camera's response) -> `writer` (KITTI layouts). Everything is
seeded from ``(seed, seq)``: the same configuration gives byte-identical files, whatever the worker count.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["SynthConfig", "main", "Session"]

PROCEDURAL_FRAMES = 200  # frames of a procedural drive when --frames is not given
AUTO_SINGLE = 40  # fewer frames than this render in-process (worker start-up would cost more)
SHADOW_SUN = 0.5  # with shadows on, the sun casts them when brighter than this (not under overcast skies)
# bumped when the same settings render another world, so stamped renders (tools/) are made again;
# 2: the road on a grade lies the camera's height below it, not a few cm lower (2026-12-24)
WORLD_REVISION = 2


@dataclass(frozen=True)
class SynthConfig:
    """What `advo synth` renders. ``trajectory`` (a KITTI pose file) or ``procedural`` selects the drive;
    ``start``/``frames`` take a slice (frames=None: to the end, or `PROCEDURAL_FRAMES`); ``size`` is (W, H);
    ``rebase`` writes poses relative to the first written frame; ``workers``: render processes
    (0 = automatic); ``frame_dt``: seconds between frames (times.txt and raw timestamps); ``family``:
    the scene family (`advo.pipeline.synth.families`); ``grey``: KITTI's grey cameras 0/1 instead of
    colour cameras 2/3; ``camera_*``/``focal_scale``: the camera (None: drawn by the family), written
    resolved to ``synth_config.yaml``."""

    out: str = "advo-synth"
    seq: str = "00"
    trajectory: str | None = None
    procedural: bool = False
    start: int = 0
    frames: int | None = None
    size: tuple[int, int] = (640, 192)
    seed: int = 0
    layout: str = "odometry"
    rebase: bool = False
    workers: int = 0
    frame_dt: float = 0.1
    streets: str = "drawn"  # street profile of the streets family (synth.street.STREETS): drawn per seed, or "narrow"
    overwrite: bool = False  # replace a sequence this root holds from other settings (else refused)
    family: str = "streets"  # scene family (synth.families.FAMILIES): streets, suburban, open-road, city
    grey: bool = False  # render grey cameras 0 and 1 (image_0/, image_1/) instead of colour cameras 2 and 3
    camera_height_m: float | None = None  # metres over the road (None: the family's draw; streets: KITTI's 1.65)
    camera_pitch_deg: float | None = None  # nose up positive (None: the family's draw; streets: 0)
    focal_scale: float | None = None  # fx, fy as a multiple of KITTI's (None: the family's draw; streets: 1)
    shadows: bool = False  # sun shadows (one more ray per sunlit pixel: slower); none under an overcast sky


def validate(conf: SynthConfig) -> SynthConfig:
    """Check ``conf``; returns it with ``seq`` normalised (two digits). Raises `InputError`."""
    if bool(conf.trajectory) == bool(conf.procedural):
        raise InputError("give exactly one of --trajectory FILE or --procedural")
    seq = str(conf.seq).strip()
    if not seq.isdigit() or int(seq) > 9999:
        raise InputError(f"--seq {conf.seq!r}: expected a sequence number 0..9999, e.g. 08")
    seq = f"{int(seq):02d}"
    try:
        W, H = (int(v) for v in conf.size)
    except (TypeError, ValueError):
        raise InputError(f"--size {conf.size!r}: expected WIDTHxHEIGHT") from None
    if not (16 <= W <= 8192 and 8 <= H <= 8192):
        raise InputError(f"--size {W}x{H}: width must be 16..8192 and height 8..8192 pixels")
    if conf.layout not in ("odometry", "raw"):
        raise InputError(f"--layout {conf.layout!r}: expected odometry or raw")
    from advo.pipeline.synth.families import FAMILIES
    from advo.pipeline.synth.street import STREETS

    if conf.streets not in STREETS:
        raise InputError(f"--streets {conf.streets!r}: expected one of {', '.join(STREETS)}")
    if conf.family not in FAMILIES:
        raise InputError(f"--family {conf.family!r}: expected one of {', '.join(FAMILIES)}")
    if conf.streets != "drawn" and conf.family != "streets":
        raise InputError(f"--streets {conf.streets}: a profile of the streets family, not of --family {conf.family}")
    for key, lo, hi in (("camera_height_m", 0.3, 5.0), ("camera_pitch_deg", -15.0, 15.0), ("focal_scale", 0.25, 4.0)):
        v = getattr(conf, key)
        if v is not None and not (isinstance(v, (int, float)) and lo <= v <= hi):
            raise InputError(f"{key} {v!r}: expected a number in [{lo}, {hi}]")
    if conf.start < 0:
        raise InputError(f"--start {conf.start}: must be >= 0")
    if conf.frames is not None and conf.frames < 1:
        raise InputError(f"--frames {conf.frames}: must be >= 1")
    if not conf.frame_dt > 0:
        raise InputError(f"frame_dt {conf.frame_dt}: must be > 0")
    if conf.workers < 0:
        raise InputError(f"--workers {conf.workers}: must be >= 0")
    if conf.trajectory and not Path(conf.trajectory).is_file():
        raise InputError(f"{conf.trajectory}: no such trajectory file")
    return with_camera(replace(conf, seq=seq, size=(W, H)))


def with_camera(conf: SynthConfig) -> SynthConfig:
    """``conf`` with the camera settings it leaves open drawn by its family (seeded by seed and seq)."""
    from advo.pipeline.synth.camera import draw_camera
    from advo.pipeline.synth.families import family, family_key

    key = [int(conf.seed), int(conf.seq), 40, family_key(conf.family)]
    cam = draw_camera(np.random.default_rng(key), family(conf.family).camera)
    pick = lambda given, drawn: float(drawn if given is None else given)  # noqa: E731
    return replace(conf, camera_height_m=pick(conf.camera_height_m, cam.height_m),
                   camera_pitch_deg=pick(conf.camera_pitch_deg, cam.pitch_deg),
                   focal_scale=pick(conf.focal_scale, cam.focal_scale))


def load_trajectory(conf: SynthConfig):
    """The drive of a validated ``conf``, its cameras tilted by ``camera_pitch_deg``."""
    from advo.pipeline.synth import trajectory as tr

    if conf.procedural:
        frames = conf.frames if conf.frames is not None else PROCEDURAL_FRAMES
        traj = tr.procedural(frames, conf.start, seed=conf.seed, seq=int(conf.seq), dt=conf.frame_dt,
                             rebase=conf.rebase)
    else:
        traj = tr.from_kitti_file(conf.trajectory, conf.start, conf.frames, rebase=conf.rebase)
    return tr.pitched(traj, conf.camera_pitch_deg or 0.0, rebase=conf.rebase)


def make_rig_of(conf: SynthConfig):
    from advo.pipeline.synth.calib import make_rig

    return make_rig(conf.layout, conf.size, conf.focal_scale or 1.0)


def cams_of(conf: SynthConfig) -> tuple[int, int]:
    """The cameras a configuration renders: grey 0 and 1, or colour 2 and 3."""
    return (0, 1) if conf.grey else (2, 3)


class Session:
    """Everything needed to render frames of one configuration (built identically in every worker)."""

    def __init__(self, conf: SynthConfig, traj=None, render_threads: int = 0, write_threads: int = 1):
        from advo.pipeline.synth.appearance import draw_appearance
        from advo.pipeline.synth.families import family, family_key
        from advo.pipeline.synth.materials import pick_designs
        from advo.pipeline.synth.path import RoadPath
        from advo.pipeline.synth.render import Renderer, draw_lighting
        from advo.pipeline.synth.textures import build_textures
        from advo.pipeline.synth.world import World
        from advo.pipeline.synth.writer import FrameWriter, make_layout

        self.conf = conf = with_camera(conf)
        self.traj = traj if traj is not None else load_trajectory(conf)
        key = [int(conf.seed), int(conf.seq)]
        self.key = key
        fam = family(conf.family)
        self.cams = cams_of(conf)
        self.rig = make_rig_of(conf)
        self.path = RoadPath(self.traj.source_poses, conf.camera_height_m)
        fk = family_key(fam.name)
        designs = pick_designs(np.random.default_rng(key + [41, fk]), fam.materials) if fam.materials else None
        self.textures = build_textures(key, designs=designs)
        self.world = World(self.path, key, self.textures, streets=conf.streets, family=fam)
        self.appearance = draw_appearance(np.random.default_rng(key + [42, fk]), fam.appearance, conf.size[0])
        light = draw_lighting(np.random.default_rng(key + [31]))
        shadows = conf.shadows and float(light.sun.max()) > SHADOW_SUN  # an overcast sky casts no sharp shadows
        self.renderer = Renderer(self.rig, self.textures, light, self.world.street.lines(), threads=render_threads,
                                 shadows=shadows)
        self.layout = make_layout(conf.layout, Path(conf.out), conf.seq, self.cams)
        self.writer = FrameWriter(self.layout, threads=write_threads)
        self._keys = None

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i`` of the selection -> (images (2,H,W,3) uint8 RGB, or (2,H,W) grey, and depth
        (2,H,W) float32) of the configuration's two cameras, through the drive's camera response."""
        from advo.pipeline.synth.appearance import apply, to_grey

        T = self.traj.poses[i]
        keys = self.world.active(T[:3, 3], float(self.path.frame_s[self.traj.first + i]))
        if keys != self._keys:
            self.renderer.set_scene(list(keys), self.world.meshes(keys))
            self._keys = keys
        rgb, depth = self.renderer.render(T, self.cams)
        if not self.appearance.neutral:  # noise seeded per frame: the same bytes whatever the worker split
            rgb = apply(rgb, self.appearance, np.random.default_rng(self.key + [43, self.traj.first + i]))
        return (to_grey(rgb) if self.conf.grey else rgb), depth

    def render_range(self, a: int, b: int, progress=None) -> int:
        for i in range(a, b):
            rgb, depth = self.render(i)
            self.writer.write(i, rgb, depth)
            if progress is not None:
                progress(1)
        return b - a

    def close(self) -> None:
        self.writer.close()


# ------------------------------------------------------------------------------------ worker pool
_SESSION: Session | None = None


def _worker_init(conf: SynthConfig) -> None:
    global _SESSION
    import cv2

    cv2.setNumThreads(1)  # the processes are the parallelism
    _SESSION = Session(conf, render_threads=1, write_threads=1)


def _worker_run(block: tuple[int, int]) -> int:
    n = _SESSION.render_range(*block)
    _SESSION.writer.close()  # every frame of the block is on disk when the block is reported
    from advo.pipeline.synth.writer import FrameWriter

    _SESSION.writer = FrameWriter(_SESSION.layout, threads=1)
    return n


def _blocks(n: int, workers: int) -> list[tuple[int, int]]:
    """Contiguous blocks, big enough that a worker rarely rebuilds a scene it could have kept."""
    size = int(np.clip(n // (4 * workers), 8, 64))
    return [(a, min(a + size, n)) for a in range(0, n, size)]


# Settings that change no byte of the output: a rerun may differ in them.
_NOT_OUTPUT = ("workers", "overwrite")


def _check_existing(layout, conf: SynthConfig) -> None:
    """Refuse to replace a sequence rendered with other settings, or one advo synth did not write (real
    KITTI frames, say), unless ``conf.overwrite``; the same settings again rewrite the same bytes."""
    from advo.depth.engine.config import load_yaml, to_dict

    folder, saved = layout.sequence_dir(), layout.config_path()
    if conf.overwrite or not folder.is_dir() or not any(folder.iterdir()):
        return
    if not saved.is_file():
        raise InputError(f"{folder}: holds a sequence advo synth did not write; use another --out or --seq")
    # a setting added since that render was at its default then (the camera: KITTI's)
    defaults = to_dict(SynthConfig()) | {"camera_height_m": 1.65, "camera_pitch_deg": 0.0, "focal_scale": 1.0}
    old, new = {k: v for k, v in defaults.items() if k not in ("out", "seq")} | load_yaml(saved), to_dict(conf)
    changed = sorted(k for k in set(old) | set(new) if k not in _NOT_OUTPUT and old.get(k) != new.get(k))
    if changed:
        shown = ", ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in changed[:3])
        raise InputError(f"{saved}: this sequence was synthesised with other settings ({shown}); "
                         "use another --out or --seq, or --overwrite to replace it")


def main(conf: SynthConfig) -> Path:
    """Render the sequence of ``conf``; returns the sequence folder. Bad input -> `InputError`."""
    from tqdm import tqdm

    from advo.depth.engine.config import save_config
    from advo.pipeline.synth.writer import make_layout

    conf = validate(conf)
    traj = load_trajectory(conf)
    conf = replace(conf, frames=len(traj))
    n = len(traj)
    layout = make_layout(conf.layout, Path(conf.out), conf.seq, cams_of(conf))
    rig = make_rig_of(conf)
    layout.check(rig)  # everything is validated before the first file is touched
    _check_existing(layout, conf)
    times = np.arange(n) * conf.frame_dt
    layout.prepare(rig, traj.lines, times, traj.poses)
    save_config(conf, layout.config_path())
    workers = conf.workers or (1 if n < AUTO_SINGLE else min(2, os.cpu_count() or 1))
    t0 = time.perf_counter()
    log.info("synth: %d frames %dx%d along %s -> %s (%d worker%s)", n, *conf.size, traj.source,
             layout.sequence_dir(), workers, "s" if workers > 1 else "")
    with tqdm(total=n, unit="frame", desc=f"synth {conf.seq}", disable=None) as bar:
        if workers == 1:
            session = Session(conf, traj=traj)
            try:
                session.render_range(0, n, progress=bar.update)
            finally:
                session.close()
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # no fork after open3d/OpenCV thread pools exist
            with ctx.Pool(workers, initializer=_worker_init, initargs=(conf,)) as pool:
                for done in pool.imap_unordered(_worker_run, _blocks(n, workers)):
                    bar.update(done)
    dt = time.perf_counter() - t0
    log.info("synth: %d stereo frames in %.1f s (%.1f frames/s)", n, dt, n / max(dt, 1e-9))
    return layout.sequence_dir()
