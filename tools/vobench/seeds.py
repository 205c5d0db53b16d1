"""Several runs of the benchmark (e.g. one per ``--vo-set seed=K``) -> mean +- std of every row.

The paper's ordering is stated only where it holds beyond the spread: AD-VO's mean plus its std below
D-VO (SO)'s mean minus its std, and so on (`ordering_beyond_spread`).
"""
from __future__ import annotations

import json
import statistics
from pathlib import Path

from .rows import LABELS

ORDER = ("ad-vo", "d-vo-so", "d-vo-noso")  # the paper's claim: t_err increases along this order


def load_reports(works: list[str | Path]) -> list[dict]:
    """Each WORK/report.json (a one-line error naming the file when one is missing or unreadable)."""
    from advo.depth.errors import InputError

    reports = []
    for work in works:
        path = Path(work) / "report.json"
        try:
            reports.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as err:
            raise InputError(f"{path}: no benchmark report ({err.__class__.__name__})") from None
    if len(reports) < 2:
        raise InputError(f"--combine needs at least 2 runs, got {len(reports)}")
    return reports


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (n - 1; 0 for one value)."""
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def row_statistics(reports: list[dict], metric: str = "t_err_pct") -> dict[str, tuple[float, float, int]]:
    """Row key -> (mean, std, runs) of the row's avg ``metric`` over 08-10, for rows present in every report."""
    keys = [k for k in reports[0]["table"] if all(k in r["table"] for r in reports)]
    return {k: (*mean_std([float(r["table"][k]["avg"][metric]) for r in reports]), len(reports)) for k in keys}


def ordering_beyond_spread(stats: dict[str, tuple[float, float, int]]) -> dict[str, bool | None]:
    """For each consecutive pair of `ORDER`: True when the first is below the second beyond both spreads,
    False when it is above beyond them, None when the spreads overlap (or a row is missing)."""
    out = {}
    for a, b in zip(ORDER, ORDER[1:]):
        if a not in stats or b not in stats:
            out[f"{a} < {b}"] = None
            continue
        (ma, sa, _), (mb, sb, _) = stats[a], stats[b]
        out[f"{a} < {b}"] = True if ma + sa < mb - sb else False if ma - sa > mb + sb else None
    return out


def combined_markdown(reports: list[dict], works: list[str]) -> str:
    """The seeds table: every row's avg t_err and r_err as mean +- std, and the ordering check."""
    t, r = row_statistics(reports, "t_err_pct"), row_statistics(reports, "r_err_deg_per_m")
    overrides = [dict(map(tuple, rep["profile"].get("vo_overrides", []))) for rep in reports]
    lines = [f"# Benchmark over {len(reports)} runs: {', '.join(works)}", "",
             "Runs' VO settings: " + "; ".join(", ".join(f"{k}={v}" for k, v in o.items()) or "profile defaults" for o in overrides), "",
             "| method | avg t_err % (mean +- std) | avg r_err deg/m (mean +- std) | per run t_err % |",
             "|---|---|---|---|"]
    for key, (mean, std, _) in t.items():
        per_run = " / ".join(f"{float(rep['table'][key]['avg']['t_err_pct']):.2f}" for rep in reports)
        lines.append(f"| {LABELS.get(key, key)} | {mean:.2f} +- {std:.2f} | {r[key][0]:.4f} +- {r[key][1]:.4f} | {per_run} |")
    lines += ["", "Paper's ordering, stated only beyond the spread (mean +- std):"]
    for pair, holds in ordering_beyond_spread(t).items():
        lines.append(f"- {pair}: " + {True: "holds", False: "reversed", None: "within the spread (not stated)"}[holds])
    return "\n".join(lines) + "\n"


# What every seed of one run shares: the world, the depth net and its cache (WORK/<name>), and the rows
# that train no VO net (WORK/runs/<row>). Only the learned rows retrain with each seed.
SHARED_FOLDERS = ("data", "depth", "cache")
SHARED_RUNS = ("classical-gt", "classical-disp")


def base_seed(prof) -> int:
    """The VO seed of a profile: its ``--vo-set seed=K`` override, else VOTrainConfig's default."""
    from advo.vo.train import VOTrainConfig

    return int(dict(prof.vo_overrides).get("seed", VOTrainConfig.seed))


def with_seed(prof, seed: int):
    """``prof`` whose learned rows train with ``seed`` (its other --vo-set overrides kept)."""
    from dataclasses import replace

    return replace(prof, vo_overrides=tuple(sorted({**dict(prof.vo_overrides), "seed": int(seed)}.items())))


def seed_work(work: Path, seed: int) -> Path:
    """WORK/seeds/seed-K for another seed of the run in ``work``: relative links to the run's shared folders
    and classical rows (so WORK can move), made once; returns the folder."""
    from advo.depth.errors import InputError

    out = work / "seeds" / f"seed-{seed}"
    (out / "runs").mkdir(parents=True, exist_ok=True)
    links = [(out / name, Path("..", "..", name), work / name) for name in SHARED_FOLDERS]
    links += [(out / "runs" / row, Path("..", "..", "..", "runs", row), work / "runs" / row) for row in SHARED_RUNS]
    for link, target, source in links:
        if not source.exists():
            continue  # e.g. WORK/data on real KITTI (the data is --kitti's root)
        if link.is_symlink() and link.resolve() == source.resolve():
            continue
        if link.exists() or link.is_symlink():
            raise InputError(f"{link}: expected a link to {source} (delete {out} to start this seed over)")
        link.symlink_to(target, target_is_directory=True)
    return out
