"""Motion skill of runs (`advo.vo.skill`): per-frame motion against always predicting the training mean."""
from __future__ import annotations

from pathlib import Path

from .rows import rows_for


def gt_and_reference(gt_dir: Path, train_names: list[str], tests: list[str]) -> tuple[dict, dict]:
    """(name -> GT poses of ``train_names`` and ``tests``, the constant predictor: mean training motion)."""
    from advo.vo.pose_io import read_kitti_poses
    from advo.vo.skill import mean_motion

    gt = {n: read_kitti_poses(gt_dir / f"{n}.txt") for n in {*train_names, *tests}}
    return gt, mean_motion([gt[n] for n in train_names])


def split_skill(folder: Path, names: list[str], gt: dict, ref: dict) -> dict | None:
    """`advo.vo.skill` of the runs ``folder/NAME.txt`` for ``names`` against ``gt`` (name -> poses) and the
    constant predictor ``ref``, pooled over the sequences; None when none of the runs exists."""
    import numpy as np

    from advo.vo.pose_io import read_kitti_poses
    from advo.vo.skill import motion_skill, pooled_skill

    found = [n for n in names if (folder / f"{n}.txt").is_file()]
    if not found:
        return None
    per = []
    for n in found:
        pred = read_kitti_poses(folder / f"{n}.txt")
        per.append(motion_skill(pred, gt[n][: len(pred)], ref))
    counts = [len(gt[n]) - 1 for n in found]
    pooled = pooled_skill(per, counts)
    mean_pred = sum(p["forward"]["mean_pred"] * c for p, c in zip(per, counts)) / sum(counts)
    mean_gt = sum(p["forward"]["mean_gt"] * c for p, c in zip(per, counts)) / sum(counts)
    return {"sequences": found, "forward_skill": pooled["forward"], "yaw_skill": pooled["yaw"],
            "lateral_skill": pooled["lateral"], "forward_mean_pred": mean_pred, "forward_mean_gt": mean_gt,
            "yaw_correlation": float(np.nanmean([p["yaw"]["correlation"] for p in per])),
            "per_sequence": dict(zip(found, per))}


def motion_skills(work: Path, gt_dir: Path, train_names: list[str], skill_names: list[str], tests: list[str],
                  kitti: bool) -> dict:
    """Per row: `advo.vo.skill` of forward motion and yaw on the test sequences (pooled) and, for learned rows,
    on the training sequences ``skill_names``; the reference is the mean motion of all training poses."""
    gt, ref = gt_and_reference(gt_dir, train_names, tests)
    out = {"reference": {k: v.tolist() for k, v in ref.items()}, "rows": {}}
    for row in rows_for(kitti):
        entry = {}
        for split, folder, names in (("test", work / "runs" / row.key, tests),
                                     ("train", work / "runs-train" / row.key, skill_names if row.kind == "vo" else [])):
            skill = split_skill(folder, names, gt, ref)
            if skill:
                entry[split] = skill
        out["rows"][row.key] = entry
    return out
