"""A short rendered synthetic sequence shared by the cloud and baseline tests (rendered once per run).

12 frames of the synthetic world along the start of KITTI 04 (a road driven once; KITTI 00's loop
brings back the road of a later pass, higher by the ground truth's vertical drift), 320 x 96, as
``ROOT/sequences/04`` + ``ROOT/poses/04.txt``.
"""
from __future__ import annotations

from pathlib import Path

from _paths import SHARED  # noqa: E402
SEQ, FRAMES, SIZE = "04", 12, (320, 96)


def synth_short(tmp_path_factory) -> Path:
    from advo.pipeline.synth import SynthConfig, main

    root = tmp_path_factory.getbasetemp() / f"synth{SEQ}_{SIZE[0]}x{SIZE[1]}_{FRAMES}"
    if not (root / "sequences" / SEQ / "depth_2" / f"{FRAMES - 1:06d}.png").is_file():  # the last file written
        main(SynthConfig(out=str(root), seq=SEQ, trajectory=str(SHARED / "kitti" / "poses" / f"{SEQ}.txt"),
                         frames=FRAMES, size=SIZE, workers=1))
    return root
