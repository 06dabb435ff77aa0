"""``facecast fap info`` and ``facecast fap convert`` through the real composition root."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest

from protocol.fapfile.reader import read_fap
from server.cli import main as cli
from tests.support.paths import DATA

FAP_DATA = DATA / "fap"


@pytest.fixture(autouse=True)
def _only_fap_commands(monkeypatch: pytest.MonkeyPatch) -> None:
    # Other command modules are built in parallel; this file tests the fap command alone.
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("client.cli.fap",))


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_info_text(capsys: pytest.CaptureFixture[str], realdata: Path) -> None:
    path = realdata / "fap" / "xface" / "test.fap"
    code, out, _ = _run(capsys, "fap", "info", str(path))
    assert code == 0
    assert "frames:    43\n" in out
    assert "fps:       25\n" in out
    assert "duration:  1.720 s\n" in out
    assert "version:   2.1\n" in out
    assert "TempFile" in out
    assert "48 low-level FAP(s) masked" in out
    assert any(line.split()[:4] == ["3", "open_jaw", "0", "315"] for line in out.splitlines()), out
    assert f"{path}:2: trailing whitespace ignored [trailing_space] (86 occurrences" in out


def test_info_json(capsys: pytest.CaptureFixture[str], realdata: Path) -> None:
    path = realdata / "fap" / "vreng" / "eyes.fap"
    code, out, _ = _run(capsys, "fap", "info", "--json", str(path))
    assert code == 0
    result = json.loads(out)
    assert result["frames"] == 52
    assert result["fps"] == 2
    assert result["duration"] == 26.0
    assert result["version"] == "2.0"
    assert result["name"] == "eyes.fap"
    assert [f["fap"] for f in result["faps"]] == list(range(19, 27))
    eyelid = result["faps"][0]
    assert (eyelid["name"], eyelid["min"], eyelid["max"]) == ("close_t_l_eyelid", -500, 1080)
    codes = {w["code"]: w for w in result["warnings"]}
    assert set(codes) == {"version_2_0", "trailing_space", "frame_numbering"}
    assert codes["frame_numbering"]["line"] == 3
    assert codes["frame_numbering"]["count"] == 52


def test_info_vreng_option(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(
        capsys, "fap", "info", "--json", "--vreng-v20", str(FAP_DATA / "version_2_0.fap")
    )
    assert code == 0
    faps = {f["fap"]: f for f in json.loads(out)["faps"]}
    assert faps[48]["max"] == 100  # 2000 / 20


def test_info_visemes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "fap", "info", str(FAP_DATA / "fap12_fields.fap"))
    assert code == 0
    assert "visemes:   FAP 1 in 2 frame(s): 1 PP, 2 FF, 10 aa, 11 E" in out
    assert "expressions: FAP 2 in 1 frame(s): 1 joy, 6 surprise" in out
    assert "warnings:  none (standard form)" in out


def test_info_error_exits_1_with_file_and_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = tmp_path / "bad.fap"
    path.write_text("2.1 x 25 1\n" + "0 " * 67 + "\n0 nan\n")
    code, out, err = _run(capsys, "fap", "info", str(path))
    assert code == 1
    assert out == ""
    assert err.startswith(f"facecast fap info: error: {path}:2: expected a mask line")


def test_info_strict_refuses_quirks(capsys: pytest.CaptureFixture[str]) -> None:
    path = FAP_DATA / "mask_69.fap"
    code, _, err = _run(capsys, "fap", "info", "--strict", str(path))
    assert code == 1
    assert err.startswith(f"facecast fap info: error: {path}:2: ")
    assert "[mask_69]" in err


def test_info_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = _run(capsys, "fap", "info", str(tmp_path / "nope.fap"))
    assert code == 1
    assert err.startswith("facecast fap info: error: ")
    assert "nope.fap" in err


def test_convert_normalises_and_reports(
    capsys: pytest.CaptureFixture[str], realdata: Path, tmp_path: Path
) -> None:
    source = realdata / "fap" / "greta_java" / "AU_Interpolation_2.fap"
    out_path = tmp_path / "out.fap"
    code, out, err = _run(capsys, "fap", "convert", str(source), str(out_path))
    assert code == 0
    assert f"wrote {out_path}: 1 frame(s) at 25 fps" in out
    assert f"repaired: {source}:1: header name" in err
    assert "[mask_69]" in err
    assert out_path.read_text().splitlines()[0] == "2.1 AU_Interpolation_2.fap 25 1"
    converted = read_fap(out_path.read_bytes(), strict=True)
    original = read_fap(source.read_bytes())
    assert converted.frames[0].as_mapping() == original.frames[0].as_mapping()
    assert list(tmp_path.iterdir()) == [out_path]  # no temporary file left behind


def test_convert_name(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "x.fap"
    path.write_bytes((FAP_DATA / "crlf.fap").read_bytes())
    out_path = tmp_path / "y.fap"
    code, _, err = _run(
        capsys, "fap", "convert", "--name", "renamed here", str(path), str(out_path)
    )
    assert code == 0
    assert "[crlf]" in err
    fap_file = read_fap(out_path.read_bytes(), strict=True)
    assert fap_file.header.name == "renamed_here"
    assert len(fap_file.frames) == 2


def test_convert_refuses_to_overwrite_its_input(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    original = (FAP_DATA / "crlf.fap").read_bytes()
    path = tmp_path / "x.fap"
    path.write_bytes(original)
    link = tmp_path / "link.fap"
    link.symlink_to(path)
    for out in (str(path), str(tmp_path / "." / "x.fap"), str(link)):
        code, _, err = _run(capsys, "fap", "convert", str(path), out)
        assert code == 1
        assert err.startswith(f"facecast fap convert: error: {out}: is the input file")
        assert "choose another output" in err
        assert path.read_bytes() == original
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.fap", "x.fap"]


def test_convert_strict_leaves_no_output(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out_path = tmp_path / "out.fap"
    tab = str(FAP_DATA / "tab.fap")
    code, _, err = _run(capsys, "fap", "convert", "--strict", tab, str(out_path))
    assert code == 1
    assert err.startswith(f"facecast fap convert: error: {FAP_DATA / 'tab.fap'}:3: ")
    assert list(tmp_path.iterdir()) == []


def test_convert_to_stdout_has_the_exact_count(
    capsys: pytest.CaptureFixture[str], realdata: Path
) -> None:
    source = realdata / "fap" / "vreng" / "eyes.fap"
    code, out, err = _run(capsys, "fap", "convert", str(source), "-")
    assert code == 0
    assert out.startswith("2.1 eyes.fap 2 52\n")
    converted = read_fap(out, strict=True)
    assert [f.number for f in converted.frames] == list(range(52))
    assert "[frame_numbering]" in err


def test_convert_from_stdin(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    data = (FAP_DATA / "crlf.fap").read_bytes()
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data)))
    out_path = tmp_path / "o.fap"
    code, _, err = _run(capsys, "fap", "convert", "-", str(out_path))
    assert code == 0
    assert "<stdin>:1:" in err  # CRLF is seen: stdin is read without newline translation
    assert len(read_fap(out_path.read_text(), strict=True).frames) == 2


def test_fap_without_subcommand_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "fap")
    assert code == 2
    assert "info" in out
    assert "convert" in out
