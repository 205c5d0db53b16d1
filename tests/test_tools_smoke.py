"""Every script in tools/ (the maintained benchmarks and the weight recipe) through its cheapest path, so a
benchmark that rots fails here: every name it imports, at any depth (its imports are mostly lazy, inside
functions), still exists; `--help` parses; the cheap ones run on a tiny input. Scripts are found by listing
tools/, so a new benchmark is covered without a line here."""
from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _paths import REPO, SHARED
from _tools import TOOLS, tool_scripts, tools_module, tools_on_path  # noqa: F401  (tools_module: the fixture)

SOURCES = sorted(TOOLS.glob("*.py")) + sorted((TOOLS / "vobench").glob("*.py"))


def imported_names(source: str, package: str | None = None) -> list[tuple[int, str, str | None]]:
    """(line, module, name or None) of every import in ``source`` at any depth; relative imports are resolved
    against ``package``; ``from __future__`` is left out."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            module = node.module or ""
            if node.level:
                module = importlib.util.resolve_name("." * node.level + module, package)
            found += [(node.lineno, module, a.name) for a in node.names]
    return found


def unresolved(source: str, package: str | None = None) -> list[str]:
    """The imports of ``source`` that fail now: a missing module or a name its module no longer has."""
    bad = []
    for line, module, name in imported_names(source, package):
        try:
            mod = importlib.import_module(module)
            if name is not None and name != "*" and not hasattr(mod, name):
                importlib.import_module(f"{module}.{name}")  # a submodule (`from advo.pipeline import stages`)
        except ImportError as err:
            bad.append(f"line {line}: {module}{'.' + name if name else ''}: {err}")
    return bad


def test_the_import_check_finds_a_removed_name():
    """The check itself can fail: a name a module lacks, a module that is gone, and a relative import."""
    source = ("import json\nfrom advo.vo.geometry import integrate\n"
              "def f():\n    from advo.vo.geometry import no_such_function\n    import advo.no_such_module\n")
    assert [b.split(":")[0] for b in unresolved(source)] == ["line 4", "line 5"]
    assert imported_names("from .rows import ROWS\n", "vobench") == [(1, "vobench.rows", "ROWS")]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(TOOLS)))
def test_every_import_of_a_tool_resolves(path: Path):
    package = "vobench" if path.parent.name == "vobench" else None
    with tools_on_path():
        bad = unresolved(path.read_text(), package)
    assert not bad, f"{path.relative_to(REPO)}: " + "; ".join(bad)


def test_every_import_of_the_gpu_benchmark_resolves():
    """tools/bench_gpu.sh runs its Python from a here-document: the same check on that code."""
    script = (TOOLS / "bench_gpu.sh").read_text()
    code = re.search(r"<<'PYEOF'\n(.*?)\nPYEOF", script, re.S)
    assert code is not None, "bench_gpu.sh: no <<'PYEOF' here-document"
    bad = unresolved(code.group(1))
    assert not bad, bad


@pytest.mark.parametrize("name", [n for n in tool_scripts() if n != "world_slices"])
def test_help_parses(name: str, tools_module, capsys):  # noqa: F811
    script = tools_module(name)
    with pytest.raises(SystemExit) as done:
        script.main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and "--" in out, out[:200]


def test_world_slices_is_a_helper_without_a_command(tools_module):  # noqa: F811
    """The one slice rule the recipe scripts share (no main: it is imported, not run)."""
    slices = tools_module("world_slices")
    assert not hasattr(slices, "main")
    assert slices.slice_starts(1000, 100, 3) == [150, 450, 750]  # (1000 - 100) * (s + 0.5) / 3


def test_bench_eval_on_short_ground_truths(tools_module, tmp_path, capsys):  # noqa: F811
    """The devkit timing on the first 250 frames of every KITTI ground truth: the Python loop port and the
    vectorised devkit agree (the script asserts it) and it reports all 11 sequences."""
    for seq in range(11):
        rows = (SHARED / "kitti" / "poses" / f"{seq:02d}.txt").read_text().splitlines()[:250]
        (tmp_path / f"{seq:02d}.txt").write_text("\n".join(rows) + "\n")
    tools_module("bench_eval").main(["--poses", str(tmp_path), "--repeats", "1", "--loop-repeats", "1"])
    out = capsys.readouterr().out
    assert "11 sequences 00-10, 2750 frames" in out and "speed-up vs loop" in out


def test_bench_vo_on_a_tiny_net(tools_module, capsys):  # noqa: F811
    tools_module("bench_vo").main(["--size", "64", "32", "--frames", "6", "--device", "cpu", "--threads", "1"])
    out = capsys.readouterr().out
    assert "AD-VO 64x32" in out and out.count("run_sequence batch") == 3 and "triples/s" in out


def test_bench_cache_on_a_tiny_untrained_net(tools_module, capsys):  # noqa: F811
    tools_module("bench_cache").main(["--size", "64x32", "--frames", "4", "--batch-size", "2", "--workers", "0",
                                      "--device", "cpu", "--threads", "1", "--read-frames", "8", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "untrained lite at 64x32" in out and "bytes per frame: 4096 (float16 32x64)" in out


def test_bench_gpu_is_valid_bash():
    """bash -n: the script parses (its run needs a GPU; BENCH_GPU_DRY=1 runs it on the CPU, too slow for CI)."""
    proc = subprocess.run(["bash", "-n", str(TOOLS / "bench_gpu.sh")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_bench_cloud_renames_a_copied_cloud_package(tools_module, tmp_path):  # noqa: F811
    """bench_cloud --against REV copies pipeline/cloud of a revision as its own package: its own imports point at
    the copy, the other rooms at advo.*, whether the revision wrote `advo.pipeline...` or (before the one
    namespace) `pipeline...`; the copy of HEAD imports and builds the same cloud as the installed package."""
    bench = tools_module("bench_cloud")
    new = "from advo.pipeline.cloud.config import CloudConfig\nfrom advo.pipeline.data.kitti import FrameSpan\n"
    old = "from pipeline.cloud.config import CloudConfig\nfrom pipeline.data.kitti import FrameSpan\n    import depth.rig\n"
    assert bench.renamed_source(new, "cloud_X") == "from cloud_X.config import CloudConfig\nfrom advo.pipeline.data.kitti import FrameSpan\n"
    assert bench.renamed_source(old, "cloud_X") == ("from cloud_X.config import CloudConfig\nfrom advo.pipeline.data.kitti import FrameSpan\n"
                                                   "    import advo.depth.rig\n")
    if subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True).returncode:
        pytest.skip("not a git checkout")
    build_cloud, write_cloud, CloudConfig = bench.cloud_at_revision("HEAD", tmp_path)
    try:
        from advo.pipeline.cloud import CloudConfig as InstalledConfig
        from advo.pipeline.cloud import build_cloud as installed

        rng = np.random.default_rng(0)
        images = [rng.integers(0, 256, (8, 16, 3), dtype=np.uint8) for _ in range(2)]
        depths = [np.full((8, 16), 5.0, np.float32) for _ in range(2)]
        K = np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]])
        poses = np.repeat(np.eye(4)[None], 2, 0)
        poses[1, 2, 3] = 1.0
        ours = build_cloud(images, poses, K, depths=depths, conf=CloudConfig(voxel_size=0.2, min_voxel_neighbors=0), progress=False)
        theirs = installed(images, poses, K, depths=depths, conf=InstalledConfig(voxel_size=0.2, min_voxel_neighbors=0), progress=False)
        np.testing.assert_allclose(np.asarray(ours.cloud.points), np.asarray(theirs.cloud.points))
        assert len(ours.cloud.points) > 0
    finally:
        sys.path.remove(str(tmp_path))
        for name in [n for n in sys.modules if n.startswith("cloud_HEAD")]:
            del sys.modules[name]


def test_bench_real_road_reads_a_flat_road_as_one_and_a_near_one_as_its_ratio(tools_module):  # noqa: F811
    road = tools_module("bench_real_road")
    fx, cx, cy, h, w = 700.0, 600.0, 180.0, 370, 1200
    y = np.arange(h, dtype=np.float64)[:, None].repeat(w, 1)
    flat = np.where(y - cy > 0.5, fx * road.CAMERA_HEIGHT / np.maximum(y - cy, 0.5), 1e3)  # the road's exact depth
    for scale in (1.0, 0.5):
        ratios = road.road_ratios(scale * flat, fx, cx, cy)
        assert set(ratios) == {"5-10 m", "10-20 m", "20-40 m"} and all(len(r) > 100 for r in ratios.values())
        for r in ratios.values():
            np.testing.assert_allclose(r, scale, rtol=1e-9)
