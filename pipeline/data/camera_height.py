"""The camera's height over the road for the road-plane scale: given, the input's own, or KITTI's.

    height, source = camera_height(seq.path, given)

Sources, first that applies: ``given`` (``--camera-height``; checked: a finite number of metres > 0), the top-level
``camera_height_m`` of the synthetic world's ``synth_config.yaml`` in the sequence folder (the height it rendered),
else KITTI's rig (`KITTI_CAMERA_HEIGHT`). The source is a short text that
the run records beside the value.
"""
from __future__ import annotations

import math
from pathlib import Path

from advo.depth.errors import InputError

KITTI_CAMERA_HEIGHT = 1.65  # metres of KITTI's cameras over the road (Geiger et al., the recording platform)
SYNTH_CONFIG, SYNTH_KEY = "synth_config.yaml", "camera_height_m"


def check_height(value, where: str) -> float:
    """A camera height read from ``where`` -> float metres, or `InputError` naming ``where`` (0, negative, NaN, inf)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (number and math.isfinite(value) and value > 0):
        raise InputError(f"{where}: camera height must be a finite number of metres > 0, got {value!r}")
    return float(value)


def camera_height(sequence_dir: str | Path, given: float | None = None, given_source: str | None = None) -> tuple[float, str]:
    """-> (metres, source): ``given`` (with ``given_source``, else "--camera-height"), the synthetic world's rendered
    height ("SEQ/synth_config.yaml camera_height_m"), or KITTI's 1.65 m ("KITTI rig default")."""
    if given is not None:
        return check_height(given, given_source or "--camera-height"), given_source or "--camera-height"
    path = Path(sequence_dir) / SYNTH_CONFIG
    if path.is_file():
        import yaml

        try:
            saved = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            raise InputError(f"{path}: not YAML ({str(err).splitlines()[0]})") from None
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{path}: cannot read it ({err.__class__.__name__})") from None
        if isinstance(saved, dict) and SYNTH_KEY in saved:
            return check_height(saved[SYNTH_KEY], f"{path} {SYNTH_KEY}"), f"{path} {SYNTH_KEY}"
    return KITTI_CAMERA_HEIGHT, "KITTI rig default"
