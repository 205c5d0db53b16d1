"""The `advo` parser: one spelling per idea, the old ones kept as hidden aliases."""
import os
import pytest

from advo.pipeline.cli import build_parser


@pytest.mark.parametrize("argv, dest", [
    (["cache", "--ckpt", "c.pt", "--data", "d"], "seqs"),
    (["depth", "train", "--out", "o"], "sequences"),
    (["depth", "eval", "--ckpt", "c.pt", "--data", "d"], "sequences"),
    (["vo", "train", "--out", "o"], "sequences"),
    (["eval", "--gt", "g", "--pred", "p"], "seqs"),
])
def test_seq_and_its_old_spellings_name_the_same_sequences(argv, dest):
    parser = build_parser()
    got = {flag: getattr(parser.parse_args([*argv, flag, "08", "09"]), dest) for flag in ("--seq", "--seqs", "--sequences")}
    assert got == {"--seq": ["08", "09"], "--seqs": ["08", "09"], "--sequences": ["08", "09"]}
    assert getattr(parser.parse_args(argv), dest) is None


def test_old_spellings_are_hidden_from_help(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["cache", "--help"])
    out = capsys.readouterr().out
    assert "--seq SEQ" in out and "--seqs" not in out and "--sequences" not in out and "--amp" not in out


@pytest.mark.parametrize("argv, want", [
    (["vo", "train", "--out", "o", "--no-amp"], "fp32"),
    (["depth", "train", "--out", "o", "--no-amp"], "fp32"),
    (["cache", "--amp"], "fp16"),
    (["vo", "run", "--ckpt", "c", "--seq", "09", "--out", "o", "--amp"], "fp16"),
    (["run", "--input", "i", "--precision", "bf16"], "bf16"),
])
def test_old_amp_flags_are_precision_aliases(argv, want):
    assert build_parser().parse_args(argv).precision == want


@pytest.mark.parametrize("argv", [["synth", "--out", "o", "--seq", "1"], ["cache"], ["depth", "train", "--out", "o"]])
def test_one_size_parser_takes_wxh_and_w_h(argv, capsys):
    parser = build_parser()
    assert parser.parse_args([*argv, "--size", "320x96"]).size == (320, 96)
    assert parser.parse_args([*argv, "--size", "320", "96"]).size == (320, 96)
    for bad in (["320"], ["0x96"], ["320x96x2"], ["wide"]):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*argv, "--size", *bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--size" in err and "error" in err


def test_run_flags_reach_the_config(monkeypatch, tmp_path):
    """`advo run`'s flags and --set keys land in RunConfig; unset ones keep the defaults; a flag beats --set."""
    import advo.pipeline.stages.run as run_stage
    from advo.pipeline.commands import run_cmd

    seen = []
    monkeypatch.setattr(run_stage, "main", lambda conf: seen.append(conf) or tmp_path)
    parser = build_parser()
    base = ["run", "--input", "i", "--out", str(tmp_path / "o"), "--device", "cpu"]
    for extra in (["--depth-ckpt", "d.pt", "--vo-ckpt", "v.pt", "--seq", "09"], ["--no-post-process", "--set", "cloud.min_voxel_neighbors=3", "--set", "vo_symmetric=false",
                       "--rotation-blend", "0", "--length-blend", "0", "--set", "fallback.blend=0.7"],
                  ["--post-process", "--set", "vo_symmetric=true", "--set", "batch_size=4", "--mesh",
                   "--rotation-fallback", "none"]):
        run_cmd.run(parser.parse_args(base + extra))
    default, fast, on = seen
    assert (default.input, default.out, default.depth_ckpt, default.vo_ckpt, default.seq) == ("i", str(tmp_path / "o"), "d.pt",
                                                                                             "v.pt", "09")
    assert fast.depth_ckpt is None and fast.vo_ckpt is None  # the shipped weights
    assert (default.post_process, default.cloud.min_voxel_neighbors, default.vo_symmetric) == (True, 1, None)
    assert (default.fallback.blend, default.fallback.length_blend, default.rotation_fallback) == (0.75, 0.5, "classical")
    assert (fast.post_process, fast.cloud.min_voxel_neighbors, fast.vo_symmetric) == (False, 3, False)
    assert (fast.fallback.blend, fast.fallback.length_blend) == (0.0, 0.0)  # the flag beats --set
    assert (on.post_process, on.vo_symmetric, on.batch_size, on.cloud.mesh, on.rotation_fallback) == (True, True, 4, True, "none")


def test_run_help_lists_at_most_20_options_and_the_retired_ones_are_gone(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    out = capsys.readouterr().out
    options = [line.split()[0].rstrip(",") for line in out.splitlines() if line.startswith("  -")]
    assert "--input" in options and "--set" in options and "--rotation-fallback" in options and "--mesh" in options
    assert len([o for o in options if o != "-h"]) <= 20, options
    for retired in ("--vo-mirror", "--cloud-stride", "--outlier-neighbors"):
        assert retired not in out
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args(["run", "--input", "i", retired, "1"])
        assert exc.value.code == 2


def test_the_cli_turns_numpys_huge_page_advice_off_unless_the_environment_says(monkeypatch):
    import numpy as np

    from advo.pipeline.cli import HUGEPAGE_ENV as ENV, disable_numpy_hugepage_advice

    multiarray = getattr(np, "_core", np).multiarray
    if not hasattr(multiarray, "_get_madvise_hugepage"):
        pytest.skip("this numpy has no huge-page advice to set")
    before = multiarray._set_madvise_hugepage(True)
    try:
        monkeypatch.setenv(ENV, "1")  # the user's choice wins
        assert disable_numpy_hugepage_advice() is False and multiarray._get_madvise_hugepage() is True
        monkeypatch.delenv(ENV)
        assert disable_numpy_hugepage_advice() is True and multiarray._get_madvise_hugepage() is False
        assert os.environ[ENV] == "0"  # processes started later (DataLoader workers) inherit it
    finally:
        multiarray._set_madvise_hugepage(before)
