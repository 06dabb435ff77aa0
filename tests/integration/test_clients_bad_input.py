"""Client commands against a live server with input the server refuses or cannot serve."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.cli.main import main
from tests.support.live_server import ServerProcess


def test_view_unknown_mesh_has_no_token_hint(
    dev_server: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["view", "--url", dev_server.ws, "--headless", "--mesh", "nosuch", "--wait", "5"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "no mesh 'nosuch' on this server" in err
    assert "its faces: demo" in err  # the WebSocket refusal lists the ids that exist
    assert "--token" not in err


def test_view_size_is_refused_before_any_frame(
    dev_server: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["view", "--url", dev_server.ws, "--headless", "--size", "0"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.strip() == "facecast view: error: --size must be 16..4096 pixels, got 0"


def test_loadtest_session_without_frames_fails(
    dev_server: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["loadtest", "--url", dev_server.ws, "--session", "nosuch", "--sources", "0"]
    code = main([*argv, "--viewers", "2", "--seconds", "1", "--processes", "1"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "2/2 viewers connected" in err
    assert "no frame of session 'nosuch' arrived" in err
    assert "--sources 1" in err
    assert "most viewers held" not in err


def test_view_of_a_session_the_server_lacks_answers_at_once_with_those_it_has(
    dev_server: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    import time

    started = time.monotonic()
    code = main(["view", "--url", dev_server.ws, "--headless", "--session", "nobody-here"])
    elapsed = time.monotonic() - started
    err = capsys.readouterr().err
    assert code == 1, err
    assert elapsed < 5.0  # not the 30 s --wait
    line = next(ln for ln in err.splitlines() if "error:" in ln)
    assert f"no session 'nobody-here' on 127.0.0.1:{dev_server.port}" in line
    assert "demo (streaming)" in line
    assert "--session" in line


def test_replay_streams_to_the_session_its_url_names(
    dev_server: ServerProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from client.sessions import fetch_sessions

    fap = tmp_path / "in.fap"
    mask = " ".join(["0", "0", "1"] + ["0"] * 65)
    fap.write_text(f"2.1 t 25 2\n{mask}\n0 100\n{mask}\n1 200\n", encoding="utf-8")
    url = f"{dev_server.base}/?session=from-url"
    assert main(["replay", str(fap), "--url", url]) == 0, capsys.readouterr().err
    assert "session 'from-url'" in capsys.readouterr().err
    sessions = fetch_sessions(dev_server.ws)
    assert sessions is not None
    assert "from-url" in {s["id"] for s in sessions}
    assert "replay" not in {s["id"] for s in sessions}
