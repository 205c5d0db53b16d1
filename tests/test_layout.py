"""The package layout of the README's *Layout*: depth and vo never import pipeline, and the rooms of
pipeline import only the rooms below them (read from the source, lazy imports inside functions too)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# room of pipeline -> the rooms of pipeline it may import (the README's drawing; every arrow points down)
ALLOWED = {
    "data": set(), "synth": set(), "classical": set(), "cloud": set(), "plots": set(), "weights": set(),
    "cache": {"data"},
    "sources": {"cache", "data"},
    "stages": {"data", "synth", "cache", "sources", "classical", "cloud", "plots", "weights"},
    "commands": {"stages", "data", "synth", "cache", "sources", "classical"},  # stages and their configs
    "cli": {"commands"},  # the entry point loads the subcommand modules (the drawing's first arrow)
}


def _in_repo(module: str) -> str:
    """``advo.pipeline.data`` -> ``pipeline.data``: the one namespace's modules by their repository folder."""
    return module[len("advo."):] if module.startswith("advo.") else module


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in ``path``, at any depth (``advo.`` dropped: repository folders)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, _in_repo(a.name)) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            module = _in_repo(node.module)
            found.append((node.lineno, module))
            if module == "pipeline":  # `from advo.pipeline import stages` names a room
                found += [(node.lineno, f"pipeline.{a.name}") for a in node.names if not a.name.startswith("_")]
    return found


def room_of(module: str) -> str | None:
    """``advo.pipeline.data.kitti`` -> "data", ``advo.pipeline.cli`` -> "cli"; None for the package face and others."""
    parts = module.split(".")
    return parts[1] if parts[0] == "pipeline" and len(parts) > 1 else None


def test_the_rule_covers_every_room():
    rooms = {p.name for p in (REPO / "pipeline").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert rooms | {"cli"} == set(ALLOWED)


@pytest.mark.parametrize("package", ["depth", "vo"])
def test_learning_packages_never_import_pipeline(package):
    bad = [f"{path.relative_to(REPO)}:{line}: {module}" for path in sorted((REPO / package).rglob("*.py"))
           for line, module in imported_modules(path) if module.split(".")[0] in ("pipeline", "tools")]
    assert not bad, bad


def test_pipeline_rooms_import_only_the_rooms_below():
    bad = []
    for path in sorted((REPO / "pipeline").rglob("*.py")):
        own = room_of(".".join(path.relative_to(REPO).with_suffix("").parts))
        if own is None:
            continue
        for line, module in imported_modules(path):
            other = room_of(module)
            if other is not None and other != own and other not in ALLOWED[own]:
                bad.append(f"{path.relative_to(REPO)}:{line}: {own} imports {module}")
    assert not bad, bad


def test_the_rule_has_no_cycle():
    """The allowed arrows form a DAG, so rooms that follow them cannot import each other in a circle."""
    done: set[str] = set()

    def visit(room: str, path: tuple[str, ...]) -> None:
        assert room not in path, " -> ".join(path + (room,))
        if room not in done:
            for below in ALLOWED[room]:
                visit(below, path + (room,))
            done.add(room)

    for room in ALLOWED:
        visit(room, ())
