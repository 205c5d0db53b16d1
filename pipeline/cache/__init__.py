"""Stage two: the disparity cache (``advo cache``), its on-disk format, its writer and its reader.

- `CacheConfig`, `main(conf) -> Path` (`writer`): fill ``OUT/disp-<sha12>-<W>x<H>[-pp]-<precision>``,
  resumable after a kill at any moment, sharded over torchrun ranks.
- `DisparityCache(path).sequence("08")[i] -> float32 (H, W)` (`reader`): memory-mapped float16 NPY.
- On-disk layout and the format version: `layout`; frames through the network: `frames`, `model`
  (shared with the live source, `advo.pipeline.sources.live.LiveDisparity`, which gives the same values).

`DisparityCache` needs only numpy; `main` (the writer, torch-backed) is imported on first use.
"""
from advo.pipeline.cache.config import CacheConfig
from advo.pipeline.cache.layout import FORMAT_VERSION
from advo.pipeline.cache.reader import CachedSequence, DisparityCache

__all__ = ["CacheConfig", "DisparityCache", "CachedSequence", "main", "FORMAT_VERSION"]


def __getattr__(name):
    if name == "main":
        from advo.pipeline.cache.writer import main

        return main
    raise AttributeError(f"module 'advo.pipeline.cache' has no attribute {name!r}")
