"""``fdp check`` and ``fdp import`` say each note once: in their own output, not also as a log
line of the FDP model (which ``serve`` keeps, having no other place to say them)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from server.cli.main import main


@pytest.fixture
def fdp_without_pivot_or_nose(tmp_path: Path) -> Path:
    """The demo FDP without its head pivot and FP 9.15: two notes (an estimated pivot, a
    substitute nose bottom)."""
    from server.core.demo.face import demo_fdp_text

    doc = json.loads(demo_fdp_text())
    doc.pop("head_pivot", None)
    points = doc["points"]
    doc["points"] = (
        {k: v for k, v in points.items() if k != "9.15"}
        if isinstance(points, dict)
        else [p for p in points if str(p.get("fp")) != "9.15"]
    )
    path = tmp_path / "face.fdp.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def _model_records(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "server.core.fdp.model"]


def test_fdp_check_puts_each_note_in_its_table_once(
    fdp_without_pivot_or_nose: Path,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO)
    main(["fdp", "check", "demo", str(fdp_without_pivot_or_nose)])
    out, err = capsys.readouterr()
    assert _model_records(caplog) == []
    assert "server.core.fdp.model" not in err
    assert out.count("no head pivot (7.1) given") == 1
    assert out.count("ENS0/MNS0 measured from a substitute") == 1  # was only a log line


def test_fdp_import_prints_each_note_once(
    fdp_without_pivot_or_nose: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO)
    out_path = tmp_path / "out.json"
    assert (
        main(
            [
                "fdp",
                "import",
                str(fdp_without_pivot_or_nose),
                "--mesh",
                "demo",
                "--out",
                str(out_path),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert _model_records(caplog) == []
    assert err.count("no head pivot (7.1 / head_pivot) given") == 1
    assert out_path.is_file()


def test_outside_those_commands_the_model_still_logs_its_notes(
    fdp_without_pivot_or_nose: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from server.core.demo.face import demo_mesh
    from server.core.fdp.model import load_fdp

    caplog.set_level(logging.INFO)
    load_fdp(fdp_without_pivot_or_nose, demo_mesh(), strict=False)
    assert any("no head pivot" in m for m in _model_records(caplog))
