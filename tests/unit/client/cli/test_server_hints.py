"""The client commands that talk to a server say what to check when it is not there, take the
session from the URL, and agree on the .fap reader flags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.cli.main import main


@pytest.fixture
def fap_file(tmp_path: Path) -> Path:
    path = tmp_path / "in.fap"
    mask = " ".join(["0", "0", "1"] + ["0"] * 65)
    path.write_text(f"2.1 t 25 2\n{mask}\n0 100\n{mask}\n1 200\n", encoding="utf-8")
    return path


@pytest.fixture
def npz_file(tmp_path: Path) -> Path:
    path = tmp_path / "take.npz"
    np.savez(path, landmarks=np.zeros((2, 478, 3)), fps=30.0, width=640.0, height=360.0)
    return path


def _error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith(f"facecast {command}: error: ")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("command", ["replay", "view", "view-window", "loadtest", "track"])
def test_a_refused_connection_asks_whether_the_server_runs(
    command: str,
    refused_port: int,
    fap_file: Path,
    npz_file: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    url = f"ws://127.0.0.1:{refused_port}"
    argv = {
        "replay": ["replay", str(fap_file), "--url", url],
        "view": ["view", "--headless", "--url", url],
        "view-window": ["view", "--url", url, "--seconds", "1"],
        "loadtest": ["loadtest", "--url", url, "--viewers", "1", "--seconds", "1"],
        "track": ["track", "mediapipe", str(npz_file), "--url", url, "--session", "s"],
    }[command]
    assert main([*argv, "--processes", "1"] if command == "loadtest" else argv) == 1
    line = _error_line(capsys, command.split("-")[0])
    assert f"is `facecast serve` running on 127.0.0.1:{refused_port}?" in line
    assert "[Errno" not in line


def test_track_asks_the_server_before_the_tracking(
    refused_port: int, npz_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"http://127.0.0.1:{refused_port}/?session=live"  # the session from the URL will do
    assert main(["track", "mediapipe", str(npz_file), "--url", url]) == 1
    err = capsys.readouterr().err
    assert "tracking:" not in err
    assert "is `facecast serve` running" in err


def test_the_url_session_and_a_different_session_option_are_refused(
    fap_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = "ws://127.0.0.1:8765/?session=demo"
    assert main(["replay", str(fap_file), "--url", url, "--session", "other"]) == 1
    line = _error_line(capsys, "replay")
    assert line.endswith(
        "--session other and --url ...?session=demo name different sessions; give one of them"
    )
    assert main(["view", "--headless", "--url", url, "--session", "x"]) == 1
    assert "name different sessions" in _error_line(capsys, "view")


def test_session_of_prefers_the_option_then_the_url_then_the_default() -> None:
    from client.errors import ClientError
    from client.sessions import session_of, url_query_value

    assert session_of("http://h:1/?session=a&mesh=m", None, "demo") == "a"
    assert session_of("http://h:1/?session=a", "a", "demo") == "a"
    assert session_of("http://h:1/", "b", "demo") == "b"
    assert session_of("http://h:1/?session=", None, "demo") == "demo"
    assert session_of(None, None, "replay") == "replay"
    assert url_query_value("http://h:1/?session=a&mesh=m", "mesh") == "m"
    with pytest.raises(ClientError, match="name different sessions"):
        session_of("ws://h:1/ws/source?session=a", "b", "demo")


@pytest.mark.parametrize(
    "argv",
    [
        ["fap", "info", "{fap}"],
        ["fap", "convert", "{fap}", "{out}"],
        ["replay", "--dry-run", "{fap}"],
    ],
    ids=["fap info", "fap convert", "replay"],
)
def test_every_command_reading_fap_files_takes_the_same_reader_flags(
    argv: list[str], fap_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    filled = [a.format(fap=fap_file, out=tmp_path / "out.fap") for a in argv]
    assert main([*filled, "--vreng-v20", "--strict"]) == 0, capsys.readouterr().err


def test_bench_codec_takes_the_reader_flags() -> None:
    from server.cli.main import build_parser

    args = build_parser().parse_args(["bench", "codec", "--vreng-v20", "--strict"])
    assert args.vreng_v20
    assert args.strict


def test_replay_reads_version_2_0_as_vreng_does_when_asked(tmp_path: Path) -> None:
    from client.replay import load_fap

    path = tmp_path / "v20.fap"
    mask = " ".join(["0", "0", "1"] + ["0"] * 65)
    path.write_text(f"2.0 t 25 1\n{mask}\n0 200\n", encoding="utf-8")
    plain = load_fap(path).frames[0].values[2]
    vreng = load_fap(path, vreng_v20=True).frames[0].values[2]
    assert plain == pytest.approx(200.0)
    assert vreng == pytest.approx(10.0)
