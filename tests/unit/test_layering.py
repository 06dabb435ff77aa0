"""The layering rules of the architecture, checked by walking every module's imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.support.paths import ROOT


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.add(node.args[0].value.split(".")[0])
    return names


def _modules(package: str) -> list[Path]:
    return sorted(p for p in (ROOT / package).rglob("*.py") if "node_modules" not in p.parts)


@pytest.mark.parametrize("path", _modules("client"), ids=lambda p: str(p.relative_to(ROOT)))
def test_client_never_imports_server(path: Path) -> None:
    assert "server" not in _imports(path), f"{path.relative_to(ROOT)} imports server"


PROTOCOL_ALLOWED = {"numpy", "msgpack", "__future__"}


@pytest.mark.parametrize("path", _modules("protocol"), ids=lambda p: str(p.relative_to(ROOT)))
def test_protocol_depends_on_numpy_and_msgpack_only(path: Path) -> None:
    import sys

    third_party = {
        name
        for name in _imports(path)
        if name not in sys.stdlib_module_names and name != "protocol"
    }
    assert third_party <= PROTOCOL_ALLOWED, f"{path.relative_to(ROOT)} imports {third_party}"
    assert not {"server", "client"} & _imports(path)


def test_walker_sees_an_import_of_server(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from server.core.face import Face\nimport importlib\nimportlib.import_module('server')\n"
    )
    assert "server" in _imports(probe)
