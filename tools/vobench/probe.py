"""The budget probe: one learned row of a finished synthetic-world run retrained for more epochs on the
same data, run and scored next to the run's own training of it and the constant reference."""
from __future__ import annotations

import json
from pathlib import Path

from .profiles import Profile, profile_from_settings, test_plan, train_plan
from .rows import learned_rows, vo_inputs, vo_train_conf
from .runs import skill_train_names, training_epochs
from .sequences import TEST_SEQS, kitti_lengths
from .skill import gt_and_reference, split_skill
from .state import STATE_FILE
from .tables import error_cell


def load_run(work: Path) -> tuple[Profile, dict]:
    """(the run's profile, its benchmark.json); `InputError` unless ``work`` is a finished synthetic run."""
    from advo.depth.errors import InputError

    path = work / STATE_FILE
    if not path.is_file():
        raise InputError(f"{path}: missing; give the --work of a finished tools/benchmark_vo.py run")
    state = json.loads(path.read_text())
    if not (work / "report.json").is_file():
        raise InputError(f"{work / 'report.json'}: missing; finish the benchmark run first (--resume)")
    if state["settings"].get("kitti"):
        raise InputError(f"{path}: a real-KITTI run; the probe handles the synthetic world only")
    return profile_from_settings(state["settings"]), state


def run_probe(work: Path, row_key: str, epochs: int, lr_step: int, device: str) -> dict:
    """Retrain ``row_key`` for ``epochs`` into WORK/probe/ROW-eN/, run it, evaluate; the result is also
    written to WORK/probe/ROW-eN.json. Finished training and runs are kept."""
    from advo.depth.errors import InputError
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate, to_json
    from advo.pipeline.stages.vo_run import VORunConfig
    from advo.pipeline.stages.vo_run import main as run_main
    from advo.pipeline.stages.vo_train import VOTrainStageConfig
    from advo.pipeline.stages.vo_train import main as train_main

    prof, state = load_run(work)
    rows = {r.key: r for r in learned_rows(kitti=False)}
    if row_key not in rows:
        raise InputError(f"--row {row_key!r}: not a learned row ({', '.join(rows)})")
    row = rows[row_key]
    lengths = kitti_lengths()
    train_names = [name for name, *_ in train_plan(prof, lengths)]
    tests = [s for s, _ in test_plan(prof, lengths)]
    skill_names = skill_train_names(train_names, kitti=False)
    data, gt_dir, cache_dir = work / "data", work / "data" / "poses", Path(state["cache_dir"])

    key = f"{row_key}-e{epochs}"
    out = work / "probe" / key
    if not (out / "model.pt").is_file():
        conf = vo_train_conf(row, prof, train_names, tests, device, epochs=epochs, lr_step=lr_step)
        train_main(VOTrainStageConfig(train=conf, inputs=vo_inputs(row, data, cache_dir), out=str(out),
                                      resume=(out / "checkpoints" / "last.pt").is_file()))
    runs, runs_train = work / "probe" / "runs" / key, work / "probe" / "runs-train" / key
    for folder, names in ((runs, tests), (runs_train, skill_names)):
        todo = tuple(name for name in names if not (folder / f"{name}.txt").is_file())
        if todo:
            run_main(VORunConfig(ckpt=str(out / "model.pt"), seqs=todo, out=str(folder), inputs=vo_inputs(row, data, cache_dir),
                                 batch_size=32, device=device, progress=False))

    benchmark_label, probe_label = f"{row_key} ({prof.vo_epochs} epochs, the benchmark)", f"{row_key} ({epochs} epochs)"
    compared = {benchmark_label: work / "runs" / row_key, probe_label: runs, "constant": work / "runs" / "constant"}
    ev = to_json(evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(p) for p in compared.values()), seqs=tuple(tests))))
    methods = dict(zip(compared, ev["methods"].values()))
    skill = probe_skills(gt_dir, train_names, tests, skill_names, {
        benchmark_label: (work / "runs" / row_key, work / "runs-train" / row_key), probe_label: (runs, runs_train)})
    epochs_log = training_epochs(out)
    result = {"work": str(work), "row": row_key, "epochs": epochs, "lr_step": lr_step, "methods": methods,
              "skill": skill, "train_loss": [r.get("train_loss") for r in epochs_log],
              "train_seconds": round(sum(r["seconds"] for r in epochs_log), 1)}
    (work / "probe" / f"{key}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def probe_skills(gt_dir: Path, train_names, tests, skill_names, folders: dict) -> dict:
    """label -> {"test"|"train": {"forward", "yaw"}} for (test runs folder, training runs folder) pairs."""
    gt, ref = gt_and_reference(gt_dir, train_names, tests)
    out = {}
    for label, (test_dir, train_dir) in folders.items():
        out[label] = {}
        for split, folder, names in (("test", test_dir, tests), ("train", train_dir, skill_names)):
            skill = split_skill(folder, names, gt, ref)
            if skill:
                out[label][split] = {"forward": skill["forward_skill"], "yaw": skill["yaw_skill"]}
    return out


def format_result(result: dict) -> str:
    """`run_probe`'s result as a markdown line and table: t_err / r_err and motion skill per run."""
    md = [f"Probe: `{result['row']}` retrained {result['epochs']} epochs (lr halved every {result['lr_step']}), "
          f"{result['train_seconds']} s of training; epoch losses {', '.join(f'{x:.3g}' for x in result['train_loss'])}",
          "", "| run | 08 | 09 | 10 | avg (t_err % / r_err deg/m) | forward skill test / train | yaw skill test / train |",
          "|---|---|---|---|---|---|---|"]
    for label, m in result["methods"].items():
        cells = [error_cell((m.get("sequences") or {}).get(s), ".2f", ".4f") for s in TEST_SEQS]
        avg = error_cell(m.get("avg"), ".2f", ".4f")
        sk = result["skill"].get(label, {})
        te, tr = sk.get("test", {}), sk.get("train", {})
        f = lambda d, k: f"{d[k]:.2f}" if k in d else "-"
        md.append(f"| {label} | {' | '.join(cells)} | {avg} | {f(te, 'forward')} / {f(tr, 'forward')} | "
                  f"{f(te, 'yaw')} / {f(tr, 'yaw')} |")
    return "\n".join(md)
