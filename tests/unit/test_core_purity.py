"""The cores are pure: no middleware, no simulator, no MAVLink."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = {"zenoh", "msgpack", "pymavlink", "pybullet"}
CORES = sorted(REPO.glob("services/*/core.py"))


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_there_are_cores():
    assert {p.parent.name for p in CORES} >= {"camera", "lidar", "planner"}


@pytest.mark.parametrize("path", CORES, ids=lambda p: p.parent.name)
def test_core_imports_no_middleware(path):
    assert not imported_modules(path) & FORBIDDEN


@pytest.mark.parametrize("path", CORES, ids=lambda p: p.parent.name)
def test_core_imports_only_foam_common_of_the_project(path):
    own = {n for n in imported_modules(path) if n in {"services", "sim", "foam_cli"}}
    assert not own, f"{path} imports {own}"


def test_foam_common_imports_nothing_above_it():
    for path in (REPO / "foam_common").glob("*.py"):
        assert not imported_modules(path) & {"services", "sim", "foam_cli"}, path
