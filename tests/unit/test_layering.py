"""The import layering: foam_common <- services <- sim <- foam_cli, and each service on its own.

Every import counts, the ones inside functions too: a lazy import is a dependency all the
same (the vehicle image ships without the sim, so a service that reached into it would fail
there, only later).
"""

from __future__ import annotations

import ast

import pytest

from tests.conftest import REPO

LAYERS = {"foam_common": 0, "services": 1, "sim": 2, "foam_cli": 3}


def imports(path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.append((node.lineno, node.module))
    return out


FILES = sorted(p for layer in LAYERS for p in (REPO / layer).rglob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_a_module_imports_only_from_its_layer_and_below(path):
    parts = path.relative_to(REPO).parts
    own = LAYERS[parts[0]]
    for line, module in imports(path):
        top = module.split(".")[0]
        if top in LAYERS:
            assert LAYERS[top] <= own, f"{path.relative_to(REPO)}:{line} imports {module}"
        if parts[0] == "services" and top == "services" and len(parts) > 2:
            # a service's code is its own: what two services share lives in foam_common
            assert module.split(".")[1] == parts[1], \
                f"{path.relative_to(REPO)}:{line} imports another service: {module}"


def test_the_check_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from sim.worlds import build_world\n")
    assert imports(f) == [(2, "sim.worlds")]


@pytest.mark.parametrize("path", sorted((REPO / "sim").rglob("*.py")),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_the_sim_uses_the_services_cores_never_their_shells(path):
    for line, module in imports(path):
        if module.startswith("services."):
            assert not module.endswith(".service"), f"{path.relative_to(REPO)}:{line} {module}"
