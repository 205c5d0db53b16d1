"""`CacheConfig`: everything `advo cache` needs, frozen; saved as ``config.yaml`` in the cache directory."""
from __future__ import annotations

from dataclasses import dataclass

from advo.depth.engine.ranges import check_ranges


@dataclass(frozen=True)
class CacheConfig:
    """Stage two: run the depth network over KITTI frames and store the disparities.

    ``size`` is the stored (W, H); None keeps the network's output size (its input size). ``batch_size``
    is also the chunk: the unit of resume and of sharding, so it is fixed per sequence once a run has
    started (a resumed run keeps the chunk it began with). ``threads`` None: torch's default.
    """

    ckpt: str = ""                      # depth checkpoint (advo-ckpt, kind "depth")
    data: str = ""                      # KITTI root (odometry or raw layout)
    seqs: tuple[str, ...] = ()          # empty: every ROOT/sequences/* folder
    out: str = "cache"                  # parent folder; the cache goes in OUT/disp-<sha12>-<W>x<H>[-pp]-<precision>
    cams: tuple[int, ...] = (2,)        # 2 = left colour camera, 3 = right
    size: tuple[int, int] | None = None  # stored (W, H); None = network size
    post_process: bool = True           # Godard's flip-and-blend (2x the net); as `advo run`, which feeds the VO
    batch_size: int = 8
    workers: int = 2                    # image-decoding DataLoader workers (0 = decode in the main process)
    device: str = "auto"
    threads: int | None = None
    channels_last: bool = True
    precision: str = "auto"             # auto|fp32|bf16|fp16 (depth.engine.precision); part of the cache name
    sync_seconds: float = 1.0           # fsync + resume bitmap at most this often (work redone after a kill)

    def __post_init__(self) -> None:
        check_ranges(self, {"batch_size": ">=1", "workers": ">=0", "threads": ">=0", "sync_seconds": ">=0"})
