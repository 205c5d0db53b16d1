"""Warnings about inputs that run but may give a poor result, from cheap statistics of a few frames.

    for line in input_warnings(seq, cam):
        log.warning(line)

Each warning is one line: what was seen and why the result may suffer. Checked on the first, middle and
last frame (a few milliseconds): the image size, the raw bit depth of the first file, the contrast and
the correlation of neighbouring pixels (a photograph's neighbours are alike; pure noise's are not).
A video decoded short of its container's frame count is `advo.pipeline.data.video`'s warning.
"""
from __future__ import annotations

import numpy as np

MIN_SIDE = 32  # pixels: smaller frames hold too little for the depth net and the tracker
MIN_CONTRAST = 2.0  # grey-level standard deviation (0..255) below which a frame is blank
MIN_NEIGHBOUR_CORRELATION = 0.3  # neighbouring pixels of photographs correlate far above this; noise's near 0
TWELVE_BIT = 4096


def size_warning(where: str, width: int, height: int) -> str | None:
    if min(width, height) < MIN_SIDE:
        return (f"{where}: frames are {width}x{height}, under {MIN_SIDE} px a side: the depth net and the tracker "
                "see too little detail; the trajectory may be poor")
    return None


def bit_depth_warning(where: str, raw: np.ndarray) -> str | None:
    """``raw``: a frame as stored (cv2.IMREAD_UNCHANGED). A 16-bit file whose values stay below 4096 holds a
    12-bit image; read as 8 bits (the top byte) it is nearly black."""
    if raw.dtype == np.uint16 and int(raw.max()) < TWELVE_BIT:
        return (f"{where}: a 16-bit image whose values stay below {TWELVE_BIT} (12-bit data?): read as 8 bits its "
                f"brightest pixel is {int(raw.max()) >> 8} of 255, nearly black; scale it to the 16-bit range or "
                "store 8-bit frames")
    return None


def neighbour_correlation(grey: np.ndarray) -> float:
    """Correlation of horizontally adjacent pixels of a (H, W) grey frame (1 for a constant frame)."""
    a = grey[:, :-1].astype(np.float64).ravel()
    b = grey[:, 1:].astype(np.float64).ravel()
    sa, sb = a.std(), b.std()
    if sa == 0 or sb == 0:
        return 1.0
    return float(((a - a.mean()) * (b - b.mean())).mean() / (sa * sb))


def content_warning(where: str, rgb: np.ndarray) -> str | None:
    """(H, W, 3) uint8 RGB frame: blank (no contrast) or noise-like (uncorrelated neighbours)."""
    grey = rgb.astype(np.float32).mean(axis=2)
    if grey.shape[1] < 2:
        return None
    if float(grey.std()) < MIN_CONTRAST:
        return (f"{where}: the frame is nearly uniform (grey-level spread {float(grey.std()):.1f} of 255): "
                "nothing to track or to read depth from; the trajectory may be poor")
    corr = neighbour_correlation(grey)
    if corr < MIN_NEIGHBOUR_CORRELATION:
        return (f"{where}: the frame looks like noise (neighbouring pixels correlate {corr:.2f}, photographs "
                "far above 0.5): no trackable structure; the trajectory may be poor")
    return None


def input_warnings(seq, cam: int) -> list[str]:
    """One line per problem seen in camera ``cam`` of ``seq`` (a `advo.pipeline.data.kitti.Sequence`)."""
    import cv2

    n = len(seq)
    if n == 0:
        return []
    out = []
    first = seq.image_path(0, cam)
    raw = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return []  # the readers say why, in one line, when the frame is used
    out.append(size_warning(str(first.parent), raw.shape[1], raw.shape[0]))
    out.append(bit_depth_warning(str(first), raw))
    for i in sorted({0, n // 2, n - 1}):
        try:
            line = content_warning(str(seq.image_path(i, cam)), seq.image(i, cam))
        except Exception:  # an unreadable frame is the readers' one-line error, not a warning
            line = None
        if line:
            out.append(line)
            break  # one such line is enough
    return [w for w in out if w]
