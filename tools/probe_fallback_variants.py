#!/usr/bin/env python3
"""`advo run`'s classical fallback under other settings, offline: the devkit errors of finished runs' drives with
the fallback's settings (`RotationFallbackConfig`) changed, through the run's own code path.

    .venv/bin/python tools/probe_fallback_variants.py --world bench-out/shipped/world-val \\
        --runs bench-out/shipped/val-lenblend/runs --seqs 40,41,42,43 \\
        --variant no-length-blend:length_blend=0 --variant direction:translation=direction,length_blend=0

RUNS/NAME holds a finished `advo run` of drive NAME of WORLD (e.g. bench_shipped's WORK/LABEL/runs): its disparity
cache, run_config.yaml (the VO checkpoint, precision and fallback settings) and summary.json (the metric baseline).
Per drive, AD-VO reads the cached disparity once and the classical tracker reads every frame once; then each
variant is `advo.pipeline.stages.run.apply_classical_fallback` with the run's fallback settings changed by its
KEY=VALUE items (``NAME:KEY=VALUE,KEY=VALUE``; keys of `RotationFallbackConfig`). The run's own settings are the
first row ("as run"), and its trajectory must come back (the largest pose difference is printed): the check that
the offline path is the run's. The tracker's pass over the whole drive is shared by every variant that reads every
pair with the same tracker settings (``heading_coupling``); one with both blends at 0 (and ``opposed`` off) tracks the near spans afresh, and one with ``source`` pnp or
joint runs PnP, as the run would
(seconds, not milliseconds).
A run made before `fallback.heading_coupling` existed (its run_config.yaml without the key) loads with today's
coupling, so its "as run" row differs from its trajectory; ``--variant k0:heading_coupling=0`` is that run's setting.
``--oracle`` adds diagnostics, not methods: the run's trajectory re-chained with parts of the ground truth's motions
(its rotations, its step lengths, its directions of travel, its whole translations; the rest the run's own), which
say which part of the motion limits the trajectory. Printed: t_err per drive and the mean. Synthetic-world numbers,
not KITTI numbers. CPU: about 15 s a drive at 640x192 (the tracker), then milliseconds per blending variant.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse_variant(text: str) -> tuple[str, dict]:
    """``"NAME:KEY=VALUE,KEY=VALUE"`` -> (NAME, {KEY: YAML value}); ValueError naming the item when malformed."""
    import yaml

    name, sep, items = text.partition(":")
    if not sep or not name.strip() or not items.strip():
        raise ValueError(f"--variant {text!r}: expected NAME:KEY=VALUE[,KEY=VALUE]")
    values = {}
    for item in items.split(","):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--variant {text!r}: {item!r} is not KEY=VALUE")
        values[key.strip()] = yaml.safe_load(value)
    return name.strip(), values


def variant_config(base, values: dict, name: str = "variant"):
    """`RotationFallbackConfig` ``base`` with ``values`` set, checked as a --config file's keys are (types, ranges,
    unknown keys): `advo.depth.errors.InputError` naming the variant otherwise."""
    from advo.depth.engine.config import from_dict, to_dict

    return from_dict(type(base), {**to_dict(base), **values}, f"--variant {name}")


def drive_variants(world: Path, run: Path, name: str, variants: list[tuple[str, dict]], vo_ckpt: Path | None = None):
    """One finished run ``run`` of drive ``name`` of ``world`` -> (ground truth from the identity (N, 4, 4),
    {"AD-VO alone", "as run", each variant's name: poses (N, 4, 4)}, the run's own trajectory (N, 4, 4)).
    ``vo_ckpt``: the same VO checkpoint at another path (the run's recorded one has moved)."""
    import json

    import numpy as np

    from advo.depth.engine.config import from_dict, load_yaml
    from advo.depth.errors import InputError
    from advo.pipeline.cache import DisparityCache
    from advo.pipeline.classical.odometry import estimate_steps
    from advo.pipeline.data.inputs import open_input
    from advo.pipeline.data.kitti import CameraImages
    from advo.pipeline.stages.run import RunConfig, apply_classical_fallback, fallback_tracker
    from advo.vo.inference import PosePredictor
    from advo.vo.mirror import principal_axis
    from advo.vo.pose_io import read_kitti_poses

    conf = from_dict(RunConfig, load_yaml(run / "run_config.yaml"), str(run / "run_config.yaml"))
    if conf.rotation_fallback != "classical":
        raise InputError(f"{run}: ran with rotation_fallback {conf.rotation_fallback!r}; the check against its "
                         "trajectory needs 'classical'")
    summary = json.loads((run / "summary.json").read_text())
    stored = read_kitti_poses(run / "trajectory.txt")
    configs = [("as run", conf.fallback)] + [(n, variant_config(conf.fallback, v, n)) for n, v in variants]
    seq = open_input(str(world), seq=name, baseline=summary["baseline_m"])
    if seq.poses is None:
        raise InputError(f"{world}: drive {name} has no ground-truth poses")
    disparity = DisparityCache(Path(summary["cache"])).sequence(name, cam=conf.cam)
    K = seq.calib.K(conf.cam)
    predictor = PosePredictor.from_checkpoint(vo_ckpt or conf.vo_ckpt, device=conf.device, precision=conf.precision,
                                             symmetric=conf.vo_symmetric, mirror=conf.vo_mirror,  # as the run read
                                             mirror_axis=principal_axis(float(K[0, 2]), seq.calib.image_size(conf.cam)[0]))
    alone = predictor.run_sequence(disparity, batch_size=conf.batch_size)
    steps = {}  # the tracker's pass over the whole drive, once per tracker setting that uses one
    out = {"AD-VO alone": alone}
    for label, fallback in configs:
        tracker, whole = fallback_tracker(fallback), fallback.tracks_every_pair and fallback.source == "essential"
        if whole and tracker not in steps:
            steps[tracker] = estimate_steps(CameraImages(seq, conf.cam), K, tracker, progress=False)
        out[label] = apply_classical_fallback(seq, conf.cam, alone, disparity, summary["baseline_m"], fallback,
                                              steps[tracker] if whole else None)[0]
    return np.linalg.inv(seq.poses[0]) @ seq.poses, out, stored  # the runs start at the identity


def with_true_parts(poses, gt):
    """Poses (N, 4, 4) re-chained with parts of the ground truth's (N, 4, 4) motions: {"true rotations", "true step
    lengths", "true directions of travel", "true translations": (N, 4, 4)}, the other parts the poses' own."""
    import numpy as np

    from advo.vo.geometry import integrate, relative_poses

    own, true = relative_poses(poses), relative_poses(gt)
    R, t, R_gt, t_gt = own[:, :3, :3], own[:, :3, 3], true[:, :3, :3], true[:, :3, 3]
    length, length_gt = (np.linalg.norm(x, axis=1, keepdims=True) for x in (t, t_gt))
    unit, unit_gt = t / np.maximum(length, 1e-12), t_gt / np.maximum(length_gt, 1e-12)
    start = (poses[0, :3, :3], poses[0, :3, 3])
    return {"true rotations": integrate(R_gt, t, *start), "true step lengths": integrate(R, unit * length_gt, *start),
            "true directions of travel": integrate(R, unit_gt * length, *start), "true translations": integrate(R, t_gt, *start)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--world", required=True, type=Path, help="the rendered world the runs drove (WORLD/sequences/NAME)")
    p.add_argument("--runs", required=True, type=Path, help="folder of finished advo runs, one per drive (RUNS/NAME)")
    p.add_argument("--seqs", required=True, help="comma-separated drive names, e.g. 40,41,42,43")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE]",
                   help="a fallback setting to try (repeatable), e.g. no-length-blend:length_blend=0")
    p.add_argument("--vo-ckpt", type=Path, help="the runs' VO checkpoint at another path (default: the path each run "
                                                 "recorded); the check against the run's trajectory tells a wrong one")
    p.add_argument("--oracle", action="store_true",
                   help="also the run's trajectory with the ground truth's rotations, step lengths, directions or "
                        "translations (diagnostics of what limits it, not methods)")
    args = p.parse_args(argv)
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as e:
        print(f"probe_fallback_variants: error: {e}", file=sys.stderr)
        return 2

    import numpy as np

    from advo.depth.errors import InputError
    from advo.vo.devkit import evaluate_sequence

    names = [s for s in args.seqs.split(",") if s]
    rows: dict[str, list[float]] = {}
    for name in names:
        try:
            gt, trajectories, stored = drive_variants(args.world, args.runs / name, name, variants, args.vo_ckpt)
        except (InputError, ValueError, FileNotFoundError, KeyError) as e:
            print(f"probe_fallback_variants: error: {name}: {e}", file=sys.stderr)
            return 2
        print(f"{name}: largest pose difference to the run's trajectory {np.abs(trajectories['as run'] - stored).max():.1e}",
              file=sys.stderr, flush=True)
        if args.oracle:
            trajectories |= {f"as run, {part} (diagnostic)": poses
                             for part, poses in with_true_parts(trajectories["as run"], gt).items()}
        for label, poses in trajectories.items():
            rows.setdefault(label, []).append(evaluate_sequence(gt, poses).t_err_pct)
    print("| variant (t_err %) | " + " | ".join(names) + " | mean |")
    print("| --- |" + " --- |" * (len(names) + 1))
    for label, values in rows.items():
        print(f"| {label} | " + " | ".join(f"{t:.2f}" for t in values) + f" | {np.mean(values):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
