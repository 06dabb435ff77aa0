"""Client commands against a live server with input the server refuses or cannot serve."""

from __future__ import annotations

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
