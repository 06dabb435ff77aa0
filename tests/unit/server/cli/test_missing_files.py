"""Every command given a file that is not there: one line naming the file (and the option that
named it) with what to do, never a raw ``[Errno 2]``.

The commands are walked through the real console entry point (:func:`server.cli.main.main`);
each fails on its first read, before any long work.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from server.cli.error_lines import option_for, os_error_line

MISSING = "nosuch.dat"

# Each command with a missing input in the place it reads first (the rest is valid or unused).
COMMANDS: list[list[str]] = [
    ["fap", "info", MISSING],
    ["fap", "convert", MISSING, "out.fap"],
    ["replay", "--dry-run", MISSING],
    ["replay", MISSING],
    ["fdp", "check", "nosuch.obj"],
    ["fdp", "check", "demo", MISSING],
    ["fdp", "import", MISSING, "--mesh", "demo", "--out", "out.json"],
    ["fdp", "auto", "nosuch.obj", "--out", "out.json"],
    ["weights", "nosuch.obj"],
    ["morph", "nosuch.obj", "--target", "nosuch.obj", "--out", "out.obj"],
    ["track", "mediapipe", "nosuch.npz", "--out", "out.fap"],
    ["track", "openface", "nosuch.csv", "--out", "out.fap"],
    ["track", "c3d", "nosuch.c3d", "--map", "nosuch.json", "--out", "out.fap"],
    ["track", "video", "nosuch.mp4", "--out", "out.fap"],
    ["calibrate", "--track", "nosuch.npz", "--out", "out.json"],
    ["serve", "--mesh", "nosuch.obj", "--fdp", "nosuch.json"],
]


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda argv: " ".join(argv[:2]))
def test_a_missing_input_is_one_line_naming_it_with_what_to_do(
    argv: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from server.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("facecast ")
    assert "[Errno" not in line
    assert "No such file or directory" not in line  # the OS's words, not ours
    assert "no such" in line
    assert "check the path" in line or "did you mean" in line
    assert any(
        name in line
        for name in (MISSING, "nosuch.obj", "nosuch.npz", "nosuch.csv", "nosuch.json", "nosuch.mp4")
    )


def test_a_typo_is_answered_with_the_file_beside_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli.main import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "joy.fap").write_text("2.1 joy 25 1\n", encoding="utf-8")
    assert main(["fap", "info", "jyo.fap"]) == 1
    assert capsys.readouterr().err.strip() == (
        "facecast fap info: error: jyo.fap: no such file; did you mean joy.fap?"
    )


def test_a_missing_folder_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli.main import main

    path = tmp_path / "takes" / "joy.fap"
    assert main(["fap", "info", str(path)]) == 1
    assert f"the folder {tmp_path / 'takes'} does not exist" in capsys.readouterr().err


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run")
    run.add_argument("file")
    run.add_argument("--mesh", "-m", action="append", type=Path)
    return parser


def test_the_option_that_named_the_file_is_said() -> None:
    parser = _parser()
    args = parser.parse_args(["run", "a.fap", "-m", "x.obj", "-m", "face.obj"])
    assert option_for(parser, args, "face.obj") == "--mesh"
    assert option_for(parser, args, "a.fap") == ""  # a positional: its place says which
    assert option_for(parser, args, "other.obj") == ""  # a file the command found itself
    exc = FileNotFoundError(2, "No such file or directory", "face.obj")
    assert os_error_line(exc, parser, args).startswith("--mesh face.obj: no such file")


def test_an_error_naming_no_file_loses_only_its_errno() -> None:
    parser = _parser()
    args = parser.parse_args(["run", "a.fap"])
    exc = ConnectionRefusedError(111, "Connection refused")
    assert os_error_line(exc, parser, args) == "Connection refused"


def test_a_library_error_about_a_file_is_led_by_the_option_that_named_it() -> None:
    from server.cli.error_lines import with_option

    parser = _parser()
    args = parser.parse_args(["run", "a.fap", "--mesh", "face.obj"])
    assert with_option("face.obj: no such mesh file", parser, args) == (
        "--mesh face.obj: no such mesh file"
    )
    assert with_option("a.fap:3: bad mask", parser, args) == "a.fap:3: bad mask"
    assert with_option("--mesh face.obj: x", parser, args) == "--mesh face.obj: x"
    assert with_option("no colon here", parser, args) == "no colon here"


def test_morph_names_the_target_option(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(["morph", "demo", "--target", "t.json", "--out", "o.obj"]) == 1
    assert "error: --target t.json: no such FDP file" in capsys.readouterr().err


def test_a_file_given_to_two_arguments_names_no_option() -> None:
    parser = _parser()
    args = parser.parse_args(["run", "face.obj", "--mesh", "face.obj"])
    assert option_for(parser, args, "face.obj") == ""
