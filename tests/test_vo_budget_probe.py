"""tools/vo_budget_probe.py without training: it refuses work folders that are not a finished synthetic
benchmark run (one line, exit 2, nothing written), rebuilds the run's profile, and formats its table."""
from __future__ import annotations

import importlib.util
import json
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def probe():
    tools = str(REPO / "tools")
    sys.path.insert(0, tools)
    spec = importlib.util.spec_from_file_location("vo_budget_probe", REPO / "tools" / "vo_budget_probe.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["vo_budget_probe"] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop("vo_budget_probe", None)
        sys.modules.pop("benchmark_vo", None)
        sys.path.remove(tools)


def _write_run(work: Path, bench, report: bool = True, kitti=None) -> None:
    prof = bench.PROFILES["mini"]
    settings = {"profile": prof.name, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(prof).items()},
                "kitti": kitti}
    work.mkdir(parents=True)
    (work / bench.STATE_FILE).write_text(json.dumps({"settings": settings, "steps": {}, "invocations": []}))
    if report:
        (work / "report.json").write_text("{}")


def test_load_run_rebuilds_the_profile(probe, tmp_path):
    _write_run(tmp_path / "w", probe.bench)
    prof, state = probe.load_run(tmp_path / "w")
    assert prof == probe.bench.PROFILES["mini"]  # tuples restored from JSON lists
    assert state["settings"]["profile"] == "mini"


@pytest.mark.parametrize("case, message", [
    ("empty", "benchmark.json: missing"),
    ("unfinished", "report.json: missing"),
    ("kitti", "a real-KITTI run"),
])
def test_bad_work_folders_are_one_line_errors(probe, tmp_path, capsys, case, message):
    work = tmp_path / "w"
    if case == "empty":
        work.mkdir()
    else:
        _write_run(work, probe.bench, report=(case != "unfinished"), kitti="/data/kitti" if case == "kitti" else None)
    before = sorted(p.name for p in work.iterdir())
    assert probe.main(["--work", str(work)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and err.startswith("error: ")
    assert sorted(p.name for p in work.iterdir()) == before


def test_unknown_row_is_refused(probe, tmp_path, capsys):
    _write_run(tmp_path / "w", probe.bench)
    assert probe.main(["--work", str(tmp_path / "w"), "--row", "classical-gt"]) == 2
    assert "not a learned row" in capsys.readouterr().err


def test_format_result(probe):
    seqs = {"08": {"t_err_pct": 10.0, "r_err_deg_per_m": 0.05}, "09": {"t_err_pct": 20.0, "r_err_deg_per_m": 0.1}}
    result = {"row": "ad-vo-oracle", "epochs": 8, "lr_step": 2, "train_seconds": 12.5, "train_loss": [3.0, 1.25],
              "methods": {"a": {"sequences": seqs, "avg": {"t_err_pct": 15.0, "r_err_deg_per_m": 0.075}}},
              "skill": {"a": {"test": {"forward": 0.5, "yaw": -0.25}, "train": {"forward": 0.75, "yaw": 0.125}}}}
    lines = probe.format_result(result).splitlines()
    assert "8 epochs" in lines[0] and "3, 1.25" in lines[0]
    assert lines[-1] == "| a | 10.00 / 0.0500 | 20.00 / 0.1000 | - | 15.00 / 0.0750 | 0.50 / 0.75 | -0.25 / 0.12 |"
