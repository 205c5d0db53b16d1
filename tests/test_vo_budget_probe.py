"""tools/vo_budget_probe.py and tools/vobench/probe.py without training: it refuses work folders that are
not a finished synthetic benchmark run (one line, exit 2, nothing written), rebuilds the run's profile,
and formats its table."""
from __future__ import annotations

import importlib
import json
from dataclasses import asdict
from pathlib import Path

import pytest

from _tools import vobench_on_path


@pytest.fixture(scope="module")
def vobench():
    """tools/vobench with its modules; tools/ is not installed, so it is on sys.path for this file only."""
    with vobench_on_path(("probe", "profiles", "state"), "vo_budget_probe") as package:
        yield package


@pytest.fixture(scope="module")
def script(vobench):
    """tools/vo_budget_probe.py as a module (its main), imported while `vobench` has tools/ on sys.path."""
    return importlib.import_module("vo_budget_probe")


def _write_run(work: Path, vobench, report: bool = True, kitti=None) -> None:
    prof = vobench.profiles.PROFILES["mini"]
    settings = {"profile": prof.name, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(prof).items()},
                "kitti": kitti}
    work.mkdir(parents=True)
    (work / vobench.state.STATE_FILE).write_text(json.dumps({"settings": settings, "steps": {}, "invocations": []}))
    if report:
        (work / "report.json").write_text("{}")


def test_load_run_rebuilds_the_profile(vobench, tmp_path):
    _write_run(tmp_path / "w", vobench)
    prof, state = vobench.probe.load_run(tmp_path / "w")
    assert prof == vobench.profiles.PROFILES["mini"]  # tuples restored from JSON lists
    assert state["settings"]["profile"] == "mini"


@pytest.mark.parametrize("case, message", [
    ("empty", "benchmark.json: missing"),
    ("unfinished", "report.json: missing"),
    ("kitti", "a real-KITTI run"),
])
def test_bad_work_folders_are_one_line_errors(vobench, script, tmp_path, capsys, case, message):
    work = tmp_path / "w"
    if case == "empty":
        work.mkdir()
    else:
        _write_run(work, vobench, report=(case != "unfinished"), kitti="/data/kitti" if case == "kitti" else None)
    before = sorted(p.name for p in work.iterdir())
    assert script.main(["--work", str(work)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and err.startswith("error: ")
    assert sorted(p.name for p in work.iterdir()) == before


def test_unknown_row_is_refused(vobench, script, tmp_path, capsys):
    _write_run(tmp_path / "w", vobench)
    assert script.main(["--work", str(tmp_path / "w"), "--row", "classical-gt"]) == 2
    assert "not a learned row" in capsys.readouterr().err


def test_format_result(vobench):
    seqs = {"08": {"t_err_pct": 10.0, "r_err_deg_per_m": 0.05}, "09": {"t_err_pct": 20.0, "r_err_deg_per_m": 0.1}}
    result = {"row": "ad-vo-oracle", "epochs": 8, "lr_step": 2, "train_seconds": 12.5, "train_loss": [3.0, 1.25],
              "methods": {"a": {"sequences": seqs, "avg": {"t_err_pct": 15.0, "r_err_deg_per_m": 0.075}}},
              "skill": {"a": {"test": {"forward": 0.5, "yaw": -0.25}, "train": {"forward": 0.75, "yaw": 0.125}}}}
    lines = vobench.probe.format_result(result).splitlines()
    assert "8 epochs" in lines[0] and "3, 1.25" in lines[0]
    assert lines[-1] == "| a | 10.00 / 0.0500 | 20.00 / 0.1000 | - | 15.00 / 0.0750 | 0.50 / 0.75 | -0.25 / 0.12 |"
