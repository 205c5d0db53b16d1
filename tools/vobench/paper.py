"""The paper's Tables 1-2 (../shared/ADVO.md): REAL KITTI 08/09/10, avg, std as (t_err %, r_err deg/m)."""
from __future__ import annotations

from .sequences import TEST_SEQS

PAPER = {
    "VISO2-M (scale from GT position range)": ((26.213, 0.0247), (4.09, 0.0124), (60.02, 0.0669), (24.91, 0.0266), (15.305, 0.015)),
    "SVR-VO": ((15.42, 0.0363), (10.50, 0.0445), (21.97, 0.0545), (15.02, 0.0401), (3.165, 0.0061)),
    "Flowdometry": ((9.98, 0.0544), (12.64, 0.0804), (11.65, 0.0728), (10.77, 0.0623), (1.136, 0.0113)),
    "P-CNN VO": ((7.60, 0.0187), (6.75, 0.0252), (21.23, 0.0405), (8.96, 0.0235), (4.689, 0.0067)),
    "RGB-VO (RGB input, SO, no attention)": ((14.39, 0.0452), (9.59, 0.0397), (19.18, 0.0438), (13.83, 0.0438), (2.718, 0.0023)),
    "D-VO (disparity, no SO, no attention)": ((16.41, 0.0547), (13.70, 0.0417), (18.48, 0.0954), (16.02, 0.0562), (1.407, 0.0147)),
    "D-VO (disparity, SO, no attention)": ((13.36, 0.0478), (8.79, 0.0365), (14.36, 0.0671), (12.44, 0.0474), (1.995, 0.0083)),
    "**AD-VO** (disparity, SO, attention)": ((9.21, 0.0341), (7.43, 0.0320), (7.26, 0.0317), (8.59, 0.0334), (0.868, 0.001)),
}
# our row key -> the paper's row, for the ordering check on the paper's own numbers
PAPER_KEYS = {"ad-vo": "**AD-VO** (disparity, SO, attention)", "d-vo-so": "D-VO (disparity, SO, no attention)",
              "d-vo-noso": "D-VO (disparity, no SO, no attention)"}


def paper_methods() -> dict[str, dict]:
    """`PAPER` in `advo.pipeline.stages.evaluate.method_json`'s schema (sequences / avg / std)."""
    out = {}
    for name, (*per_seq, avg, std) in PAPER.items():
        out[name] = {"sequences": {s: {"t_err_pct": t, "r_err_deg_per_m": r} for s, (t, r) in zip(TEST_SEQS, per_seq)},
                     "avg": {"t_err_pct": avg[0], "r_err_deg_per_m": avg[1]},
                     "std": {"t_err_pct": std[0], "r_err_deg_per_m": std[1]}}
    return out
