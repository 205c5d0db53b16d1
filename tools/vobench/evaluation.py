"""The devkit evaluation of every row, the paper's ordering check and the GT-path-length scale diagnostic."""
from __future__ import annotations

import math
from pathlib import Path

from .plots import plot_fig3
from .rows import rows_for
from .sequences import TEST_SEQS
from .state import State, clock
from .tables import as_float

ORDERING = ("ad-vo", "d-vo-so", "d-vo-noso")  # expected: translation error increasing along this tuple
SHORT = {"ad-vo": "AD-VO", "d-vo-so": "D-VO (SO)", "d-vo-noso": "D-VO (no SO)"}


def check_ordering(methods: dict[str, dict], keys=ORDERING, seqs=TEST_SEQS) -> dict:
    """Does avg translation error increase along ``keys`` (AD-VO < D-VO SO < D-VO no SO)?

    Returns {"holds": True | False | None (not checkable), "text": one line, "values": {key: avg t_err},
    "per_sequence": {seq: True | False | None}}.
    """
    def t_of(m: dict | None) -> float:
        return as_float((m or {}).get("t_err_pct"))

    values = {k: t_of((methods.get(k) or {}).get("avg")) for k in keys}
    per_seq = {}
    for s in seqs:
        v = [t_of(((methods.get(k) or {}).get("sequences") or {}).get(s)) for k in keys]
        per_seq[s] = None if not all(map(math.isfinite, v)) else all(a < b for a, b in zip(v, v[1:]))
    missing = [k for k, v in values.items() if not math.isfinite(v)]
    expr = " < ".join(SHORT.get(k, k) for k in keys)
    if missing:
        return {"holds": None, "values": values, "per_sequence": per_seq,
                "text": f"{expr}: cannot be checked, no avg t_err for {', '.join(missing)}"}
    shown = ", ".join(f"{SHORT.get(k, k)} {values[k]:.2f} %" for k in keys)
    holds = all(values[a] < values[b] for a, b in zip(keys, keys[1:]))
    broken = [f"{SHORT.get(a, a)} >= {SHORT.get(b, b)}" for a, b in zip(keys, keys[1:]) if not values[a] < values[b]]
    text = f"{expr} in avg translation error: {'HOLDS' if holds else 'does NOT hold'} ({shown}" + \
           ("" if holds else f"; {', '.join(broken)}") + ")"
    return {"holds": holds, "values": values, "per_sequence": per_seq, "text": text}


def evaluate_rows(state: State, work: Path, gt_dir: Path, tests: list[str], kitti: bool):
    """`advo eval` of every row against ``gt_dir`` (always redone: cheap), with WORK/eval/ (JSON, plots, the
    paper's Fig. 3); returns the methods' JSON (`advo.pipeline.stages.evaluate.to_json`)."""
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate, to_json, write_outputs

    rows = rows_for(kitti)
    t0 = clock()
    ev = evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(work / "runs" / r.key) for r in rows), seqs=tuple(tests),
                             json=str(work / "eval" / "eval.json"), plots=str(work / "eval")))
    write_outputs(ev)
    plot_fig3(ev, work / "eval" / "fig3_xz.png")
    state.record("eval", t0, frames=sum(len(ev.gt[s]) for s in tests))
    return to_json(ev)["methods"]


def scale_to_gt_path(pred, gt):
    """``pred`` (N, 4, 4) T_w_cam with every translation scaled by GT path length / predicted path length
    over the first N frames of ``gt``: every relative translation scales by the same factor, rotations stay.
    Returns (scaled poses, factor). A diagnostic (it uses the ground truth), not a method."""
    import numpy as np

    n = len(pred)
    length = lambda p: float(np.linalg.norm(np.diff(p[:, :3, 3], axis=0), axis=1).sum())
    factor = length(gt[:n]) / max(length(pred), 1e-12)
    scaled = np.array(pred, dtype=np.float64, copy=True)
    scaled[:, :3, 3] *= factor
    return scaled, factor


def evaluate_scaled(work: Path, gt_dir: Path, tests: list[str], kitti: bool) -> dict:
    """Every row's 08-10 runs with its scale taken from the GT path length of each sequence
    (WORK/runs-scaled/ROW/SEQ.txt, always redone), evaluated: does a row lose to another only by scale?
    Returns {"methods": {key: method_json}, "factors": {key: {seq: factor}}, "ordering": check_ordering}."""
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate, to_json
    from advo.vo.pose_io import read_kitti_poses, write_kitti_poses

    rows = [r for r in rows_for(kitti) if (work / "runs" / r.key).is_dir()]
    gt = {seq: read_kitti_poses(gt_dir / f"{seq}.txt") for seq in tests}
    factors = {}
    for row in rows:
        out = work / "runs-scaled" / row.key
        out.mkdir(parents=True, exist_ok=True)
        factors[row.key] = {}
        for seq in tests:
            scaled, f = scale_to_gt_path(read_kitti_poses(work / "runs" / row.key / f"{seq}.txt"), gt[seq])
            write_kitti_poses(out / f"{seq}.txt", scaled)
            factors[row.key][seq] = round(f, 4)
    ev = evaluate(EvalConfig(gt=str(gt_dir), pred=tuple(str(work / "runs-scaled" / r.key) for r in rows), seqs=tuple(tests)))
    methods = to_json(ev)["methods"] if len(rows) > 1 else {rows[0].key: to_json(ev)}
    return {"methods": methods, "factors": factors, "ordering": check_ordering(methods)}
