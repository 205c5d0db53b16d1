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
import json
import sys
from dataclasses import fields
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchmark_vo as bench  # noqa: E402  (a sibling script, not a package)


def load_run(work: Path) -> tuple[bench.Profile, dict]:
    from pipeline.errors import InputError

    path = work / bench.STATE_FILE
    if not path.is_file():
        raise InputError(f"{path}: missing; give the --work of a finished tools/benchmark_vo.py run")
    state = json.loads(path.read_text())
    if not (work / "report.json").is_file():
        raise InputError(f"{work / 'report.json'}: missing; finish the benchmark run first (--resume)")
    settings = state["settings"]
    if settings.get("kitti"):
        raise InputError(f"{path}: a real-KITTI run; the probe handles the synthetic world only")
    prof = bench.Profile(**{f.name: tuple(settings[f.name]) if isinstance(settings[f.name], list) else settings[f.name]
                            for f in fields(bench.Profile)})
    return prof, state


def probe(work: Path, row_key: str, epochs: int, lr_step: int, device: str) -> dict:
    from pipeline.errors import InputError
    from pipeline.evaluate import EvalConfig, evaluate, to_json
    from pipeline.vo_stage import run_main, train_main

    prof, state = load_run(work)
    rows = {r.key: r for r in bench.learned_rows(kitti=False)}
    if row_key not in rows:
        raise InputError(f"--row {row_key!r}: not a learned row ({', '.join(rows)})")
    row = rows[row_key]
    lengths = bench.kitti_lengths()
    train_names = [name for name, *_ in bench.train_plan(prof, lengths)]
    tests = [s for s, _ in bench.test_plan(prof, lengths)]
    skill_names = bench.skill_train_names(train_names, kitti=False)
    data, gt_dir, cache_dir = work / "data", work / "data" / "poses", Path(state["cache_dir"])

    key = f"{row_key}-e{epochs}"
    out = work / "probe" / key
    if not (out / "model.pt").is_file():
        conf = bench.vo_train_conf(row, prof, train_names, tests, device, epochs=epochs, lr_step=lr_step)
        train_main(conf, out, bench._vo_inputs(row, data, cache_dir), resume=(out / "checkpoints" / "last.pt").is_file())
    runs, runs_train = work / "probe" / "runs" / key, work / "probe" / "runs-train" / key
    for folder, names in ((runs, tests), (runs_train, skill_names)):
        for name in names:
            if not (folder / f"{name}.txt").is_file():
                run_main(out / "model.pt", name, folder, bench._vo_inputs(row, data, cache_dir), batch_size=32,
                         device=device, progress=False)

    compared = {f"{row_key} ({prof.vo_epochs} epochs, the benchmark)": work / "runs" / row_key,
                f"{row_key} ({epochs} epochs)": runs, "constant": work / "runs" / "constant"}
    ev = to_json(evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(p) for p in compared.values()), seqs=tuple(tests))))
    methods = dict(zip(compared, ev["methods"].values()))
    skill = _skills(gt_dir, train_names, tests, skill_names, {
        f"{row_key} ({prof.vo_epochs} epochs, the benchmark)": (work / "runs" / row_key, work / "runs-train" / row_key),
        f"{row_key} ({epochs} epochs)": (runs, runs_train)})
    epochs_log = [r for r in bench._jsonl(out / "metrics.jsonl") if "seconds" in r and "step" not in r]
    result = {"work": str(work), "row": row_key, "epochs": epochs, "lr_step": lr_step, "methods": methods,
              "skill": skill, "train_loss": [r.get("train_loss") for r in epochs_log],
              "train_seconds": round(sum(r["seconds"] for r in epochs_log), 1)}
    (work / "probe" / f"{key}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _skills(gt_dir: Path, train_names, tests, skill_names, folders: dict) -> dict:
    """label -> {"test"|"train": {"forward", "yaw"}} for (test runs folder, training runs folder) pairs."""
    from vo.pose_io import read_kitti_poses
    from vo.skill import mean_motion

    gt = {n: read_kitti_poses(gt_dir / f"{n}.txt") for n in {*train_names, *tests}}
    ref = mean_motion([gt[n] for n in train_names])
    out = {}
    for label, (test_dir, train_dir) in folders.items():
        out[label] = {}
        for split, folder, names in (("test", test_dir, tests), ("train", train_dir, skill_names)):
            skill = bench.split_skill(folder, names, gt, ref)
            if skill:
                out[label][split] = {"forward": skill["forward_skill"], "yaw": skill["yaw_skill"]}
    return out


def format_result(result: dict) -> str:
    md = [f"Probe: `{result['row']}` retrained {result['epochs']} epochs (lr halved every {result['lr_step']}), "
          f"{result['train_seconds']} s of training; epoch losses {', '.join(f'{x:.3g}' for x in result['train_loss'])}",
          "", "| run | 08 | 09 | 10 | avg (t_err % / r_err deg/m) | forward skill test / train | yaw skill test / train |",
          "|---|---|---|---|---|---|---|"]
    for label, m in result["methods"].items():
        cells = [bench._cell((m.get("sequences") or {}).get(s), ".2f", ".4f") for s in bench.TEST_SEQS]
        avg = bench._cell(m.get("avg"), ".2f", ".4f")
        sk = result["skill"].get(label, {})
        te, tr = sk.get("test", {}), sk.get("train", {})
        f = lambda d, k: f"{d[k]:.2f}" if k in d else "-"
        md.append(f"| {label} | {' | '.join(cells)} | {avg} | {f(te, 'forward')} / {f(tr, 'forward')} | "
                  f"{f(te, 'yaw')} / {f(tr, 'yaw')} |")
    return "\n".join(md)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--work", required=True, type=Path, help="work folder of a finished tools/benchmark_vo.py run")
    p.add_argument("--row", default="ad-vo-oracle", help="learned row to retrain (default: %(default)s)")
    p.add_argument("--epochs", type=int, default=8, help="training epochs (default: %(default)s)")
    p.add_argument("--lr-step", type=int, default=2, help="halve the learning rate every N epochs (default: %(default)s)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (default: %(default)s)")
    args = p.parse_args(argv)
    import logging

    from pipeline.errors import InputError

    logging.basicConfig(level=logging.INFO, format="%(message)s")  # the stages' progress lines

    try:
        result = probe(args.work, args.row, args.epochs, args.lr_step, args.device)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_result(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
