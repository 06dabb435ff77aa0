"""The tree's own rules: modules and functions small enough to read, a ``server/`` whose top level
shows its rooms, tests named after what they test, and user-facing files that stay inside the
repository."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.support.paths import ROOT

SOURCES = ("protocol", "server", "client")
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 80
MAX_SERVER_MODULES = 12
"""Modules beside ``server/``'s sub-packages (``__init__`` counted)."""


def python_files(*folders: str) -> list[Path]:
    return sorted(
        p
        for folder in folders
        for p in (ROOT / folder).rglob("*.py")
        if "node_modules" not in p.parts
    )


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``name (N lines)`` of every function of ``path`` longer than ``limit``, decorators and
    docstring included."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            first = min([d.lineno for d in node.decorator_list] + [node.lineno])
            lines = (node.end_lineno or node.lineno) - first + 1
            if lines > limit:
                out.append(f"{node.name} ({lines} lines, line {node.lineno})")
    return out


@pytest.mark.parametrize("path", python_files(*SOURCES), ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_functions_fit_the_limits(path: Path) -> None:
    lines = len(path.read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_MODULE_LINES, f"{lines} lines: split it by concern"
    assert not long_functions(path), "split: " + ", ".join(long_functions(path))


@pytest.mark.parametrize("path", python_files("tests"), ids=lambda p: str(p.relative_to(ROOT)))
def test_test_functions_fit_on_a_screen(path: Path) -> None:
    assert not long_functions(path), "split: " + ", ".join(long_functions(path))


def test_the_function_measure_counts_decorators_and_docstrings(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    body = "\n".join(f"    x{i} = {i}" for i in range(79))
    probe.write_text(f"@decorator\ndef f():\n{body}\n")
    assert long_functions(probe) == ["f (81 lines, line 2)"]
    assert long_functions(probe, limit=81) == []


def test_the_server_top_level_shows_its_rooms() -> None:
    modules = sorted(p.name for p in (ROOT / "server").glob("*.py"))
    assert len(modules) <= MAX_SERVER_MODULES, modules
    rooms = {p.name for p in (ROOT / "server").iterdir() if (p / "__init__.py").is_file()}
    assert {"core", "hub", "web", "loading", "cli", "bench"} <= rooms


PROCESS_NAMES = re.compile(r"(review|bugfix|issue|finding|regression)", re.IGNORECASE)


def test_test_files_are_named_after_what_they_test() -> None:
    named = [
        str(p.relative_to(ROOT)) for p in python_files("tests") if PROCESS_NAMES.search(p.name)
    ]
    assert not named, named


OUTSIDE = re.compile(r"\.\./shared|\bshared/(?:realdata|spec|seed)\b|\"\.\.\"\)\s*/\s*\"shared\"")


def user_facing_files() -> list[Path]:
    docs = [
        ROOT / "README.md",
        ROOT / "PROTOCOL.md",
        ROOT / "BENCHMARKS.md",
        ROOT / "RELIABILITY.md",
    ]
    docs += sorted((ROOT / "docs").glob("*.md"))
    return [*docs, *python_files(*SOURCES), *sorted((ROOT / "docker").iterdir())]


@pytest.mark.parametrize("path", user_facing_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_user_facing_file_points_outside_the_repository(path: Path) -> None:
    text = path.read_text(encoding="utf-8", errors="replace")
    outside = OUTSIDE.findall(text)
    assert not outside, f"{outside}: users have only the repository; copy what they need into it"
