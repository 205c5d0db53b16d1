"""The output folder: a run owns only the files it wrote; --out is never an input image folder; flags over
a config only when typed; config files read in one place; the trajectory picture without ground truth."""
from __future__ import annotations

import json

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.data.outputs import check_outside_inputs, previous_outputs, publish_outputs

NAMES = ("trajectory.txt", "metrics.json", "cloud.ply", "mesh.ply", "run_config.yaml", "summary.json")


def _stage(tmp_path, files: dict[str, str]):
    stage = tmp_path / "stage"
    stage.mkdir(exist_ok=True)
    for name, text in files.items():
        (stage / name).write_text(text)
    return stage


def _summary(outputs):
    return json.dumps({"frames": 3, "outputs": [str(p) for p in outputs]})


def test_publish_removes_only_what_the_previous_run_wrote(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mesh.ply").write_text("the user's mesh\n")  # never listed by any run
    (out / "notes.txt").write_text("mine\n")
    first = _stage(tmp_path, {"trajectory.txt": "t1", "metrics.json": "m1", "run_config.yaml": "c1",
                              "summary.json": _summary([out / "trajectory.txt", out / "metrics.json"])})
    assert [p.name for p in publish_outputs(first, out, NAMES)] == ["metrics.json", "run_config.yaml", "trajectory.txt",
                                                                   "summary.json"]
    assert previous_outputs(out) == {"trajectory.txt", "metrics.json", "run_config.yaml", "summary.json"}
    second = _stage(tmp_path, {"trajectory.txt": "t2", "run_config.yaml": "c2", "summary.json": _summary([out / "trajectory.txt"])})
    publish_outputs(second, out, NAMES)
    assert not (out / "metrics.json").exists()  # the first run's, not written again: removed
    assert (out / "mesh.ply").read_text() == "the user's mesh\n" and (out / "notes.txt").read_text() == "mine\n"
    assert (out / "trajectory.txt").read_text() == "t2" and not list((tmp_path / "stage").iterdir())


def test_publish_keeps_a_users_metrics_when_no_run_listed_it(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{\"mine\": 1}\n")
    (out / "summary.json").write_text("not json, not ours\n")
    assert previous_outputs(out) == set()
    publish_outputs(_stage(tmp_path, {"trajectory.txt": "t", "summary.json": _summary([out / "trajectory.txt"])}), out, NAMES)
    assert (out / "metrics.json").read_text() == "{\"mine\": 1}\n"


def test_out_equal_to_or_inside_the_image_folder_is_refused(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for out in (frames, frames / "run", tmp_path / "frames" / "." / "deep" / "er"):
        with pytest.raises(InputError, match=f"input image folder {frames}"):
            check_outside_inputs(out, [frames])
    assert check_outside_inputs(tmp_path / "run", [frames]) == tmp_path / "run"
    assert check_outside_inputs(tmp_path / "framesX", [frames]) == tmp_path / "framesX"  # a prefix is no parent


def test_open_input_refuses_out_among_the_frames(tmp_path):
    import cv2

    from advo.pipeline.data.inputs import open_input

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((32, 48, 3), 100 + i, np.uint8))
    with pytest.raises(InputError, match="--out is the input image folder"):
        open_input(folder, intrinsics=(40, 40, 24, 16), baseline=0.5, work_dir=folder)
    assert len(open_input(folder, intrinsics=(40, 40, 24, 16), baseline=0.5, work_dir=tmp_path / "run")) == 2


# ------------------------------------------------------------------------------ flags over a config
def test_flags_override_a_config_only_when_typed(tmp_path):
    from advo.depth.engine.config import resolve_config
    from advo.pipeline import cli
    from advo.pipeline.commands.common import flag, given, typed_dests
    from advo.pipeline.stages.run import RunConfig

    parser = cli.build_parser()
    config = tmp_path / "run.yaml"
    config.write_text("input: x\nout: from-config\n")
    for argv, expect in ((["run", "--input", "x", "--config", str(config)], "from-config"),
                         (["run", "--input", "x", "--config", str(config), "--out", "typed"], "typed"),
                         (["run", "--input", "x", "--out", "advo-run", "--config", str(config)], "advo-run")):
        args, _ = parser.parse_known_args(argv)
        args._given = typed_dests(parser, argv)
        assert args.out == ("advo-run" if expect == "from-config" else expect)  # argparse's default is there
        conf = resolve_config(RunConfig, args.config, {"out": flag(args, "out")})
        assert conf.out == expect, argv
    argv = ["depth", "predict", "--ckpt", "c", "--input", "i", "--out", "o", "--seqs", "00"]
    typed = typed_dests(parser, argv)
    assert {"ckpt", "input", "out"} <= typed and "batch_size" not in typed and "post_process" not in typed
    args, _ = parser.parse_known_args(["run", "--input", "x"])  # not through cli.main: None means not given
    assert given(args, "input") and not given(args, "seq")


@pytest.mark.parametrize("content, text", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "a binary file, not a YAML config"),
    ("out: caf\xe9\n".encode("latin-1"), "line 1: not UTF-8 text (byte 0xe9)"),
    (b"a: [1, 2\n", "not valid YAML"),
    (b"- 1\n- 2\n", "top level must be a mapping"),
])
def test_load_yaml_reads_every_bad_file_as_one_line(tmp_path, content, text):
    from advo.depth.engine.config import load_yaml

    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        load_yaml(path)
    assert str(info.value).startswith(str(path)) and text in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(InputError, match="config file not found .it is a folder."):
        load_yaml(tmp_path)


# ------------------------------------------------------------------------- the trajectory picture
def test_estimate_alone_is_not_labelled_ground_truth(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    from advo.pipeline.plots import odometry

    labels = []
    original = Axes.legend

    def spy(self, *a, **k):
        labels.extend(self.get_legend_handles_labels()[1])
        return original(self, *a, **k)

    monkeypatch.setattr(Axes, "legend", spy)
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = np.arange(5.0)
    odometry.plot_estimate(tmp_path / "t.png", "mine", poses)
    assert labels == ["advo (estimate)", "start"] and (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    labels.clear()
    odometry.plot_trajectory(tmp_path / "g.png", "09", poses, {"advo": poses})
    assert labels == ["ground truth", "advo", "start"]


def test_a_store_true_flag_left_out_does_not_beat_the_config(tmp_path):
    from advo.depth.engine.config import resolve_config
    from advo.pipeline import cli
    from advo.pipeline.commands.common import flag, typed_dests
    from advo.pipeline.stages.depth_train import DepthTrainStageConfig

    parser = cli.build_parser()
    config = tmp_path / "train.yaml"
    config.write_text("resume: true\n")
    for argv, expect in ((["depth", "train", "--out", "o", "--config", str(config)], True),
                         (["depth", "train", "--out", "o"], False),
                         (["depth", "train", "--out", "o", "--resume"], True)):
        args, _ = parser.parse_known_args(argv)
        args._given = typed_dests(parser, argv)
        conf = resolve_config(DepthTrainStageConfig, args.config, {"out": args.out, "resume": flag(args, "resume")})
        assert conf.resume is expect, argv
