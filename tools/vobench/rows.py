"""The rows of the benchmark's table: classical baselines, learned VO rows, the constant reference."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .profiles import Profile


@dataclass(frozen=True)
class Row:
    key: str  # run folder name, plot legend
    label: str  # table row
    kind: str  # "baseline" | "vo"
    variant: str = ""  # shipped VO config (vo/variants.py) or baseline scale ("gt" | "disparity")
    source: str = "cache"  # disparity VO rows: "cache" or "oracle"


ROWS = (
    Row("classical-gt", "Classical mono VO, scale from GT position range (VISO2-M's role)", "baseline", "gt"),
    Row("classical-disp", "Classical mono VO, scale from cached disparity (no GT)", "baseline", "disparity"),
    Row("rgb-vo", "RGB-VO (RGB, SO, no attention)", "vo", "rgb-vo"),
    Row("d-vo-noso", "D-VO (disparity, no SO, no attention)", "vo", "d-vo-noso"),
    Row("d-vo-so", "D-VO (disparity, SO, no attention)", "vo", "d-vo-so"),
    Row("ad-vo", "**AD-VO** (disparity, SO, attention)", "vo", "ad-vo"),
    Row("flow-vo", "Flow-VO (Farneback flow, SO; P-CNN-style)", "vo", "flow-vo"),
    Row("ad-vo-oracle", "AD-VO on oracle disparity (exact depth; upper bound)", "vo", "ad-vo", "oracle"),
    # Not a method: what a net that ignores its input would do at best (the floor a learned row must beat).
    Row("constant", "Constant motion: the training set's mean frame-to-frame motion, every frame (no input)", "reference"),
)
LABELS = {r.key: r.label for r in ROWS}


def rows_for(kitti: bool) -> list[Row]:
    """The rows a run has: no oracle on real KITTI (it has no exact depth)."""
    return [r for r in ROWS if not (kitti and r.source == "oracle")]


def learned_rows(kitti: bool) -> list[Row]:
    """The learned VO rows of `rows_for` ``kitti``."""
    return [r for r in rows_for(kitti) if r.kind == "vo"]


def vo_inputs(row: Row, data: Path, cache_dir: Path):
    """Where a learned row reads its frames: the cache, the oracle (exact depth) or the images."""
    from advo.pipeline.sources.vo_inputs import VOInputs

    if row.source == "oracle":
        return VOInputs(oracle=str(data))
    if row.variant in ("rgb-vo", "flow-vo"):
        return VOInputs(data=str(data))
    return VOInputs(cache=str(cache_dir), data=str(data))


def vo_train_conf(row: Row, prof: Profile, names: list[str], tests: list[str], device: str):
    """The `VOTrainConfig` of a learned row: its shipped variant with the profile's schedule."""
    from advo.depth.engine.config import resolve_config
    from advo.vo.train import VOTrainConfig
    from advo.vo.variants import config_path

    overrides = dict(prof.vo_overrides)
    if not per_frame_input(row):
        # Time reversal needs each frame's own input; a flow row's input is the pair itself (the flow of the
        # reversed pair is another image), so that row trains forwards only (`reversal_note` says so).
        overrides.pop("time_reversal", None)
    return resolve_config(VOTrainConfig, config_path(row.variant), {
        "net.input_size": prof.size, "epochs": prof.vo_epochs, "batch_size": prof.vo_batch,
        "optim.lr": prof.vo_lr, "optim.lr_step_epochs": prof.vo_lr_step,
        "data.train": tuple(names), "data.test": tuple(tests), "data.num_workers": prof.workers, "device": device,
    } | overrides)


def per_frame_input(row: Row) -> bool:
    """Whether a learned row's net reads each frame on its own (siamese), so pairs can also be read backwards."""
    from advo.depth.engine.config import resolve_config
    from advo.vo.train import VOTrainConfig
    from advo.vo.variants import config_path

    return resolve_config(VOTrainConfig, config_path(row.variant)).net.siamese


def reversal_note(prof: Profile, kitti: bool) -> str | None:
    """The rows that train without `--vo-set time_reversal=true` although it was asked for (or None)."""
    if not dict(prof.vo_overrides).get("time_reversal"):
        return None
    left = [r.label.split(" (")[0] for r in learned_rows(kitti) if not per_frame_input(r)]
    return (f"time reversal applies to the per-frame rows only: {', '.join(left)} reads the flow of each pair, "
            "so it trains forwards only") if left else None
