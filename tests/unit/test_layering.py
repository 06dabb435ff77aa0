"""The layering rules of the architecture, checked by walking every module's imports.

- ``protocol`` imports nothing but the standard library, numpy and msgpack;
- ``client`` never imports ``server``;
- ``server.core`` (the pure deformation core) imports no event loop, web framework or Redis
  client, and nothing of ``server.hub`` or ``server.web``;
- ``server.hub`` imports no web framework and nothing of ``server.web``: the web layer hands
  it what it needs (the frame-building function);
- there are no import cycles among the project's modules, not even through imports made only
  for type checking (an interface the lower module declares, a ``Protocol``, breaks them).
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.paths import ROOT

PACKAGES = ("protocol", "server", "client")
WEB_FRAMEWORKS = {"fastapi", "starlette", "uvicorn", "websockets"}
PROTOCOL_ALLOWED = {"numpy", "msgpack", "__future__"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_block(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def _walk(node: ast.AST, *, runtime_only: bool) -> Iterator[ast.AST]:
    for child in ast.iter_child_nodes(node):
        if runtime_only and _type_checking_block(child):
            continue
        yield child
        yield from _walk(child, runtime_only=runtime_only)


def imports(path: Path, *, runtime_only: bool = False) -> set[str]:
    """Every module ``path`` imports, dotted (``import_module("x")`` calls included)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in _walk(tree, runtime_only=runtime_only):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.add(node.args[0].value)
    return names


def _tops(names: set[str]) -> set[str]:
    return {name.split(".")[0] for name in names}


def modules(package: str) -> list[Path]:
    return sorted(p for p in (ROOT / package).rglob("*.py") if "node_modules" not in p.parts)


def _ids(path: Path) -> str:
    return str(path.relative_to(ROOT))


@pytest.mark.parametrize("path", modules("client"), ids=_ids)
def test_client_never_imports_server(path: Path) -> None:
    assert "server" not in _tops(imports(path)), f"{_ids(path)} imports server"


@pytest.mark.parametrize("path", modules("protocol"), ids=_ids)
def test_protocol_depends_on_numpy_and_msgpack_only(path: Path) -> None:
    tops = _tops(imports(path))
    third_party = {n for n in tops if n not in sys.stdlib_module_names and n != "protocol"}
    assert third_party <= PROTOCOL_ALLOWED, f"{_ids(path)} imports {third_party}"
    assert not {"server", "client"} & tops


@pytest.mark.parametrize("path", modules("server/core"), ids=_ids)
def test_the_core_is_pure(path: Path) -> None:
    names = imports(path)
    banned = _tops(names) & ({"asyncio", "redis"} | WEB_FRAMEWORKS)
    assert not banned, f"{_ids(path)} imports {banned}"
    outward = {n for n in names if n.startswith(("server.hub", "server.web", "server.loading"))}
    assert not outward, f"{_ids(path)} imports {outward}"


@pytest.mark.parametrize("path", modules("server/hub"), ids=_ids)
def test_the_hub_knows_no_web_framework(path: Path) -> None:
    names = imports(path)
    banned = _tops(names) & WEB_FRAMEWORKS
    assert not banned, f"{_ids(path)} imports {banned}"
    web = {n for n in names if n.startswith("server.web")}
    assert not web, f"{_ids(path)} imports {web}"


def _graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (for type checking too)."""
    paths = {_module_name(p): p for package in PACKAGES for p in modules(package)}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        targets = set()
        for imported in imports(path):
            # `from a.b import c`: c is a module or a name in a.b; take the longest module
            while imported and imported not in paths:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                targets.add(imported)
        graph[name] = targets
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (its modules in order, the first repeated), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                return [*path[path.index(target) :], target]
            if target not in state and (cycle := visit(target)) is not None:
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)) is not None:
            return cycle
    return None


def test_there_are_no_import_cycles() -> None:
    cycle = find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_walker_sees_every_kind_of_import(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from server.core.face import Face\nimport importlib\nimportlib.import_module('redis')\n"
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import fastapi\n"
        "def f():\n    import asyncio\n"
    )
    seen = imports(probe)
    assert {"server.core.face", "server.core.face.Face", "redis", "fastapi", "asyncio"} <= seen
    assert "fastapi" not in imports(probe, runtime_only=True)
