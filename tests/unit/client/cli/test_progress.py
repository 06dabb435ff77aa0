"""Progress lines: redrawn with ``\\r`` only on a terminal, plain lines at a sane rate elsewhere,
and every command's progress drawn by the one helper."""

from __future__ import annotations

import io
import re

from client.cli.progress import PLAIN_PERIOD, TTY_PERIOD, StderrProgress
from tests.support.paths import ROOT


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _run(tty: bool, seconds: float, updates: int) -> str:
    out, clock = io.StringIO(), _Clock()
    line = StderrProgress(out, tty=tty, clock=clock)
    for done in range(1, updates + 1):
        clock.now += seconds / updates
        line.count("tracking", done, updates, "frames")
    return out.getvalue()


def test_a_log_gets_plain_lines_every_few_seconds_and_the_last() -> None:
    text = _run(tty=False, seconds=12.0, updates=1200)
    assert "\r" not in text
    lines = text.splitlines()
    # the first, one per PLAIN_PERIOD after it, and the final one
    assert len(lines) == 1 + int(12.0 // PLAIN_PERIOD) + 1, lines
    assert lines[0] == "tracking: 1/1200 frames"
    assert lines[-1] == "tracking: 1200/1200 frames"


def test_a_terminal_line_is_redrawn_in_place_and_ended_by_the_last_update() -> None:
    text = _run(tty=True, seconds=1.0, updates=1000)
    assert text.count("\n") == 1
    assert text.endswith("tracking: 1000/1000 frames\x1b[K\n")
    redraws = text.count("\r")
    assert 1.0 / TTY_PERIOD - 1 <= redraws <= 1.0 / TTY_PERIOD + 2, redraws


def test_a_new_stage_starts_at_once_on_a_line_of_its_own() -> None:
    out, clock = io.StringIO(), _Clock()
    line = StderrProgress(out, tty=True, clock=clock)
    line.count("skin", 1, 10, "points")
    line.count("lips", 1, 10, "points")  # no time passed: shown anyway, the old line ended
    line.end()
    assert out.getvalue() == "\rskin: 1/10 points\x1b[K\n\rlips: 1/10 points\x1b[K\n"
    plain = io.StringIO()
    StderrProgress(plain, tty=False).count("downloading", 5, 0, "MB")  # total unknown
    assert plain.getvalue() == "downloading: 5 MB\n"


def test_a_log_shows_the_last_update_of_a_stage_that_ends_without_a_final_one() -> None:
    out, clock = io.StringIO(), _Clock()
    line = StderrProgress(out, tty=False, clock=clock)
    for sent in range(1, 8):  # replay's per-second line: no total, so no final update
        line.update(f"{sent} frames sent", stage="replay")
        clock.now += 1.0
    line.end()
    assert out.getvalue().splitlines() == ["1 frames sent", "6 frames sent", "7 frames sent"]
    line.end()  # nothing left to show
    line.update("fetching", stage="takes")
    clock.now += 1.0
    line.update("fetched 3 MB", stage="takes")
    line.update("tracking", stage="track")  # a new stage shows where the last one ended
    assert out.getvalue().splitlines()[-3:] == ["fetching", "fetched 3 MB", "tracking"]


def test_no_command_draws_carriage_return_progress_of_its_own() -> None:
    drawn = re.compile(r"""(print|write)\(\s*f?["']\\r""")
    offenders = [
        str(path.relative_to(ROOT))
        for package in ("protocol", "server", "client")
        for path in (ROOT / package).rglob("*.py")
        if path.name != "progress.py" and drawn.search(path.read_text(encoding="utf-8"))
    ]
    assert offenders == []
