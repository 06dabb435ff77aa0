"""A step's summary from synthetic worker results: crashed workers, viewers lost mid-window."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from client.errors import ConnectError
from client.load.config import LoadtestConfig
from client.load.histogram import HIST_BINS, LatencyHistogram
from client.load.records import WorkerResult
from client.load.summary import check_step, step_line, step_summary

CFG = LoadtestConfig(url="ws://127.0.0.1:1", steps=(100,))
EXTRA: dict[str, Any] = {"warnings": [], "errors": []}


def worker_result(
    worker: int, viewers: int, *, receiving: int | None = None, fps: float = 30.0
) -> WorkerResult:
    """What a worker reports for ``viewers`` viewers of which ``receiving`` lasted the window."""
    receiving = viewers if receiving is None else receiving
    hist = LatencyHistogram()
    for _ in range(viewers):
        hist.add(0.005)
    return dataclasses.replace(
        WorkerResult.empty(worker),
        viewers=viewers,
        connected=receiving,
        ever_connected=viewers,
        dropped_connections=viewers - receiving,
        ended_early=viewers - receiving,
        fps=[fps] * receiving + [fps / 4] * (viewers - receiving),
        frames=[int(fps * 10)] * receiving + [int(fps * 10 / 4)] * (viewers - receiving),
        gaps=[0] * viewers,
        bytes=1000,
        latency_hist=hist.counts.tolist(),
        window_s=10.0,
    )


def test_a_crashed_worker_placeholder_has_a_full_histogram() -> None:
    assert len(WorkerResult.empty(1).latency_hist) == HIST_BINS


def test_one_crashed_worker_still_gives_a_report() -> None:
    """``run_step`` stores the placeholder for a worker that sent ``{"kind": "error"}``."""
    step = step_summary(100, [worker_result(0, 50), WorkerResult.empty(1)], CFG, EXTRA)
    assert step["connected"] == 50
    assert step["latency_ms"]["p50"] == pytest.approx(5.0, rel=0.05)
    assert step["held"] is False  # half the viewers were never there
    assert [w["worker"] for w in step["workers"]] == [0, 1]


def test_a_report_of_only_crashed_workers_is_all_zeros() -> None:
    step = step_summary(4, [WorkerResult.empty(0), WorkerResult.empty(1)], CFG, EXTRA)
    assert step["connected"] == 0
    assert step["latency_ms"]["p99"] is None
    assert step["held"] is False


@pytest.mark.parametrize(("receiving", "held"), [(100, True), (99, True), (98, False)])
def test_held_counts_only_viewers_receiving_at_the_end(receiving: int, held: bool) -> None:
    # The lost viewers are a minority: the median fps alone would call every case held.
    step = step_summary(100, [worker_result(0, 100, receiving=receiving)], CFG, EXTRA)
    assert step["fps_median"] == 30.0
    assert step["ever_connected"] == 100
    assert step["ended_early"] == 100 - receiving
    assert step["held"] is held


def test_the_step_line_says_who_ended_early() -> None:
    step = step_summary(100, [worker_result(0, 50, receiving=40), worker_result(1, 50)], CFG, EXTRA)
    step["stalled"], step["dropped_connections"] = 3, 7
    line = step_line(step)
    assert line.startswith("[  100 viewers] not held: 90/100 viewers receiving at the end")
    assert "10 ended early (7 closed, 3 stalled)" in line
    assert "failed to connect" not in line


def test_the_step_line_of_a_clean_step_mentions_no_losses() -> None:
    step = step_summary(100, [worker_result(0, 100)], CFG, EXTRA)
    line = step_line(step)
    assert "HELD: 100/100 viewers receiving at the end; fps median 30.00" in line
    assert "ended early" not in line


def test_the_step_line_counts_viewers_that_never_connected() -> None:
    result = dataclasses.replace(worker_result(0, 90), viewers=100, failed=10)
    line = step_line(step_summary(100, [result], CFG, EXTRA))
    assert "90/100 viewers receiving at the end, 10 failed to connect" in line


def test_viewers_dropped_after_connecting_are_a_result_not_a_setup_error() -> None:
    """A first step whose viewers all connected and were then dropped is reported, not
    mistaken for "0 viewers connected" (which would send the user to check the port)."""
    step = step_summary(10, [worker_result(0, 10, receiving=0)], CFG, EXTRA)
    assert step["connected"] == 0
    check_step(step, CFG, "ws://127.0.0.1:1")  # no error: frames arrived
    never_connected = dataclasses.replace(WorkerResult.empty(0), viewers=10, failed=10)
    never = step_summary(10, [never_connected], CFG, EXTRA)
    with pytest.raises(ConnectError, match="0/10 viewers connected"):
        check_step(never, CFG, "ws://127.0.0.1:1")
