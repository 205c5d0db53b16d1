"""Range checks of config values, shared by every stage's frozen config (``__post_init__``).

    check_ranges(self, {"batch_size": ">=1", "workers": ">=0", "cloud.voxel_size": ">0"})

A count of 0 or a negative size then fails where the config is built, for the CLI and for library
users alike, with one line naming the key and the value (`InputError`), instead of a traceback deep in
a DataLoader or OpenCV. ``None`` means "not set" and passes; NaN and infinity never pass. Light module
(no torch), so the CLI can build configs before any heavy import.
"""
from __future__ import annotations

import math
from typing import Any

from advo.depth.errors import InputError

# rule -> (test, text)
_RULES = {
    ">=0": (lambda v: v >= 0, ">= 0"),
    ">=1": (lambda v: v >= 1, ">= 1"),
    ">=2": (lambda v: v >= 2, ">= 2"),
    ">0": (lambda v: v > 0, "> 0"),
}


def check_value(name: str, value: Any, rule: str) -> None:
    """Raise `InputError` ``"NAME = VALUE: must be RULE"`` unless ``value`` is None or a finite number passing ``rule``."""
    if value is None:
        return
    test, text = _RULES[rule]
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (number and math.isfinite(value) and test(value)):
        raise InputError(f"{name} = {value!r}: must be a number {text}")


def check_ranges(conf: Any, rules: dict[str, str], prefix: str = "") -> None:
    """`check_value` for each dotted attribute of ``conf`` in ``rules`` (``{"cloud.stride": ">=1"}``)."""
    for key, rule in rules.items():
        value = conf
        for part in key.split("."):
            value = getattr(value, part)
        check_value(prefix + key, value, rule)
