"""``facecast view --snapshot``: a path the PNG cannot go to is refused before connecting, and
a write that fails anyway is one error line naming ``--snapshot``.

The URL is a loopback port that refuses connections: a check that ran only after connecting
would show "cannot connect" instead of the ``--snapshot`` message.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import client.view.headless as view_headless
from client.cli.clients import check_snapshot
from client.view.render import save_png
from server.cli.main import main


@pytest.fixture
def refused_url() -> Iterator[str]:
    """A loopback port bound but not listening: connecting to it is refused at once."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        yield f"ws://127.0.0.1:{sock.getsockname()[1]}"


@pytest.fixture
def no_session_list(monkeypatch: pytest.MonkeyPatch) -> None:
    """The server is not asked for its sessions (``view`` asks before connecting; here the
    connection itself is faked)."""
    import client.sessions

    monkeypatch.setattr(client.sessions, "fetch_sessions", lambda *args: None)


def view_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code = main(["view", *argv])
    err = capsys.readouterr().err
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("facecast view: error: ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_a_folder_is_refused_before_connecting(
    capsys: pytest.CaptureFixture[str], refused_url: str, tmp_path: Path
) -> None:
    line = view_error(capsys, "--headless", "--url", refused_url, "--snapshot", str(tmp_path))
    assert line == (
        f"facecast view: error: --snapshot {tmp_path}: is a folder; give a file name such as "
        f"{tmp_path / 'view.png'}"
    )


def test_a_path_below_a_file_is_refused_before_connecting(
    capsys: pytest.CaptureFixture[str], refused_url: str, tmp_path: Path
) -> None:
    plain = tmp_path / "notes.txt"
    plain.write_text("x")
    target = plain / "sub" / "x.png"
    line = view_error(capsys, "--url", refused_url, "--snapshot", str(target))
    assert line.startswith(f"facecast view: error: --snapshot {target}: {plain} is a file")
    assert "cannot connect" not in line
    assert plain.read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_a_folder_without_write_permission_is_refused(
    capsys: pytest.CaptureFixture[str], refused_url: str, tmp_path: Path
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        target = locked / "new" / "x.png"
        line = view_error(capsys, "--headless", "--url", refused_url, "--snapshot", str(target))
    finally:
        locked.chmod(0o700)
    assert line == f"facecast view: error: --snapshot {target}: the folder {locked} is not writable"


def test_writable_paths_pass(tmp_path: Path) -> None:
    check_snapshot(tmp_path / "x.png")
    check_snapshot(tmp_path / "new" / "deeper" / "x.png")  # the write creates the folders
    existing = tmp_path / "old.png"
    existing.write_bytes(b"")
    check_snapshot(existing)
    check_snapshot(Path("relative-name.png"))


@pytest.mark.usefixtures("no_session_list")
def test_a_write_that_fails_after_the_check_names_the_option(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    refused_url: str,
    tmp_path: Path,
) -> None:
    """The path passed the check, then became a folder while the frames arrived."""
    target = tmp_path / "x.png"

    def receive_then_save(snapshot: Path) -> None:
        snapshot.mkdir()
        save_png(np.zeros((2, 2, 3), np.uint8), snapshot)
        raise AssertionError("save_png wrote into a folder")

    async def headless(*args: Any, snapshot: Path, **kwargs: Any) -> Any:
        await asyncio.to_thread(receive_then_save, snapshot)

    monkeypatch.setattr(view_headless, "run_headless", headless)
    line = view_error(capsys, "--headless", "--url", refused_url, "--snapshot", str(target))
    assert line.startswith(f"facecast view: error: --snapshot {target}: cannot write (")


@pytest.mark.usefixtures("no_session_list")
def test_an_unrelated_os_error_is_not_blamed_on_the_snapshot(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    refused_url: str,
    tmp_path: Path,
) -> None:
    async def headless(*args: Any, **kwargs: Any) -> Any:
        raise OSError(5, "Input/output error", str(tmp_path / "elsewhere"))

    monkeypatch.setattr(view_headless, "run_headless", headless)
    target = tmp_path / "x.png"
    line = view_error(capsys, "--headless", "--url", refused_url, "--snapshot", str(target))
    assert "--snapshot" not in line
    assert "elsewhere" in line
