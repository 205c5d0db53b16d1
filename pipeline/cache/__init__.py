"""Stage two: the disparity cache (``advo cache``) and the disparity sources AD-VO reads.

- `CacheConfig`, `main(conf) -> Path` (`writer`): fill ``OUT/disp-<sha12>-<W>x<H>[-pp]-<precision>``,
  resumable after a kill at any moment, sharded over torchrun ranks.
- `DisparityCache(path).sequence("08")[i] -> float32 (H, W)` (`reader`): memory-mapped float16 NPY.
- `LiveDisparity(ckpt, data_root).sequence("08")[i]` (`live`): the same interface, computed on demand.
- On-disk layout and the format version: `layout`.

`DisparityCache` needs only numpy; the torch-backed names are imported on first use.
"""
from pipeline.cache.config import CacheConfig
from pipeline.cache.layout import FORMAT_VERSION
from pipeline.cache.reader import CachedSequence, DisparityCache

__all__ = ["CacheConfig", "DisparityCache", "CachedSequence", "LiveDisparity", "main", "FORMAT_VERSION"]


def __getattr__(name):
    if name == "main":
        from pipeline.cache.writer import main

        return main
    if name in ("LiveDisparity", "LiveSequence"):
        from pipeline.cache import live

        return getattr(live, name)
    raise AttributeError(f"module 'pipeline.cache' has no attribute {name!r}")
