"""The `advo eval` stage: KITTI odometry devkit metrics of one or several results against ground truth.

    conf = EvalConfig(gt="../shared/kitti/poses", pred=("runs/advo/poses",), seqs=("08", "09", "10"),
                      json="eval.json", plots="eval_plots")
    main(conf)  # -> Path("eval.json")
    to_json(evaluate(conf))  # the same document, in memory, nothing written

Inputs
- ``gt`` and each ``pred`` is a pose file or a directory of ``NN.txt`` files. Directories are matched
  by file name: ``seqs`` (default: every ``NN.txt`` of the first ``pred`` directory) must exist in
  ``gt`` and in every ``pred``. A file against a directory takes the file of the same name; a file
  against a file is one pair whose key is the prediction file's stem.
- Predictions are KITTI 12-value rows, one per ground-truth frame (the devkit refuses any other
  length), or the indexed 13-value form. An indexed file that covers every frame is used as is. One
  with missing frames is refused unless ``fill_gaps``: then each missing frame holds the pose of the
  nearest earlier given frame (missing leading frames take the first given pose). A held pose is a
  standstill, so sub-sequences that touch a gap are charged for it; a warning names the number of
  missing frames. Nothing is interpolated and no sub-sequence is dropped, so the segment set stays
  the devkit's.

Everything is read and checked before anything is written: bad input raises `InputError` (one line,
file and line) and leaves no output behind.

Outputs: `format_table` (per-sequence table for one method; the paper's side-by-side layout, one
``t_err [%] / r_err [deg/m]`` pair per method, for several), the JSON of ``--json``
(``{"sequences": {seq: metrics}, "avg": {...}, "std": {...}}``; several methods:
``{"methods": {name: that}}``; NaN, e.g. for a sequence shorter than 100 m, is written as null), and
the plots of ``--plots`` (`advo.pipeline.plots.odometry`).
"""
from __future__ import annotations

import json as jsonlib
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.errors import InputError
from advo.vo import devkit
from advo.vo.pose_io import read_kitti_poses, read_poses

log = logging.getLogger(__name__)

_SEQ_FILE = re.compile(r"^\d+$")


@dataclass(frozen=True)
class EvalConfig:
    """``gt``: file or directory; ``pred``: one or more files or directories; ``seqs``: names in the
    directories (``"8"`` means ``"08"``); ``json``/``plots``: outputs; ``align``: ATE alignment
    (``"se3"``, or ``"sim3"`` for methods without metric scale); ``fill_gaps``: see the module docstring."""

    gt: str = ""
    pred: tuple[str, ...] = ()
    seqs: tuple[str, ...] | None = None
    json: str | None = None
    plots: str | None = None
    align: str = "se3"
    fill_gaps: bool = False


@dataclass
class MethodResult:
    """One prediction source: per-sequence `devkit.SequenceResult`, summary and the poses used."""

    name: str
    source: str
    sequences: dict[str, devkit.SequenceResult]
    summary: dict[str, dict[str, float]]
    poses: dict[str, np.ndarray] = field(repr=False)
    filled: dict[str, int] = field(default_factory=dict)  # seq -> frames filled by --fill-gaps


@dataclass
class Evaluation:
    conf: EvalConfig
    seqs: list[str]
    gt: dict[str, np.ndarray] = field(repr=False)
    methods: list[MethodResult]


def _seq_name(s: str) -> str:
    s = str(s).strip()
    if s.endswith(".txt"):
        s = s[:-4]
    return f"{int(s):02d}" if s.isdigit() else s


def _seq_files(folder: Path) -> list[str]:
    return sorted((p.stem for p in folder.glob("*.txt") if _SEQ_FILE.match(p.stem)), key=lambda s: (len(s), s))


def _exists(path: Path) -> Path:
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    return path


def _resolve(conf: EvalConfig) -> tuple[list[str], dict[str, Path], list[tuple[str, dict[str, Path]]]]:
    """-> (sequence keys, gt file per key, [(method name, pred file per key)])."""
    if not conf.gt:
        raise InputError("--gt: give the ground-truth pose file or directory")
    if not conf.pred:
        raise InputError("--pred: give at least one prediction file or directory")
    gt = _exists(Path(conf.gt))
    preds = [_exists(Path(p)) for p in conf.pred]
    all_dirs = gt.is_dir() and all(p.is_dir() for p in preds)
    if conf.seqs and not all_dirs:
        odd = next(p for p in [gt, *preds] if not p.is_dir())
        raise InputError(f"{odd}: --seqs selects NN.txt files in directories; this is a file")
    if all_dirs:
        if conf.seqs:
            seqs = [_seq_name(s) for s in conf.seqs]
        else:
            seqs = _seq_files(preds[0])
            if not seqs:
                raise InputError(f"{preds[0]}: no NN.txt prediction files")
        gt_files = {s: gt / f"{s}.txt" for s in seqs}
        methods = [(p.name, {s: p / f"{s}.txt" for s in seqs}) for p in preds]
    else:
        # file pairs: each prediction file is one sequence, keyed by its stem
        keys, methods = [], []
        for p in preds:
            if p.is_dir():
                if gt.is_dir():
                    raise InputError(f"{p}: a directory, while the other --pred inputs are files")
                key, f, name = gt.stem, p / gt.name, p.name  # the file of the same name
            else:
                key, f, name = p.stem, p, p.parent.name or p.stem
            keys.append(key)
            methods.append((name, {key: f}))
        if len(set(keys)) > 1:
            raise InputError(f"{conf.pred[1]}: prediction files of different sequences ({', '.join(keys)}); "
                             "use directories of NN.txt files")
        seqs = [keys[0]]
        gt_files = {seqs[0]: gt if gt.is_file() else gt / f"{seqs[0]}.txt"}
    for s in seqs:
        _exists(gt_files[s])
        for _, files in methods:
            _exists(files[s])
    names: list[str] = []
    for name, _ in methods:  # unique method names for the table
        base, k = name or "pred", 2
        while name in names or not name:
            name, k = f"{base}#{k}", k + 1
        names.append(name)
    return seqs, gt_files, [(n, f) for n, (_, f) in zip(names, methods)]


def _ranges(missing: np.ndarray, limit: int = 4) -> str:
    """Frame numbers as ranges: ``0-1, 17, 30-33``."""
    parts, start = [], None
    for k, v in enumerate(missing):
        if start is None:
            start = v
        if k + 1 == len(missing) or missing[k + 1] != v + 1:
            parts.append(f"{start}" if start == v else f"{start}-{v}")
            start = None
    return ", ".join(parts[:limit]) + (", ..." if len(parts) > limit else "")


def _row_line(path: Path, row: int) -> int:
    """1-based line number of the ``row``-th non-blank line (for error messages)."""
    k = -1
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if line.split():
            k += 1
            if k == row:
                return lineno
    return row + 1


def load_prediction(path: Path, n_gt: int, gt_path: Path, fill_gaps: bool) -> tuple[np.ndarray, int]:
    """Read a prediction for a ground truth of ``n_gt`` frames -> ((n_gt,4,4) poses, frames filled)."""
    frames, poses = read_poses(path)
    if frames is None:
        if len(poses) != n_gt:
            raise InputError(f"{path}: {len(poses)} poses, but the ground truth {gt_path} has {n_gt}: "
                             "the devkit needs one pose per frame")
        return poses, 0
    beyond = frames >= n_gt
    if beyond.any():
        r = int(np.argmax(beyond))
        raise InputError(f"{path}:{_row_line(path, r)}: frame index {frames[r]} is beyond the "
                         f"{n_gt} frames of {gt_path}")
    if len(frames) == n_gt:
        return poses, 0
    missing = np.setdiff1d(np.arange(n_gt), frames)
    what = f"{path}: indexed poses cover {len(frames)} of {n_gt} frames ({len(missing)} missing: {_ranges(missing)})"
    if not fill_gaps:
        raise InputError(f"{what}; the devkit needs one pose per frame - pass --fill-gaps to hold the "
                         "previous pose over the gaps")
    hold = np.searchsorted(frames, np.arange(n_gt), side="right") - 1
    hold[hold < 0] = 0  # leading frames take the first given pose
    log.warning("warning: %s, filled by holding the previous pose (leading frames: the first pose)", what)
    return poses[hold], int(len(missing))


def evaluate(conf: EvalConfig) -> Evaluation:
    """Read, check and evaluate everything of ``conf``; writes nothing."""
    if conf.align not in ("se3", "sim3"):
        raise InputError(f"--align: {conf.align!r}, expected se3 or sim3")
    for out, what in ((conf.json, "--json"), (conf.plots, "--plots")):
        if out is None:
            continue
        p = Path(out)
        if what == "--json" and p.is_dir():
            raise InputError(f"{p}: {what} names a directory, expected a file")
        if what == "--plots" and p.exists() and not p.is_dir():
            raise InputError(f"{p}: {what} names a file, expected a directory")
        from advo.pipeline.data.outputs import check_writable_dir, check_writable_file

        (check_writable_file if what == "--json" else check_writable_dir)(p, f"{what} output")
    seqs, gt_files, methods = _resolve(conf)
    gt = {s: read_kitti_poses(gt_files[s]) for s in seqs}
    results = []
    for name, files in methods:
        per_seq, used, filled = {}, {}, {}
        for s in seqs:
            poses, n_filled = load_prediction(files[s], len(gt[s]), gt_files[s], conf.fill_gaps)
            per_seq[s] = devkit.evaluate_sequence(gt[s], poses, align=conf.align)
            used[s] = poses
            if n_filled:
                filled[s] = n_filled
        source = str(Path(next(iter(files.values()))).parent) if len(files) > 1 else str(next(iter(files.values())))
        results.append(MethodResult(name=name, source=source, sequences=per_seq,
                                    summary=devkit.summarize(list(per_seq.values())), poses=used, filled=filled))
    return Evaluation(conf=conf, seqs=seqs, gt=gt, methods=results)


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def metrics_json(sequences: dict[str, devkit.SequenceResult]) -> dict:
    """The ``--json`` document of one method from its per-sequence results (NaN/inf -> null)."""
    summary = devkit.summarize(list(sequences.values()))
    return _clean({"sequences": {s: r.metrics() for s, r in sequences.items()},
                   "avg": dict(summary["avg"]), "std": dict(summary["std"])})


def method_json(m: MethodResult) -> dict:
    """The ``--json`` document of one method."""
    return metrics_json(m.sequences)


def to_json(ev: Evaluation) -> dict:
    if len(ev.methods) == 1:
        return method_json(ev.methods[0])
    return {"methods": {m.name: method_json(m) for m in ev.methods}}


def _f(x: float, fmt: str) -> str:
    return "-" if not math.isfinite(x) else format(x, fmt)


def format_table(ev: Evaluation) -> str:
    """Plain-text table: per sequence for one method, the paper's side-by-side layout for several."""
    lines = []
    if len(ev.methods) == 1:
        m = ev.methods[0]
        head = (f"{'seq':<6}{'frames':>7}{'segments':>9}{'t_err[%]':>10}{'r_err[deg/m]':>14}"
                f"{'r_err[deg/100m]':>16}{'ATE[m]':>9}{'RPE_t[m]':>10}{'RPE_r[deg]':>11}")
        lines += [f"{m.name}: {m.source}  vs  {ev.conf.gt}  (ATE aligned {ev.conf.align})", head]
        for s, r in m.sequences.items():
            lines.append(f"{s:<6}{r.frames:>7}{r.segments:>9}{_f(r.t_err_pct, '.3f'):>10}"
                         f"{_f(r.r_err_deg_per_m, '.4f'):>14}{_f(r.r_err_deg_per_100m, '.3f'):>16}"
                         f"{_f(r.ate_m, '.3f'):>9}{_f(r.rpe_t_m, '.4f'):>10}{_f(r.rpe_r_deg, '.4f'):>11}")
        if len(m.sequences) > 1:
            total = sum(r.segments for r in m.sequences.values())
            for key in ("avg", "std"):
                v = m.summary[key]
                lines.append(f"{key:<6}{'':>7}{total if key == 'avg' else '':>9}{_f(v['t_err_pct'], '.3f'):>10}"
                             f"{_f(v['r_err_deg_per_m'], '.4f'):>14}{_f(100 * v['r_err_deg_per_m'], '.3f'):>16}")
        return "\n".join(lines)
    width = 24
    lines.append(f"{'':<6}" + "".join(f"{m.name[:width - 2]:>{width}}" for m in ev.methods))
    lines.append(f"{'seq':<6}" + f"{'t_err[%]':>11}{'r_err[deg/m]':>13}" * len(ev.methods))
    rows = [(s, [(m.sequences[s].t_err_pct, m.sequences[s].r_err_deg_per_m) for m in ev.methods]) for s in ev.seqs]
    if len(ev.seqs) > 1:
        for key in ("avg", "std"):
            rows.append((key, [(m.summary[key]["t_err_pct"], m.summary[key]["r_err_deg_per_m"]) for m in ev.methods]))
    for label, vals in rows:
        tf = ".3f" if label == "std" else ".2f"
        lines.append(f"{label:<6}" + "".join(f"{_f(t, tf):>11}{_f(r, '.4f'):>13}" for t, r in vals))
    return "\n".join(lines)


def write_outputs(ev: Evaluation) -> Path | None:
    """Plots (if asked) and the JSON (if asked, atomically); returns the JSON path or None."""
    conf = ev.conf
    if conf.plots:
        from advo.pipeline.plots.odometry import save_plots

        save_plots(ev, Path(conf.plots))
    if conf.json:
        path = Path(conf.json)
        atomic_write_text(path, jsonlib.dumps(to_json(ev), indent=2, allow_nan=False) + "\n")
        return path
    return None


def main(conf: EvalConfig) -> Path:
    """Evaluate and write what ``conf`` asks for; returns the JSON file (``json``), else the plots folder.
    The metrics without files: ``to_json(evaluate(conf))`` (the same document the JSON file holds)."""
    if conf.json is None and conf.plots is None:
        raise InputError("eval: nothing to write (give json FILE or plots DIR); to_json(evaluate(conf)) returns the metrics")
    ev = evaluate(conf)
    path = write_outputs(ev)
    log.info("%s", format_table(ev))
    return path if path is not None else Path(conf.plots)
