#!/usr/bin/env python3
"""Does a learned VO row of a finished `tools/benchmark_vo.py` run gain skill with more optimisation?

    .venv/bin/python tools/vo_budget_probe.py --work bench-out/vo-mini --row ad-vo-oracle --epochs 8 --lr-step 2

Retrains one row of the run in ``--work`` on the same data (synthetic world, cache, training slices,
batch, lr) for ``--epochs`` instead of the profile's epochs, into WORK/probe/ROW-eN/, runs it on 08-10
and on the training slices the benchmark scores motion skill on, and prints the row's t_err / r_err
and motion skill next to the benchmark's own training of the same row and the constant (training-mean
motion) reference. Resumable: the training checkpoints, finished runs are kept.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the vobench package beside this script (tools/ is not installed)
from vobench.probe import format_result, run_probe  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--work", required=True, type=Path, help="work folder of a finished tools/benchmark_vo.py run")
    p.add_argument("--row", default="ad-vo-oracle", help="learned row to retrain (default: %(default)s)")
    p.add_argument("--epochs", type=int, default=8, help="training epochs (default: %(default)s)")
    p.add_argument("--lr-step", type=int, default=2, help="halve the learning rate every N epochs (default: %(default)s)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (default: %(default)s)")
    args = p.parse_args(argv)
    from advo.depth.errors import InputError

    logging.basicConfig(level=logging.INFO, format="%(message)s")  # the stages' progress lines
    try:
        result = run_probe(args.work, args.row, args.epochs, args.lr_step, args.device)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_result(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
