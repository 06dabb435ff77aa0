"""The 10k-vertex sessions figures: when sessions are held, and the per-core figures of the
report."""

from __future__ import annotations

from typing import Any

import pytest

from server.bench.fanout.plan import Step
from server.bench.fanout.sessions import sessions_held, sessions_report
from server.bench.fanout.summary import summarise_step
from server.bench.fanout.worker import Shared, WorkerConfig, _result
from tests.support.fanout import (
    T0,
    FakeClock,
    feed,
    open_viewer,
)


async def test_sessions_are_held_only_when_every_viewer_held_all_window(clock: FakeClock) -> None:
    end = T0 + 100.0  # a long window: 1.5 s missing still leaves 29.55 fps
    shared = Shared(window=[T0, end])
    viewers = [open_viewer(shared) for _ in range(2)]
    viewers[0].session, viewers[1].session = "a", "b"
    feed(viewers[0], clock, T0 - 0.5, end + 0.2)
    feed(viewers[1], clock, T0 - 0.5, end - 1.5)  # its source went quiet before the end
    cfg = WorkerConfig(worker=0, host="127.0.0.1", port=1, viewers=("a", "b"))
    result = _result(cfg, viewers, [], shared, [], (T0, end)) | {
        "armed_at": T0 - 1.0,
        "cpu_pct": 1.0,
        "cpu_max_pct": 1.0,
    }
    step = summarise_step(Step("s", 1, 1, ("a", "b"), ("a", "b"), seconds=end - T0), [result], [])
    assert step["sessions_below_held"] == 0  # above the fps bar alone
    assert step["whole_window"] == 1
    assert step["frames"] >= 0.98 * step["frames_expected"]
    assert not sessions_held(step, 2)


def test_sessions_whose_frames_were_dropped_are_not_held() -> None:
    # 32 server-side q16z sessions once "held" at 30 fps with 28 % of the viewers missing
    # frame numbers (p99 291 ms): the server was dropping frames to keep up.
    step = {
        "whole_window": 32,
        "sessions_below_held": 0,
        "frames": 7680,
        "frames_expected": 7680,
        "viewers_without_gap": 0.719,
    }
    assert not sessions_held(step, 32)
    assert sessions_held(step | {"viewers_without_gap": 1.0}, 32)


def test_sessions_report_gives_the_measured_and_the_extrapolated_per_core() -> None:
    def step(sessions: int, held: bool, cores: float, us: float) -> dict[str, Any]:
        return {
            "sources": sessions,
            "held": held,
            "server": {"cores": cores, "cpu_us_per_frame": us},
            **dict.fromkeys(
                ("sessions_min_fps", "sessions_below_held", "fps_median", "connected"), 0
            ),
            **dict.fromkeys(("whole_window", "ended_early", "frames", "frames_expected"), 0),
            **dict.fromkeys(("latency_ms", "latencies_lost", "bytes_per_frame", "machine"), 0),
            **dict.fromkeys(("clients", "source_late_ticks", "workers_armed_late"), 0),
            **dict.fromkeys(("warnings", "errors"), 0),
        }

    steps = [step(125, True, 0.3, 70.0), step(250, True, 0.44, 59.0), step(256, False, 1.2, 1.0)]
    r = sessions_report("compact", 10_000, steps, {})
    assert r["max_sessions_held"] == 250
    assert r["measured_per_core"] == 250.0  # 250 / max(1, 0.44 cores)
    assert r["per_core"] == pytest.approx(1e6 / (30 * 59.0), abs=0.1)
    assert r["per_core_extrapolated"] is True
    assert r["session_cap"] == 256
    assert r["met"] is True  # judged on the extrapolated figure, which says so
    assert r["goal_judged_on"].startswith("per_core")
    assert r["measured_met"] is False
