"""``facecast replay``'s word on the file it plays: repairs that change values are warned of,
layout alone is not (``fap info`` lists every repair)."""

from __future__ import annotations

import pytest

from server.cli.main import main
from tests.support.paths import DATA


def _replay_err(capsys: pytest.CaptureFixture[str], name: str) -> str:
    assert main(["replay", str(DATA / "fap" / name), "--dry-run", "--frames", "1"]) == 0
    return capsys.readouterr().err


@pytest.mark.parametrize("name", ["trailing_space.fap", "crlf.fap", "comment.fap", "tab.fap"])
def test_layout_alone_is_not_warned_of(capsys: pytest.CaptureFixture[str], name: str) -> None:
    assert "warning" not in _replay_err(capsys, name)


def test_a_repair_that_changes_values_is_warned_of(capsys: pytest.CaptureFixture[str]) -> None:
    assert "[version_2_0]" in _replay_err(capsys, "version_2_0.fap")
