"""``facecast takes list``: every pinned take, its role and whether it is cached."""

from __future__ import annotations

from pathlib import Path

import pytest

from client.tracking.takes import TAKES
from server.cli.main import main


def test_list_names_every_take_with_its_pin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("FACECAST_TAKES_DIR", str(tmp_path))
    (tmp_path / "franck.mp4").write_bytes(b"x")
    assert main(["takes", "list"]) == 0
    out = capsys.readouterr().out
    assert f"cache: {tmp_path}" in out
    for t in TAKES:
        assert t.pin in out
    assert "fetched" in next(line for line in out.splitlines() if line.startswith("franck "))
    assert "-" in next(line for line in out.splitlines() if line.startswith("wolfgang "))
