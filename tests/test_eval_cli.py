"""`advo eval` from outside: the JSON contract, tables, real published predictions, gaps, bad input."""
import json
import logging
import os
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.cli import main as cli
from advo.pipeline.stages.evaluate import EvalConfig, evaluate, load_prediction, main as eval_main, to_json
from advo.vo import devkit
from advo.vo.pose_io import read_indexed_poses, read_kitti_poses

from _paths import REPO, SHARED  # noqa: E402
GT = SHARED / "kitti" / "poses"
PRED = SHARED / "kitti" / "predictions"
FIELDS = {"segments", "t_err_pct", "r_err_deg_per_m", "r_err_deg_per_100m", "ate_m", "rpe_t_m", "rpe_r_deg"}


def _run(capsys, *argv):
    rc = cli(["eval", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_single_file_pair_json(tmp_path, capsys):
    out = tmp_path / "res" / "eval.json"
    rc, stdout, err = _run(capsys, "--gt", GT / "09.txt", "--pred", PRED / "method_b" / "09.txt", "--json", out)
    assert rc == 0 and err == ""
    doc = json.loads(out.read_text())
    assert set(doc) == {"sequences", "avg", "std"} and set(doc["sequences"]) == {"09"}
    m = doc["sequences"]["09"]
    assert set(m) == FIELDS and m["segments"] == 958
    ref = devkit.evaluate_sequence(read_kitti_poses(GT / "09.txt"), read_kitti_poses(PRED / "method_b" / "09.txt"))
    assert m["t_err_pct"] == ref.t_err_pct and m["r_err_deg_per_m"] == ref.r_err_deg_per_m
    assert m["r_err_deg_per_100m"] == pytest.approx(100 * m["r_err_deg_per_m"])
    assert 1.0 < m["t_err_pct"] < 5.0 and m["ate_m"] > 0 and m["rpe_t_m"] > 0  # a good published method
    assert doc["avg"]["t_err_pct"] == pytest.approx(m["t_err_pct"], rel=1e-12) and doc["std"]["t_err_pct"] == 0.0
    assert "09" in stdout and "958" in stdout and f"{m['t_err_pct']:.3f}" in stdout


def test_json_key_is_prediction_stem(tmp_path, capsys):
    mine = tmp_path / "my_run.txt"
    shutil.copy(PRED / "method_b" / "10.txt", mine)
    out = tmp_path / "e.json"
    assert _run(capsys, "--gt", GT / "10.txt", "--pred", mine, "--json", out)[0] == 0
    assert list(json.loads(out.read_text())["sequences"]) == ["my_run"]
    # a directory of ground truth and a prediction file: the ground truth of the same name
    assert _run(capsys, "--gt", GT, "--pred", PRED / "method_b" / "10.txt", "--json", out)[0] == 0
    assert json.loads(out.read_text())["sequences"]["10"]["segments"] == 464
    # a ground-truth file and a prediction directory: the prediction of the same name
    assert _run(capsys, "--gt", GT / "10.txt", "--pred", PRED / "method_b", "--json", out)[0] == 0
    assert json.loads(out.read_text())["sequences"]["10"]["segments"] == 464


def test_directories_avg_std(tmp_path, capsys):
    out = tmp_path / "e.json"
    rc, stdout, _ = _run(capsys, "--gt", GT, "--pred", PRED / "method_b", "--seqs", "9", "10", "--json", out)
    assert rc == 0
    doc = json.loads(out.read_text())
    s = doc["sequences"]
    assert list(s) == ["09", "10"] and s["09"]["segments"] == 958 and s["10"]["segments"] == 464
    n = np.array([958, 464])
    t = np.array([s["09"]["t_err_pct"], s["10"]["t_err_pct"]])
    avg = (n * t).sum() / n.sum()  # pooled mean = mean weighted by sub-sequence counts
    assert doc["avg"]["t_err_pct"] == pytest.approx(avg, rel=1e-5)
    assert doc["std"]["t_err_pct"] == pytest.approx(np.sqrt((n * (t - avg) ** 2).sum() / n.sum()), rel=1e-4)
    assert [line.split()[0] for line in stdout.splitlines()[2:6]] == ["09", "10", "avg", "std"]


def test_method_a_gaps_refused_by_default(tmp_path, capsys):
    out = tmp_path / "e.json"
    rc, stdout, err = _run(capsys, "--gt", GT, "--pred", PRED / "method_a", "--json", out)
    assert rc == 2 and stdout == "" and not out.exists()
    assert err.count("\n") == 1 and err.startswith("advo: error: ")
    assert "method_a/09.txt" in err and "1589 of 1591 frames (2 missing: 0-1)" in err and "--fill-gaps" in err


def test_method_a_fill_gaps_warns_and_holds(tmp_path, capsys, caplog):
    out = tmp_path / "e.json"
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.stages.evaluate"):
        rc, stdout, _ = _run(capsys, "--gt", GT, "--pred", PRED / "method_a", "--fill-gaps", "--json", out)
    assert rc == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert "09.txt" in warnings[0] and "2 missing" in warnings[0]
    assert "10.txt" in warnings[1] and "4 missing: 0-3" in warnings[1]
    doc = json.loads(out.read_text())
    assert doc["sequences"]["09"]["segments"] == 958  # the devkit's full segment set
    # holding: frames 0-1 take frame 2's pose, every given frame keeps its own
    frames, given = read_indexed_poses(PRED / "method_a" / "09.txt")
    filled, n = load_prediction(PRED / "method_a" / "09.txt", 1591, GT / "09.txt", fill_gaps=True)
    assert n == 2 and filled.shape == (1591, 4, 4)
    np.testing.assert_array_equal(filled[[0, 1]], given[[0, 0]])
    np.testing.assert_array_equal(filled[frames], given)


def test_method_a_is_scale_free(capsys, tmp_path):
    out = tmp_path / "e.json"
    _run(capsys, "--gt", GT, "--pred", PRED / "method_a", "--fill-gaps", "--json", out)
    se3 = json.loads(out.read_text())["sequences"]["09"]["ate_m"]
    _run(capsys, "--gt", GT, "--pred", PRED / "method_a", "--fill-gaps", "--align", "sim3", "--json", out)
    sim3 = json.loads(out.read_text())["sequences"]["09"]["ate_m"]
    assert sim3 < se3 / 10  # monocular without metric scale: only a similarity alignment fits it


def test_side_by_side_table_and_plots(tmp_path, capsys):
    plots = tmp_path / "plots"
    rc, stdout, _ = _run(capsys, "--gt", GT, "--pred", PRED / "method_a", "--pred", PRED / "method_b",
                         "--fill-gaps", "--plots", plots)
    assert rc == 0
    lines = stdout.splitlines()
    assert lines[0].split() == ["method_a", "method_b"]
    assert lines[1].split() == ["seq", "t_err[%]", "r_err[deg/m]", "t_err[%]", "r_err[deg/m]"]
    assert [line.split()[0] for line in lines[2:6]] == ["09", "10", "avg", "std"]
    assert all(len(line.split()) == 5 for line in lines[2:6])
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["09_errors.png", "09_trajectory.png", "10_errors.png", "10_trajectory.png", "all_errors.png"]
    assert all((plots / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)


def test_stage_main_returns_what_it_wrote(tmp_path):
    conf = EvalConfig(gt=str(GT), pred=(str(PRED / "method_b"),), seqs=("10",))
    doc = to_json(evaluate(conf))  # in memory, nothing written
    assert set(doc["sequences"]) == {"10"}
    with pytest.raises(InputError, match="nothing to write"):
        eval_main(conf)
    path = eval_main(replace(conf, json=str(tmp_path / "x.json")))
    assert path == tmp_path / "x.json" and json.loads(path.read_text()) == doc
    assert eval_main(replace(conf, plots=str(tmp_path / "plots"))) == tmp_path / "plots"
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == ["10_errors.png", "10_trajectory.png"]


# ------------------------------------------------------------------------------------------ bad input
ROWS = read_kitti_poses(GT / "04.txt")[:, :3].reshape(-1, 12)  # 271 frames


def _write(path, rows, fmt="%.9e"):
    np.savetxt(path, rows, fmt=fmt)
    return path


def _bad(kind, d):
    p = d / "04.txt"
    rows = ROWS.copy()
    if kind == "columns":
        text = _write(p, rows).read_text().splitlines()
        text[4] = " ".join(text[4].split()[:11])
        p.write_text("\n".join(text) + "\n")
        return ":5: 11 values, expected 12"
    if kind == "nan":
        rows[6, 3] = np.nan
        _write(p, rows)
        return ":7: NaN or infinite"
    if kind == "inf":
        rows[8, 0] = np.inf
        _write(p, rows)
        return ":9: NaN or infinite"
    if kind == "rotation":
        rows[9, :3] *= 1.5
        _write(p, rows)
        return ":10: the 3x3 block is not a rotation"
    if kind == "empty":
        p.write_text("")
        return "empty file"
    if kind == "text":
        p.write_text("these are my notes about sequence four\nnothing numeric here\n")
        return ":1: 7 values, expected 12 or 13"
    if kind == "missing":
        return "04.txt: no such file or directory"
    if kind == "length":
        _write(p, rows[:-1])
        return "270 poses, but the ground truth"
    if kind == "index":
        _write(p, np.column_stack([np.arange(271) + 5, rows]), fmt="%.9g")
        return ":267: frame index 271 is beyond the 271 frames"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["columns", "nan", "inf", "rotation", "empty", "text", "missing", "length", "index"])
def test_bad_prediction_exit_2_nothing_written(tmp_path, capsys, kind):
    pred = tmp_path / "pred"
    pred.mkdir()
    needle = _bad(kind, pred)
    out, plots = tmp_path / "e.json", tmp_path / "plots"
    rc, stdout, err = _run(capsys, "--gt", GT, "--pred", pred, "--seqs", "04", "--json", out, "--plots", plots)
    assert rc == 2 and stdout == ""
    assert err.count("\n") == 1 and err.startswith("advo: error: "), err
    assert str(pred / "04.txt") in err and needle in err, err
    assert not out.exists() and not plots.exists()


def test_bad_ground_truth_and_arguments(tmp_path, capsys):
    gt = tmp_path / "gt"
    gt.mkdir()
    rows = ROWS.copy()
    rows[2, 5] = np.nan
    _write(gt / "04.txt", rows)
    good = tmp_path / "good"
    good.mkdir()
    _write(good / "04.txt", ROWS)
    rc, _, err = _run(capsys, "--gt", gt, "--pred", good)
    assert rc == 2 and f"{gt / '04.txt'}:3: NaN" in err and err.count("\n") == 1
    rc, _, err = _run(capsys, "--gt", GT / "04.txt", "--pred", good / "04.txt", "--seqs", "04")
    assert rc == 2 and "--seqs selects NN.txt files in directories" in err
    rc, _, err = _run(capsys, "--gt", GT, "--pred", tmp_path / "nowhere")
    assert rc == 2 and "nowhere: no such file or directory" in err
    rc, _, err = _run(capsys, "--gt", GT, "--pred", good, "--json", tmp_path)
    assert rc == 2 and "--json names a directory" in err
    rc, _, err = _run(capsys, "--pred", good)
    assert rc == 2 and "--gt" in err


def test_subprocess_exit_code_and_one_line(tmp_path):
    bad = tmp_path / "09.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0\n")
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "advo"), "eval", "--gt", str(GT / "09.txt"), "--pred", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == f"advo: error: {bad}:2: 7 values, expected 12 like line 1\n"


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys, contextlib, io\n"
        "from pipeline.cli import main\n"
        "for argv in (['--help'], ['eval', '--help']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()) as buf:\n"
        "        try:\n"
        "            main(argv)\n"
        "        except SystemExit:\n"
        "            pass\n"
        "    assert 'usage: advo' in buf.getvalue()\n"
        "print(','.join(m for m in ('torch', 'open3d') if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ""
    # the eval command module itself is standard-library only at import
    code = ("import sys; import pipeline.commands.eval_cmd\n"
            "print(','.join(m for m in ('numpy', 'matplotlib', 'torch', 'open3d', 'cv2') if m in sys.modules))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0 and proc.stdout.strip() == "", proc.stdout + proc.stderr
