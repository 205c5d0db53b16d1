#!/usr/bin/env python3
"""The paper's Tables 1-2 on advo's synthetic KITTI-trajectory world (or on real KITTI with --kitti).

    nice -n 10 .venv/bin/python tools/benchmark_vo.py --profile smoke --work /tmp/advo-bench-smoke
    .venv/bin/python tools/benchmark_vo.py --profile mini --work bench-out/vo-mini          # 2 CPU cores
    .venv/bin/python tools/benchmark_vo.py --profile full --work /data/advo-bench           # a GPU
    .venv/bin/python tools/benchmark_vo.py --profile full --kitti /data/kitti/odometry --work /data/advo-kitti

Steps (each a stage `main`, as in tools/train_demo_weights.py; each skipped when its output exists, so
``--resume`` continues an interrupted run in the same ``--work``):
1. `advo synth`: training slices of the real KITTI ground-truth trajectories 00-07 and the first frames
   of 08, 09, 10 (../shared/kitti/poses), rendered at the profile's size. (--kitti: real images, no synth.)
2. `advo depth train`: the profile's Monodepth net on the training stereo pairs (self-supervised).
3. `advo cache`: its disparity of every left frame.
4. `advo baseline` on 08-10: classical monocular VO, scale from the GT position range and from the cache.
5. `advo vo train` of every learned row (shipped variants rgb-vo, d-vo-noso, d-vo-so, ad-vo, flow-vo;
   ad-vo again on the synthetic world's exact (oracle) disparity), same data and schedule for all.
6. `advo vo run` of every row on 08-10, then `advo eval` (KITTI devkit: t_err %, r_err deg/m over
   100..800 m sub-sequences; avg pooled over the sub-sequences, std count-weighted, as the paper).
7. Speed: depth net, AD-VO net and end-to-end frames/s, and the fraction of this machine's measured
   fp32 matmul peak they reach.
8. WORK/report.md + WORK/report.json: the table in the paper's layout, the paper's own numbers (real
   KITTI: not comparable with the synthetic world), the ordering check AD-VO < D-VO (SO) < D-VO (no SO),
   x-z plots of 08-10 (WORK/eval/), the speed table, the command, the machine and the wall time, and
   the projected wall time of the mini profile at the rates measured in this run.

Profiles (`vobench.profiles.PROFILES`): ``smoke`` checks the script end-to-end in a few minutes (numbers meaningless);
``mini`` fits in an hour on 2 CPU cores; ``full`` is for a GPU (whole sequences, 640x192, Godard's vgg,
the paper's VO schedule). Flags after --profile override single settings (saved with the run).

Seeds: ``--seeds N`` retrains the VO rows of one world, depth net and cache with N seeds and combines
them into mean +- std per row (WORK/seeds.md; the ordering is stated only beyond that spread). Each
extra seed gets WORK/seeds/seed-K, which links the first run's data, depth, cache and classical runs,
so only the VO rows train (about half the mini hour each); ``--resume`` continues every seed:

    .venv/bin/python tools/benchmark_vo.py --profile mini --seeds 3 --vo-set normalise_targets=true \\
        --vo-set optim.schedule=cosine --vo-set time_reversal=true --vo-set net.norm=batch

(those four --vo-set pairs are the recipe measured best on this profile; docs/experiments.md).

Runs made apart (e.g. with ``--vo-set seed=K`` in folders of their own) combine with
``--combine W0 W1 W2 --work W-seeds``.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the vobench package beside this script (tools/ is not installed)
from vobench.benchmark import run_benchmark  # noqa: E402
from vobench.profiles import PROFILES, resolve_profile  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    """The flags; the docstring above is the --help text."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", choices=sorted(PROFILES), default="smoke")
    p.add_argument("--work", default=None, help="working folder (default bench-out/vo-PROFILE)")
    p.add_argument("--resume", action="store_true", help="continue the run in --work (every finished step is skipped)")
    p.add_argument("--kitti", default=None, metavar="ROOT",
                   help="real KITTI odometry root (sequences/00..10 with image_2, image_3; poses/00..10.txt): no synth, no oracle row")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="train the learned rows with N seeds (the profile's seed, then +1, +2, ...) on the same world, "
                        "depth net, cache and classical rows: one folder per extra seed under WORK/seeds/, then WORK/seeds.md "
                        "with mean +- std per row and the ordering beyond the spread. Each extra seed retrains only the "
                        "VO rows: about half the mini hour on 2 cores (default 1)")
    p.add_argument("--combine", nargs="+", default=None, metavar="WORK",
                   help="no run: combine the reports of finished runs (e.g. one per --vo-set seed=K) into "
                        "mean +- std per row and the ordering check beyond the spread; writes --work/seeds.md if given")
    o = p.add_argument_group("overrides of the profile's settings")
    o.add_argument("--size", default=None, help="WxH")
    o.add_argument("--train-frames", type=int, default=None, help="frames per training slice (0: whole trajectories)")
    o.add_argument("--train-slices", type=int, default=None)
    o.add_argument("--test-frames", type=int, nargs=3, default=None, metavar=("N08", "N09", "N10"), help="0: whole sequence")
    o.add_argument("--depth-encoder", default=None, choices=("lite", "vgg", "resnet18", "resnet50"))
    o.add_argument("--depth-epochs", type=int, default=None)
    o.add_argument("--depth-steps", type=int, default=None, help="steps per depth epoch (0: every pair)")
    o.add_argument("--vo-epochs", type=int, default=None)
    o.add_argument("--vo-lr", type=float, default=None)
    o.add_argument("--vo-lr-step", type=int, default=None)
    o.add_argument("--vo-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of every learned row's VO config alike (advo vo train --set keys, e.g. "
                        "normalise_targets=true, optim.schedule=cosine); repeatable")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does (page-fault compaction in large arrays)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from advo.depth.errors import InputError

    command = sys.argv if argv is None else ["benchmark_vo.py", *argv]
    if args.combine:
        return combine(args.combine, args.work)
    if args.seeds < 1:
        print(f"benchmark_vo: error: --seeds must be >= 1, got {args.seeds}", file=sys.stderr)
        return 2
    try:
        prof = resolve_profile(args)
        report = run_benchmark(prof, args.work, args.kitti, args.device, args.resume, args.threads, command)
        print(report.read_text())
        print(f"wrote {report} and {report.parent / 'report.json'}")
        if args.seeds == 1:
            return 0
        from vobench.seeds import base_seed, seed_work, with_seed

        work, first = report.parent, base_seed(prof)
        works = [work]
        for seed in range(first + 1, first + args.seeds):
            print(f"seed {seed} ({seed - first + 1} of {args.seeds}): the learned rows retrain on the run's world, depth net and cache", flush=True)
            # Every seed folder resumes: the shared steps are found done through its links.
            works.append(run_benchmark(with_seed(prof, seed), seed_work(work, seed), args.kitti, args.device, True,
                                       args.threads, command).parent)
    except InputError as err:
        print(f"benchmark_vo: error: {err}", file=sys.stderr)
        return 2
    return combine([str(w) for w in works], str(work))


def combine(works: list[str], out: str | None) -> int:
    """--combine: the seeds table of finished runs, printed (and written to OUT/seeds.md)."""
    from advo.depth.errors import InputError
    from vobench.seeds import combined_markdown, load_reports

    try:
        text = combined_markdown(load_reports(works), works)
    except InputError as err:
        print(f"benchmark_vo: error: {err}", file=sys.stderr)
        return 2
    print(text)
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "seeds.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
