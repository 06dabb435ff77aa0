"""`facecast replay` refuses a rate the server would cut, instead of reporting every frame sent."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.fapfile.writer import write_fap
from protocol.frame import FapFrame
from server.cli.main import main
from tests.support.live_server import ServerProcess


def _fap(tmp_path: Path, fps: float, frames: int = 20) -> Path:
    path = tmp_path / f"at{fps:g}.fap"
    path.write_text(write_fap([FapFrame.from_mapping({3: float(n)}) for n in range(frames)], fps))
    return path


def test_a_file_faster_than_the_servers_budget_is_refused(
    dev_server: ServerProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The dev server caps sources at 120 fps x 1.5 slack = 180 fps: 200 fps would lose frames
    # on the server while replay printed "dropped 0".
    src = _fap(tmp_path, 200)
    code = main(["replay", str(src), "--url", dev_server.ws, "--session", "fast-replay"])
    assert code == 1
    err = capsys.readouterr().err
    assert "accepts at most 180 fps" in err
    assert "--speed 0.9 or lower" in err


def test_a_file_within_the_budget_replays(
    dev_server: ServerProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _fap(tmp_path, 100)
    assert main(["replay", str(src), "--url", dev_server.ws, "--session", "ok-replay"]) == 0
    assert "20 frames" in capsys.readouterr().err
