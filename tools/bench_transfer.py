#!/usr/bin/env python3
"""The transfer protocol: what the weights and defaults do on scene families they were and were not trained on.

    .venv/bin/python tools/bench_transfer.py --work bench-out/transfer [--families streets open-road]
        [--world-seeds 0 1] [--frames 300] [--held-out FAMILY] [--depth-ckpt D --vo-ckpt V] [--label L]
    .venv/bin/python tools/bench_transfer.py --work bench-out/transfer --label candidate ... --compare REFERENCE_REPORT
    .venv/bin/python tools/bench_transfer.py --work bench-out/transfer --only depth --depth-ckpt D --label candidate
        [--compare REFERENCE_REPORT]

Drives: the validation windows of 00-07 (`train_demo_weights.VALIDATION_WINDOWS`, which no training slice
touches), each rendered (`advo synth`, at --size) in every family of --families at every world seed of
--world-seeds, into WORK/worlds/FAMILY-sN. Families: `advo synth --family` (streets, suburban, open-road, city)
and ``narrow`` (streets with `--streets narrow`). One family is held out of training (``--held-out``; default:
the first of --families that the training recipe does not render), the transfer check; the others are the own
families.

Per drive (`bench_shipped`'s code paths: the same run, baseline, devkit and depth-eval functions): `advo run`
with its defaults (or --run-set) scored by the KITTI devkit (t_err %, r_err deg/m), its estimated over the true
path length, the depth net's abs rel on the drive's exact depth (80 m cap) and by distance band (0-10, 10-20,
20-40, 40-80 m: `advo depth eval`), and the classical baseline with the ground-truth scale, with the scale of the
run's cached disparity and with the road-plane scale (``--scale ground``, the drive's own camera height; like the
GT-scale one it reads no weights, so it is kept under WORK/classical for every label). ``--only depth`` measures
the depth net alone (the renders and its abs rel by band: no runs, no baselines; the rule on depth_abs_rel), into
WORK/LABEL/transfer-depth.json and .md, so a retrained depth net is judged in minutes.
Per family and for the own families together: every metric's mean over the drives, its seed spread (half the
difference between the highest and lowest world seed's mean) and its min/max over drives.

A finished drive's outputs are reused only if what saved them is what would run now (`bench_shipped`:
the run's saved config and checkpoint bytes, the baseline's saved config, the render stamp, the depth
evaluation's key), so an interrupted run resumes and a changed default reruns. Writes
WORK/LABEL/transfer.json and WORK/LABEL/transfer.md, and prints the table with the rule.
Synthetic-world numbers, not KITTI numbers.

Rule: a change is adopted only where the mean over all own-family validation drives, or the held-out family's mean,
improves by more than its seed spread, and no family's mean (the held-out one's included) worsens by more than its
spread; the spread is the larger of the two reports'. 08-10 are never used to choose: they are the release test, run once for the
record when the weights are final.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_demo_weights  # noqa: E402  (the validation windows and the recipe's families)
from bench_depth_recipe import synth  # noqa: E402  (one renderer for the benchmarks, stamped with its settings)
from bench_shipped import (CLASSICAL_DISPARITY, CLASSICAL_GT, check_world_seed, classical_drive, depth_error,  # noqa: E402
                           devkit, run_drive)

RULE = __doc__.split("Rule: ", 1)[1].strip().replace("\n", " ")
# name -> (advo synth --family, --streets)
FAMILIES = {"streets": ("streets", "drawn"), "narrow": ("streets", "narrow"), "suburban": ("suburban", "drawn"),
            "open-road": ("open-road", "drawn"), "city": ("city", "drawn")}
# the families the training recipe renders (the shipped weights: drawn streets only)
TRAINING_FAMILIES = tuple(getattr(train_demo_weights, "TRAIN_FAMILIES", ("streets",)))
CLASSICAL_GROUND = "classical (ground scale)"
# what only the runs and baselines measure (not --only depth)
RUN_METRICS = ("t_err_pct", "r_err_deg_per_m", "path_ratio", "path_error_pct", "classical_gt_t_err_pct",
               "classical_disparity_t_err_pct", "classical_ground_t_err_pct")
METRICS = ("t_err_pct", "r_err_deg_per_m", "path_ratio", "path_error_pct", "depth_abs_rel", "depth_0-10",
           "depth_10-20", "depth_20-40", "depth_40-80", "classical_gt_t_err_pct", "classical_disparity_t_err_pct",
           "classical_ground_t_err_pct")


def default_held_out(families: list[str], trained: tuple[str, ...] = TRAINING_FAMILIES) -> str | None:
    """The first of ``families`` the training recipe does not render (None: it renders them all)."""
    return next((f for f in families if f not in trained), None)


def finite(x) -> float | None:
    """x as a float, None where it is missing or not finite (strict JSON, and left out of every mean)."""
    return None if x is None or not math.isfinite(float(x)) else float(x)


def summarise(by_seed: dict[int, list[float | None]]) -> dict:
    """{world seed: per-drive values} -> {"mean" over all drives, "spread": half of the highest less the lowest
    seed mean, "min", "max" over drives, "seed_means", "drives"}; missing values (None) are left out."""
    seed_means, values = {}, []
    for seed, vals in by_seed.items():
        kept = [v for v in vals if v is not None]
        values += kept
        seed_means[seed] = sum(kept) / len(kept) if kept else None
    known = [m for m in seed_means.values() if m is not None]
    if not values:
        return {"mean": None, "spread": None, "min": None, "max": None, "seed_means": seed_means, "drives": 0}
    return {"mean": sum(values) / len(values), "spread": (max(known) - min(known)) / 2, "min": min(values),
            "max": max(values), "seed_means": seed_means, "drives": len(values)}


def aggregate(drives: dict[str, dict[int, dict[str, dict]]], families: list[str], metrics=METRICS) -> dict[str, dict]:
    """drives {family: {seed: {seq: {metric: value}}}} -> {family or "own families": {metric: `summarise`}};
    "own families" pools the drives of ``families`` (every one a seed holds, seed by seed)."""
    def pooled(names):
        out = {}
        for metric in metrics:
            by_seed: dict[int, list] = {}
            for fam in names:
                for seed, rows in drives[fam].items():
                    by_seed.setdefault(seed, []).extend(row.get(metric) for row in rows.values())
            out[metric] = summarise(by_seed)
        return out
    return {fam: pooled([fam]) for fam in drives} | {"own families": pooled(families)}


def verdict(reference: dict, candidate: dict, metric: str = "t_err_pct") -> dict:
    """The rule (`RULE`) for a metric where lower is better, over two reports' ``summary`` (`aggregate`) and the
    candidate's ``held_out`` family: {"adopt", "gain" (None where no own family was driven), "spread" (the own
    families'), "held_out_gain",
    "held_out_spread", "worse": [families whose mean rose by more than their spread]}."""
    ref, cand = reference["summary"], candidate["summary"]

    def spread(name):
        return max(ref[name][metric]["spread"] or 0.0, cand[name][metric]["spread"] or 0.0)

    own = "own families"
    means = (ref[own][metric]["mean"], cand[own][metric]["mean"])  # None where only the held-out family was driven
    gain = None if None in means else means[0] - means[1]
    worse = [f for f in ref if f != own and f in cand and ref[f][metric]["mean"] is not None
             and cand[f][metric]["mean"] is not None and cand[f][metric]["mean"] - ref[f][metric]["mean"] > spread(f)]
    held = candidate.get("held_out")
    held_gain = (ref[held][metric]["mean"] - cand[held][metric]["mean"]
                 if held in ref and held in cand and None not in (ref[held][metric]["mean"], cand[held][metric]["mean"]) else None)
    held_spread = spread(held) if held_gain is not None else None
    better = (gain is not None and gain > spread(own)) or (held_gain is not None and held_gain > held_spread)
    return {"metric": metric, "adopt": better and not worse, "gain": gain, "spread": spread(own),
            "held_out_gain": held_gain, "held_out_spread": held_spread, "worse": worse}


def path_ratio(world: Path, seq: str, estimated_m: float) -> float:
    """The estimated over the true path length of drive ``seq`` (its ground-truth poses in WORLD/poses)."""
    from advo.pipeline.stages.run_outputs import path_length
    from advo.vo.pose_io import read_kitti_poses

    return estimated_m / path_length(read_kitti_poses(world / "poses" / f"{seq}.txt"))


def render_family(world: Path, family: str, frames: int, size: str, world_seed: int) -> list[str]:
    """Render the validation windows in ``family`` at ``world_seed`` (kept when rendered alike); their names."""
    synth_family, streets = FAMILIES[family]
    for seq, (trajectory, start) in train_demo_weights.VALIDATION_WINDOWS.items():
        synth(world, seq, frames, size, seed=world_seed, trajectory=trajectory, start=start, streets=streets,
              family=synth_family)
    return list(train_demo_weights.VALIDATION_WINDOWS)


def depth_rows(world: Path, seqs: list[str], args, post_process: bool, precision: str = "auto") -> dict[str, dict]:
    """The depth net's error on every drive of one rendered world -> {seq: {depth metric: value}} (abs rel at the
    80 m cap and by distance band; `bench_shipped.depth_error`, kept under WORK/depth-eval by what it depends on)."""
    from advo.pipeline.weights import shipped

    depth = depth_error(world, seqs, args.depth_ckpt or str(shipped("depth.pt")), Path(args.work), post_process, precision)
    rows = {}
    for seq in seqs:
        bands = (depth.get("sequence_bands") or {}).get(seq) or {}
        rows[seq] = {"depth_abs_rel": finite(depth["sequences"][seq]["80"]["abs_rel"])}
        rows[seq] |= {f"depth_{name}": finite(b["abs_rel"]) for name, b in bands.items()}
    return rows


def measure_world(world: Path, out: Path, classical: Path, seqs: list[str], args, run_base) -> dict[str, dict]:
    """Every drive of one rendered world -> {seq: {metric: value}} (`METRICS`); runs under OUT, the
    weights-independent baselines (GT scale, road-plane scale) under CLASSICAL."""
    runs, pred = out / "runs", out / "advo"
    pred.mkdir(parents=True, exist_ok=True)
    methods = {"advo run": pred, CLASSICAL_DISPARITY: out / "classical-disparity", CLASSICAL_GT: classical,
               CLASSICAL_GROUND: classical / "ground"}
    summaries = {}
    for seq in seqs:
        summaries[seq], ran = run_drive(world, seq, runs / seq, args.depth_ckpt, args.vo_ckpt, run_base)
        shutil.copyfile(runs / seq / "trajectory.txt", pred / f"{seq}.txt")
        classical_drive(world, seq, methods[CLASSICAL_DISPARITY], cache=summaries[seq]["cache"], rerun=ran)
        classical_drive(world, seq, classical)
        classical_drive(world, seq, methods[CLASSICAL_GROUND], scale="ground")
    scores = devkit(world / "poses", methods, seqs)
    depth = depth_rows(world, seqs, args, run_base.post_process, run_base.precision)
    rows = {}
    for seq in seqs:
        ratio = path_ratio(world, seq, summaries[seq]["path_length_m"])
        rows[seq] = {"t_err_pct": finite(scores["advo run"][seq]["t_err_pct"]),
                     "r_err_deg_per_m": finite(scores["advo run"][seq]["r_err_deg_per_m"]),
                     "path_ratio": ratio, "path_error_pct": 100 * abs(ratio - 1),
                     "classical_gt_t_err_pct": finite(scores[CLASSICAL_GT][seq]["t_err_pct"]),
                     "classical_disparity_t_err_pct": finite(scores[CLASSICAL_DISPARITY][seq]["t_err_pct"]),
                     "classical_ground_t_err_pct": finite(scores[CLASSICAL_GROUND][seq]["t_err_pct"])} | depth[seq]
    return rows


def cell(summary: dict, digits: int = 2) -> str:
    """"mean ± spread [min, max]" of one `summarise` result ("-" where no drive has a value)."""
    if summary["mean"] is None:
        return "-"
    return (f"{summary['mean']:.{digits}f} ± {summary['spread']:.{digits}f} "
            f"[{summary['min']:.{digits}f}, {summary['max']:.{digits}f}]")


TABLE = (("advo run t_err %", "t_err_pct", 2), ("r_err deg/m", "r_err_deg_per_m", 4), ("path est/true", "path_ratio", 3),
         ("depth abs rel", "depth_abs_rel", 3), ("0-10 m", "depth_0-10", 3), ("10-20 m", "depth_10-20", 3),
         ("20-40 m", "depth_20-40", 3), ("40-80 m", "depth_40-80", 3), ("classical GT t_err %", "classical_gt_t_err_pct", 2),
         ("classical disparity t_err %", "classical_disparity_t_err_pct", 2),
         ("classical ground t_err %", "classical_ground_t_err_pct", 2))


def markdown(report: dict) -> str:
    """Per-family table (mean ± seed spread [min, max] over drives), per-drive table, and the rule."""
    columns = [c for c in TABLE if any(s[c[1]]["mean"] is not None for s in report["summary"].values())]
    lines = ["| family | drives | " + " | ".join(c[0] for c in columns) + " |", "| --- | --- |" + " --- |" * len(columns)]
    for fam, s in report["summary"].items():
        name = f"{fam} (held out)" if fam == report["held_out"] else fam
        lines.append(f"| {name} | {max(s[c[1]]['drives'] for c in columns) if columns else 0} | " + " | ".join(cell(s[c[1]], c[2]) for c in columns) + " |")
    lines += ["", "| family | world seed | drive | " + " | ".join(c[0] for c in columns) + " |",
              "| --- | --- | --- |" + " --- |" * len(columns)]
    for fam, seeds in report["drives"].items():
        for seed, rows in seeds.items():
            for seq, row in rows.items():
                lines.append(f"| {fam} | {seed} | {seq} | " + " | ".join(
                    "-" if row.get(c[1]) is None else f"{row[c[1]]:.{c[2]}f}" for c in columns) + " |")
    own = [f for f in report["families"] if f != report["held_out"]]
    lines += ["", f"own families: {', '.join(own)}; held out: {report['held_out'] or 'none'}; "
              f"{report['frames']} frames per drive at {report['size']}; world seeds {report['world_seeds']}",
              "", "Rule: " + RULE]
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="bench-out/transfer", help="working folder (worlds, runs, reports)")
    p.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES), metavar="FAMILY",
                   help=f"scene families to drive ({', '.join(FAMILIES)}; default: all)")
    p.add_argument("--held-out", metavar="FAMILY", help="the family held out of training (default: the first of "
                   "--families that the training recipe does not render)")
    p.add_argument("--world-seeds", nargs="+", type=int, default=[0, 1], metavar="N",
                   help="world seeds (0-99, at least two for a spread; default 0 1)")
    p.add_argument("--frames", type=int, default=300, help="frames per drive (default 300)")
    p.add_argument("--size", default="640x192", help="render size WxH (default 640x192)")
    p.add_argument("--depth-ckpt", help="depth checkpoint (default: the shipped one)")
    p.add_argument("--vo-ckpt", help="VO checkpoint (default: the shipped one)")
    p.add_argument("--label", default="shipped", help="name of the weights/defaults measured (runs in WORK/LABEL)")
    p.add_argument("--run-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of advo run's config (e.g. post_process=false); repeatable")
    p.add_argument("--only", choices=("depth",), help="depth: only the renders and the depth net's error (abs rel, by "
                   "band) of --depth-ckpt, no runs and no baselines (decide with --metric depth_abs_rel)")
    p.add_argument("--compare", metavar="REPORT", help="a reference transfer.json: apply the rule to this run against it")
    p.add_argument("--metric", choices=METRICS, help="the metric the rule decides on (default t_err_pct; "
                   "with --only depth, depth_abs_rel)")
    args = p.parse_args(argv)
    if args.held_out is not None and args.held_out not in args.families:
        p.error(f"--held-out {args.held_out}: not one of --families {' '.join(args.families)}")
    if len(set(args.world_seeds)) < 2:
        p.error("--world-seeds: at least two different seeds (the spread is the seeds' difference)")
    for seed in args.world_seeds:
        try:
            check_world_seed(seed)
        except ValueError as err:
            p.error(f"--world-seeds: {err}")
    if args.frames < 2:
        p.error("--frames: at least 2")
    args.metric = args.metric or ("depth_abs_rel" if args.only == "depth" else "t_err_pct")
    if args.only == "depth" and args.metric in RUN_METRICS:
        p.error(f"--metric {args.metric}: --only depth measures {', '.join(m for m in METRICS if m not in RUN_METRICS)}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    from advo.depth.engine.config import resolve_config
    from advo.depth.errors import InputError
    from advo.pipeline.data.sizes import parse_size
    from advo.pipeline.stages.run import RunConfig

    run_overrides = train_demo_weights.parse_overrides(args.run_set, "--run-set")
    try:  # a misspelt or bad key stops here, before any rendering
        run_base = resolve_config(RunConfig, None, run_overrides)
    except InputError as err:
        raise SystemExit(f"--run-set: {err}") from None
    reference = json.loads(Path(args.compare).read_text()) if args.compare else None
    size = "x".join(map(str, parse_size(args.size)))
    held_out = args.held_out or default_held_out(args.families)
    work = Path(args.work)
    drives: dict[str, dict[int, dict]] = {}
    for family in args.families:
        for seed in args.world_seeds:
            world = work / "worlds" / f"{family}-s{seed}"
            seqs = render_family(world, family, args.frames, size, seed)
            if args.only == "depth":
                drives.setdefault(family, {})[seed] = depth_rows(world, seqs, args, run_base.post_process, run_base.precision)
                continue
            out = work / args.label / f"{family}-s{seed}"
            drives.setdefault(family, {})[seed] = measure_world(world, out, work / "classical" / f"{family}-s{seed}",
                                                                seqs, args, run_base)
    own = [f for f in args.families if f != held_out]
    report = {"command": "bench_transfer.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "label": args.label, "depth_ckpt": args.depth_ckpt, "vo_ckpt": args.vo_ckpt, "size": size,
              "frames": args.frames, "families": args.families, "held_out": held_out,
              "training_families": list(TRAINING_FAMILIES), "world_seeds": args.world_seeds,
              "run_overrides": run_overrides, "only": args.only, "rule": RULE, "drives": drives, "summary": aggregate(drives, own)}
    if reference is not None:
        try:
            report["verdict"] = verdict(reference, report, args.metric)
        except (KeyError, TypeError) as err:  # e.g. a reference without that metric
            raise SystemExit(f"--compare {args.compare}: no {args.metric} to compare ({err.__class__.__name__}: {err})") from None
    name = "transfer-depth" if args.only == "depth" else "transfer"  # a depth-only report never replaces a full one
    (work / args.label).mkdir(parents=True, exist_ok=True)
    (work / args.label / f"{name}.json").write_text(json.dumps(report, indent=2) + "\n")
    table = markdown(report)
    (work / args.label / f"{name}.md").write_text(table + "\n")
    print(table)
    if reference is not None:
        v = report["verdict"]
        held = "" if v["held_out_gain"] is None else (f"; held-out gain {v['held_out_gain']:.3f} against spread "
                                                      f"{v['held_out_spread']:.3f}")
        own = "none driven" if v["gain"] is None else f"{v['gain']:.3f} against spread {v['spread']:.3f}"
        print(f"\nagainst {args.compare}: {v['metric']} own-family gain {own}{held}; "
              f"worse beyond spread: {', '.join(v['worse']) or 'none'} -> {'ADOPT' if v['adopt'] else 'do not adopt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
