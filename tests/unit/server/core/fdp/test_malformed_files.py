"""Malformed FDP files get an FdpError naming the file and the line or item (JSON nesting and
number limits, Xface indices, old-Greta group counts)."""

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


def test_xface_indices_that_are_not_integers_name_the_item(tmp_path: Path) -> None:
    path = _fdp(
        tmp_path,
        "a.fdp",
        '<xfdp><fdp name="2.1" index="3" affects="face"><indices>1 2 x</indices></fdp></xfdp>',
    )
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    message = str(info.value)
    assert str(path) in message
    assert "<fdp name='2.1'> #1 <indices>" in message
    assert "not integers" in message


def test_greta_group_count_beyond_the_conversion_limit_is_an_fdp_error(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "g_FDPs.txt", f"#START\nGROUP 2 {'9' * 5000}\nEND\n")
    with pytest.raises(FdpError, match=":2: expected 'GROUP"):
        parse_fdp_file(path)
