"""Malformed facecast-fdp/1 JSON gets an FdpError naming the file (nesting depth, number limits,
profile ids)."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.core.fdp.formats import parse_fdp_file
from server.errors import FdpError


def _fdp(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_deeply_nested_json_is_an_fdp_error_naming_the_file(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "deep.json", '{"comment": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(FdpError, match="nested too deeply") as info:
        parse_fdp_file(path)
    assert str(path) in str(info.value)


def test_json_integer_beyond_the_conversion_limit_is_an_fdp_error(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "big.json", '{"format": "facecast-fdp/1", "x": ' + "9" * 5000 + "}")
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    assert str(path) in str(info.value)


def test_profile_id_with_a_non_ascii_digit_is_an_fdp_error(tmp_path: Path) -> None:
    # "²".isdigit() is True but int("²") raises ValueError
    path = _fdp(tmp_path, "p.json", '{"format": "facecast-fdp/1", "visemes": {"\u00b2": {}}}')
    with pytest.raises(FdpError, match="visemes"):
        parse_fdp_file(path)
