"""Start-up faces with ``fdp check`` errors are said loudly, one line per problem; clean faces
and the check's own failures say nothing that alarms."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from server.core.demo import face as demo
from server.core.mesh import load_mesh
from server.loading.startup_check import warn_fdp_errors
from tests.support.meshes import closed_mouth_face


def test_a_closed_mouth_is_one_warning_line_per_problem(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    obj, fdp = closed_mouth_face(tmp_path)
    with caplog.at_level(logging.WARNING, logger="server.loading.startup_check"):
        lines = warn_fdp_errors("canonical_face", load_mesh(obj), obj, fdp)
    assert [r.getMessage() for r in caplog.records] == lines
    assert all(r.levelno == logging.WARNING for r in caplog.records)
    assert all("\n" not in line for line in lines)
    problems = [line for line in lines if "fdp check error (closed" in line]
    assert len(problems) == 3  # the mouth and both eyes
    assert any("the mouth" in line and "FP 2.2" in line for line in problems)
    assert all("fix: open it" in line for line in problems)
    assert f"facecast fdp check {obj} {fdp}" in lines[-1]
    assert "animates wrongly" in lines[-1]


def test_a_clean_face_says_nothing(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    fdp = tmp_path / "demo.fdp.json"
    fdp.write_text(demo.demo_fdp_text(), encoding="utf-8")
    with caplog.at_level(logging.WARNING):
        assert warn_fdp_errors("demo", demo.demo_mesh(), Path("demo.obj"), fdp) == []
    assert caplog.records == []  # warnings and notes (no eyeballs) are fdp check's to show


def test_a_check_that_fails_never_stops_the_face(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        lines = warn_fdp_errors("x", demo.demo_mesh(), Path("x.obj"), tmp_path / "gone.json")
    assert lines == []
    assert "fdp check could not run" in caplog.text
