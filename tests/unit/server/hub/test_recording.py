"""The recorder's files: names for dotted sessions, a header that keeps up, a full disk that
ends one recording but leaves it readable, a bounded backlog; and /metrics off the loop."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import pytest

import server.hub.recording as recording
from protocol.fapfile.reader import read_fap
from protocol.fapfile.writer import FapWriter
from protocol.frame import FapFrame
from server.config import SESSION_NAME
from server.hub.metrics import Metrics
from server.hub.recording import Recorder


def _frame(n: int) -> FapFrame:
    return FapFrame.from_mapping({3: float(n), 5: -2.0 * n}, number=n, timestamp=n / 30)


def _record(rec: Recorder, key: int, session: str, frames: range, fps: float = 30.0) -> None:
    for n in frames:
        rec.record(key, session, fps, _frame(n), 1_766_000_000.0 + n / 30)


def test_a_dotted_session_keeps_its_whole_name_and_time_stamp(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    _record(rec, 1, "talk.v2", range(3))
    _record(rec, 2, "talk.v2", range(3))  # the same second: a "-2" file, not a clash
    rec.close()
    faps = sorted(p.name for p in tmp_path.glob("*.fap"))
    assert len(faps) == 2
    assert all(name.startswith("talk.v2-2025") for name in faps), faps
    assert sum(name.endswith("Z-2.fap") for name in faps) == 1
    for name in faps:
        assert (tmp_path / name.replace(".fap", ".jsonl")).exists()
        assert len(read_fap((tmp_path / name).read_text(), strict=True).frames) == 3


def test_the_header_count_keeps_up_while_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A crash (kill -9) leaves what the last sync wrote: not "0 frames" for a full file.
    monkeypatch.setattr(recording, "HEADER_SYNC_SECONDS", 0.0)
    rec = Recorder(tmp_path)
    _record(rec, 1, "live", range(5))
    deadline = time.monotonic() + 5
    while rec.written < 5 and time.monotonic() < deadline:
        threading.Event().wait(0.01)
    (path,) = tmp_path.glob("*.fap")
    assert read_fap(path.read_text(), strict=True).frames[-1].get(3) == 4.0  # still open
    rec.close()


def test_a_failed_write_ends_that_recording_only_and_leaves_it_readable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = FapWriter.write
    calls = {"n": 0}

    def write_until_the_disk_is_full(self: FapWriter, frame: FapFrame) -> None:
        if self._name == "full":
            calls["n"] += 1
            if calls["n"] == 4:  # half a frame reaches the file, then ENOSPC
                self._stream.write("0 0 1 0 0")
                self._stream.flush()
                raise OSError(28, "No space left on device")
        real(self, frame)

    monkeypatch.setattr(FapWriter, "write", write_until_the_disk_is_full)
    rec = Recorder(tmp_path)
    _record(rec, 1, "full", range(10))
    _record(rec, 2, "other", range(10))
    rec.close()
    assert rec.failures == 1
    (full,) = tmp_path.glob("full-*.fap")
    kept = read_fap(full.read_text(), strict=True)  # cut back to its last whole frame
    assert [f.get(3) for f in kept.frames] == [0.0, 1.0, 2.0]
    (other,) = tmp_path.glob("other-*.fap")
    assert len(read_fap(other.read_text(), strict=True).frames) == 10  # unaffected


def test_a_stalled_disk_drops_frames_instead_of_growing_without_bound(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(recording, "MAX_BACKLOG", 5)
    rec = Recorder(tmp_path)
    rec._enqueued = rec._written + 5  # as if 5 frames waited on a hung disk
    _record(rec, 1, "slow", range(3))
    assert rec.dropped == 3
    rec._enqueued -= 5
    rec.close()


def test_session_names_with_a_trailing_newline_are_refused() -> None:
    assert SESSION_NAME.fullmatch("abc")
    assert not SESSION_NAME.fullmatch("abc\n")


async def test_metrics_render_off_the_loop_and_at_most_once_per_period(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    metrics = Metrics(scrape_cache=1.0)
    renders = {"n": 0}
    real = metrics.render

    def slow_render() -> bytes:
        renders["n"] += 1
        threading.Event().wait(0.2)  # what 256 sessions cost
        return real()

    monkeypatch.setattr(metrics, "render", slow_render)
    ticks = 0

    async def loop_ticks() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    ticker = asyncio.create_task(loop_ticks())
    bodies = await asyncio.gather(*(metrics.scrape(100.0) for _ in range(5)))
    ticker.cancel()
    assert renders["n"] == 1  # five concurrent scrapes, one render
    assert len(set(bodies)) == 1
    assert ticks >= 5  # the loop went on while it rendered
    metrics.frames_in.labels("s").inc()
    assert await metrics.scrape(100.5) == bodies[0]  # within the period: the same body
    fresh = await metrics.scrape(101.5)
    assert b'facecast_frames_in_total{session="s"} 1.0' in fresh
    assert renders["n"] == 2
