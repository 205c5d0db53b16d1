"""``OUT/metrics.jsonl`` of a VO training run: one JSON line per logged step and per epoch.

A resumed run first drops the lines a killed run wrote after its last checkpoint (`MetricsLog.rewind`),
then appends, so the log reads as if the run had not been interrupted.
"""
from __future__ import annotations

import json
from pathlib import Path

from advo.depth.engine.atomic import atomic_write_text


class MetricsLog:
    """Appends JSON lines to ``path`` (when ``enabled``: the main rank only)."""

    def __init__(self, path: Path, enabled: bool):
        self.path, self.enabled = Path(path), enabled

    def rewind(self, step: int, epoch: int) -> None:
        """Drop the lines written after the checkpoint at (``step``, ``epoch``): step lines beyond ``step``,
        epoch lines beyond ``epoch``, and a line cut by the kill."""
        if not (self.enabled and self.path.is_file()):
            return
        lines = [line for line in self.path.read_text().splitlines() if line.strip()]
        keep = []
        for line in lines:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if ("step" in record and record["step"] <= step) or ("step" not in record and record.get("epoch", 0) <= epoch):
                keep.append(line)
        if len(keep) != len(lines):
            atomic_write_text(self.path, "".join(line + "\n" for line in keep))

    def write(self, **record) -> None:
        if self.enabled:
            with open(self.path, "a") as handle:
                handle.write(json.dumps({k: (round(v, 8) if isinstance(v, float) else v) for k, v in record.items()}) + "\n")
