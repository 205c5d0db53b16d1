"""The paper's Fig. 3 of a run (the devkit's own per-sequence plots come from `advo eval`)."""
from __future__ import annotations

from pathlib import Path


def plot_fig3(ev, path: Path) -> Path:
    """The paper's Fig. 3: x-z trajectories of every row and the ground truth, one panel per sequence.
    Each panel's view is the ground truth's extent plus a margin, so a diverging row leaves the view
    instead of shrinking the ground truth to a dot (the per-sequence PNGs show everything)."""
    import numpy as np
    from matplotlib.figure import Figure

    from advo.depth.engine.atomic import atomic_open

    fig = Figure(figsize=(6 * len(ev.seqs), 6.5), dpi=100)
    axes = fig.subplots(1, len(ev.seqs), squeeze=False)[0]
    for ax, s in zip(axes, ev.seqs):
        gt = ev.gt[s]
        for m in ev.methods:
            style = {"ls": "--", "color": "grey"} if m.name == "constant" else {}
            ax.plot(m.poses[s][:, 0, 3], m.poses[s][:, 2, 3], lw=1.1, label=m.name, **style)
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], color="black", lw=1.8, label="ground truth")
        ax.plot(gt[0, 0, 3], gt[0, 2, 3], "ks", ms=6)
        lo, hi = gt[:, [0, 2], 3].min(axis=0), gt[:, [0, 2], 3].max(axis=0)
        half = max(float(np.max(hi - lo)) * 0.7, 20.0)
        mid = (lo + hi) / 2
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"sequence {s} ({len(gt)} frames)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", bbox_inches="tight")
    return path
