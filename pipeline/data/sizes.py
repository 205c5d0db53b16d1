"""Image sizes as users type them: the one parser (standard library only, so the CLI can use it before
`--help`)."""
from __future__ import annotations

import re

from advo.depth.errors import InputError


def parse_size(text: str | list[str] | tuple[str, ...]) -> tuple[int, int]:
    """'640x192' (or the two words '640', '192') -> (640, 192); anything else, or a side < 1, is an
    `InputError` naming the text."""
    words = [text] if isinstance(text, str) else [str(w) for w in text]
    joined = "x".join(words) if len(words) == 2 else " ".join(words)
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", joined)
    if not m:
        raise InputError(f"--size {' '.join(words)!r}: expected WIDTHxHEIGHT, e.g. 640x192")
    width, height = int(m.group(1)), int(m.group(2))
    if width < 1 or height < 1:
        raise InputError(f"--size {' '.join(words)!r}: width and height must be >= 1")
    return width, height
