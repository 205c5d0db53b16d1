"""Plots of ``advo eval --plots DIR`` (matplotlib Agg, imported only here).

Per sequence ``SEQ``:
- ``SEQ_trajectory.png``: x-z plane (bird's eye, the KITTI camera's y axis points down) of the
  ground truth and every method, start marked, like AD-VO's Fig. 3;
- ``SEQ_errors.png``: translation error [%] and rotation error [deg/m] against sub-sequence length
  [m] and against speed [km/h], with the devkit's bins (`advo.vo.devkit.errors_by_length`,
  `errors_by_speed`; a bin needs at least 3 sub-sequences).
With several sequences also ``all_errors.png``, the same over the pooled sub-sequences.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_open
from advo.vo import devkit

_GT_STYLE = dict(color="black", lw=1.5, label="ground truth")


def _figure(w: float, h: float):
    # a bare Figure renders through Agg and never touches pyplot's global backend state
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100)


def _save(fig, path: Path) -> Path:
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", bbox_inches="tight")
    return path


def plot_trajectory(path: Path, seq: str, gt: np.ndarray | None, preds: dict[str, np.ndarray]) -> Path:
    """x-z trajectories of ``gt`` (N,4,4) and each prediction (N,4,4) -> PNG at ``path``.

    ``gt=None`` (an input without ground truth) plots the predictions alone, each labelled by its name,
    and says so in the title; nothing is labelled "ground truth" then.
    """
    if gt is None and not preds:
        raise ValueError("plot_trajectory: nothing to plot (no ground truth, no prediction)")
    fig = _figure(6, 6)
    ax = fig.add_subplot(1, 1, 1)
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], **_GT_STYLE)
    for name, p in preds.items():
        ax.plot(p[:, 0, 3], p[:, 2, 3], lw=1.2, label=name)
    start = gt if gt is not None else next(iter(preds.values()))
    ax.plot(start[0, 0, 3], start[0, 2, 3], "ks", ms=6, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(f"sequence {seq}" + ("" if gt is not None else " (no ground truth)"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_estimate(path: Path, seq: str, poses: np.ndarray, label: str = "advo (estimate)") -> Path:
    """An estimate (N,4,4) alone, labelled as the estimate: the trajectory picture of an input without
    ground truth."""
    return plot_trajectory(path, seq, None, {label: poses})


def plot_errors(path: Path, title: str, errors: dict[str, devkit.SegmentErrors]) -> Path:
    """Devkit-style error curves (vs length and vs speed) of each method -> PNG at ``path``."""
    fig = _figure(10, 7)
    axes = fig.subplots(2, 2)
    for name, seg in errors.items():
        L, tl, rl = devkit.errors_by_length(seg)
        S, ts, rs = devkit.errors_by_speed(seg)
        axes[0, 0].plot(L, 100 * tl, "o-", label=name)
        axes[0, 1].plot(L, np.degrees(rl), "o-", label=name)
        axes[1, 0].plot(3.6 * S, 100 * ts, "o-", label=name)
        axes[1, 1].plot(3.6 * S, np.degrees(rs), "o-", label=name)
    labels = [("path length [m]", "translation error [%]"), ("path length [m]", "rotation error [deg/m]"),
              ("speed [km/h]", "translation error [%]"), ("speed [km/h]", "rotation error [deg/m]")]
    for ax, (xl, yl) in zip(axes.ravel(), labels):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def save_plots(ev, out_dir: Path) -> list[Path]:
    """All plots of an `advo.pipeline.stages.evaluate.Evaluation` into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for s in ev.seqs:
        written.append(plot_trajectory(out_dir / f"{s}_trajectory.png", s, ev.gt[s],
                                       {m.name: m.poses[s] for m in ev.methods}))
        written.append(plot_errors(out_dir / f"{s}_errors.png", f"sequence {s}",
                                   {m.name: m.sequences[s].errors for m in ev.methods}))
    if len(ev.seqs) > 1:
        pooled = {m.name: devkit.concat_errors([m.sequences[s].errors for s in ev.seqs]) for m in ev.methods}
        written.append(plot_errors(out_dir / "all_errors.png", f"sequences {', '.join(ev.seqs)}", pooled))
    return written
