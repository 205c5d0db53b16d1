"""The KITTI odometry split of the benchmark: 00-07 to train on, 08-10 to test, read from ../shared."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
TRAIN_SEQS = ("00", "01", "02", "03", "04", "05", "06", "07")
TEST_SEQS = ("08", "09", "10")


def kitti_lengths() -> dict[str, int]:
    """Frames of KITTI odometry 00-10 (the ground-truth pose files' rows)."""
    out = {}
    for s in TRAIN_SEQS + TEST_SEQS:
        with open(SHARED / "kitti" / "poses" / f"{s}.txt") as handle:
            out[s] = sum(1 for line in handle if line.strip())
    return out


def check_kitti(root: Path) -> None:
    """Raise `InputError` unless ``root`` holds the odometry layout with colour images and poses of 00-10."""
    from advo.depth.errors import InputError

    for s in TRAIN_SEQS + TEST_SEQS:
        for need in (root / "sequences" / s / "image_2", root / "sequences" / s / "image_3",
                     root / "sequences" / s / "calib.txt", root / "poses" / f"{s}.txt"):
            if not need.exists():
                raise InputError(f"{need}: missing (--kitti needs the odometry layout with colour images and poses of 00-10)")
