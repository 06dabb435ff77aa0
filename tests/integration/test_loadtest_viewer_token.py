"""``facecast loadtest`` against a real server (127.0.0.1) that requires a viewer token.

With ``--viewer-token`` every load viewer connects; without it the test fails with one line
that names ``--viewer-token`` (not the source's ``--token``). Neither token reaches the JSON
report, and a wrong source token is blamed on ``--source-token``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from server.cli.main import main

SOURCE_TOKEN = "S3CRET-src-tok"
VIEWER_TOKEN = "V1EW-viewer-tok"
SESSION = "lt-auth"


@pytest.fixture
def secured(spawn: Any) -> Any:
    return spawn("--source-token", SOURCE_TOKEN, "--viewer-token", VIEWER_TOKEN)


def loadtest(server: Any, *extra: str) -> list[str]:
    return [
        "loadtest",
        "--url",
        server.ws,
        "--session",
        SESSION,
        "--viewers",
        "2",
        "--seconds",
        "1",
        "--processes",
        "1",
        *extra,
    ]


def error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("facecast loadtest: error: ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.timeout(120)
def test_the_viewer_token_lets_the_load_viewers_in(
    secured: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report_path = tmp_path / "report.json"
    argv = loadtest(secured, "--source-token", SOURCE_TOKEN, "--viewer-token", VIEWER_TOKEN)
    code = main([*argv, "--json", str(report_path)])
    err = capsys.readouterr().err
    assert code == 0, err + "\n".join(secured.log[-30:])
    text = report_path.read_text(encoding="utf-8")
    assert SOURCE_TOKEN not in text
    assert VIEWER_TOKEN not in text
    report = json.loads(text)
    assert report["config"]["token"] == report["config"]["viewer_token"] == "***"
    (step,) = report["steps"]
    assert step["ever_connected"] == 2, step["workers"]
    assert step["failed"] == 0
    assert step["frames"] > 0


@pytest.mark.timeout(120)
def test_without_the_viewer_token_the_error_names_the_option(
    secured: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(loadtest(secured, "--token", SOURCE_TOKEN))
    line = error_line(capsys.readouterr().err)
    assert code == 1
    assert f"0/2 viewers connected to {secured.ws}: " in line
    assert "needs the viewer token" in line
    assert line.endswith("(give the server's token with --viewer-token)")
    assert "check --token" not in line


@pytest.mark.timeout(60)
def test_a_wrong_source_token_is_blamed_on_the_source_option(
    secured: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        loadtest(secured, "--token", "not-the-source-token", "--viewer-token", VIEWER_TOKEN)
    )
    line = error_line(capsys.readouterr().err)
    assert code == 1
    assert f"the load-test source for {SESSION!r} failed: " in line
    assert line.endswith("(--source-token is not the one the server expects)")
    assert "not-the-source-token" not in line
