"""The shipped AD-VO training configs: one YAML per row of the paper's Table 2 (package data, `vo/configs/`).

    name        input      attention  skip-ordering  paper row
    rgb-vo      rgb        off        on             RGB-VO
    d-vo-noso   disparity  off        off            D-VO without SO
    d-vo-so     disparity  off        on             D-VO with SO
    ad-vo       disparity  on         on             AD-VO (the method)
    flow-vo     flow       off        on             optical-flow input (the P-CNN / Flowdometry role)

Beside them, ``shipped``: the recipe of the shipped weights (`pipeline/weights/vo.pt`), AD-VO with the
options beyond the paper that it was trained with (``vo/configs/shipped.yaml``).

Light module (no torch), so the CLI can list the variants before anything heavy is imported.
"""
from __future__ import annotations

from pathlib import Path

from advo.depth.errors import InputError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
VARIANTS = ("rgb-vo", "d-vo-noso", "d-vo-so", "ad-vo", "flow-vo")
SHIPPED = "shipped"  # the shipped weights' recipe


def config_path(name_or_path: str) -> Path:
    """A shipped config's YAML by name (a variant such as ``ad-vo``, or ``shipped``), or a user's YAML file by path."""
    if name_or_path in VARIANTS or name_or_path == SHIPPED:
        return CONFIG_DIR / f"{name_or_path}.yaml"
    path = Path(name_or_path)
    if path.is_file():
        return path
    raise InputError(f"{name_or_path}: neither a config file nor a shipped variant ({', '.join(VARIANTS)}) or {SHIPPED!r}")
