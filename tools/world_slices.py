"""Where the training slices of a trajectory start: one rule for every recipe script and benchmark."""
from __future__ import annotations


def slice_starts(n: int, frames: int, slices: int) -> list[int]:
    """First frames of ``slices`` slices of ``frames`` frames spread evenly along a trajectory of ``n``
    (each slice centred in its share of the drive, so no slice sits at either end)."""
    return [int((n - frames) * (s + 0.5) / slices) for s in range(slices)]
