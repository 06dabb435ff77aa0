"""The load worker's viewers: WebSocket framing, pings, gaps, and when a viewer was receiving
for the whole window."""

from __future__ import annotations

import math
import time

import msgpack
import pytest

import server.bench.fanout.worker as worker
from server.bench.fanout.worker import Shared, Viewer
from tests.support.fanout import (
    T0,
    T1,
    FakeClock,
    FakeTransport,
    close_from_server,
    delta_body,
    feed,
    open_viewer,
    server_frame,
)


async def test_viewer_parses_split_frames_counts_gaps_and_answers_pings() -> None:
    shared = Shared(window=[0.0, float("inf")])
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    transport = FakeTransport()
    viewer.transport = transport
    viewer.open = True

    now = time.time()
    stream = b"".join(
        [
            server_frame(0x2, delta_body(1, now, 10)),  # 7-bit length
            server_frame(0x9, b"hi"),  # ping
            server_frame(0x2, delta_body(2, now, 1000)),  # 16-bit length
            server_frame(0x2, delta_body(5, now, 70_000)),  # 64-bit length, gap of 2
        ]
    )
    fragmented = delta_body(6, now, 50)
    stream += server_frame(0x2, fragmented[:20], fin=False) + server_frame(0x0, fragmented[20:])
    for i in range(0, len(stream), 777):  # arbitrary TCP segmentation
        viewer.data_received(stream[i : i + 777])
    assert viewer.frames == 4
    assert viewer.gaps == 2
    assert viewer.last_number == 6
    assert len(shared.latencies) == 4
    assert all(0.0 <= x < 5.0 for x in shared.latencies)
    assert not viewer.buf
    pong = transport.written[-1]
    assert pong[0] == 0x8A
    assert pong[1] == 0x80 | 2
    assert pong[6:] == b"hi"


async def test_viewer_counts_only_inside_the_window() -> None:
    shared = Shared(window=[0.0, 1.0])  # long over
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    viewer.transport = FakeTransport()
    viewer.open = True
    viewer.data_received(server_frame(0x2, delta_body(1, 0.0, 10)))
    assert viewer.streaming
    assert viewer.frames == 0
    assert viewer.last_number == 1


# --- one viewer ------------------------------------------------------------------------------
async def test_a_viewer_streaming_through_the_window_is_held(clock: FakeClock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    feed(viewer, clock, T0 - 1.0, T1 + 0.5)
    assert viewer.frames == 300
    assert viewer.fps(T1 - T0) == pytest.approx(30.0)
    assert viewer.receiving_at(T1)
    assert viewer.whole_window(T0, T1)
    assert not shared.errors


async def test_a_viewer_the_server_closed_early_is_not_held_and_the_close_is_an_error(
    clock: FakeClock,
) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    feed(viewer, clock, T0 - 1.0, T0 + 1.0)
    close_from_server(viewer, clock, T0 + 1.0, code=1001)  # "going away" is no excuse
    # one second of a ten-second window: 3 fps, not the 30 of the frames it did get
    assert viewer.fps(T1 - T0) == pytest.approx(3.0)
    assert not viewer.receiving_at(T1)
    assert not viewer.whole_window(T0, T1)
    assert viewer.closed_at == T0 + 1.0
    assert any("closed by server: 1001" in e for e in shared.errors)


async def test_a_viewer_that_stalled_inside_the_window_is_not_held(clock: FakeClock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    n = feed(viewer, clock, T0 - 1.0, T0 + 3.0)
    feed(viewer, clock, T0 + 5.0, T1 + 0.5, first=n + 60)  # two silent seconds
    assert viewer.receiving_at(T1)  # still fine at the end ...
    assert not viewer.whole_window(T0, T1)  # ... but not for all of it
    assert viewer.max_interval > worker.STALL_SECONDS


async def test_a_viewer_that_connected_after_the_window_opened_is_not_held(
    clock: FakeClock,
) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared, opened=T0 + 0.5)
    feed(viewer, clock, T0 + 0.5, T1 + 0.5)
    assert viewer.receiving_at(T1)
    assert not viewer.whole_window(T0, T1)


async def test_the_workers_own_closes_are_no_error(clock: FakeClock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    feed(viewer, clock, T0 - 1.0, T1 + 0.5)
    shared.stopping = True
    close_from_server(viewer, clock, T1 + 1.0)  # e.g. the raw server's 1001 at its stop
    assert not shared.errors
    assert viewer.whole_window(T0, T1)


async def test_viewers_read_the_window_as_the_parent_arms_it(clock: FakeClock) -> None:
    """No poll loop runs here: a frame right after the parent writes the window counts."""
    window = [math.inf, math.inf]  # the shared array, as the parent and worker see it
    shared = Shared(window=window)
    viewer = open_viewer(shared)
    clock.now = T0 - 0.5
    viewer.data_received(server_frame(0x2, delta_body(1, clock.now)))
    assert viewer.frames == 0
    window[0], window[1] = T0, T1  # the parent arms; the worker's loop has not woken
    clock.now = T0 + 0.001
    viewer.data_received(server_frame(0x2, delta_body(2, clock.now)))
    assert viewer.frames == 1
    assert viewer.first == T0 + 0.001


async def test_viewer_counts_no_gap_across_a_source_change() -> None:
    shared = Shared(window=[0.0, float("inf")])
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    viewer.transport = FakeTransport()
    viewer.open = True
    now = time.time()
    status = msgpack.packb({"type": "status", "source": True, "fps_in": 30.0}, use_bin_type=True)
    for body in (delta_body(10, now), delta_body(12, now), status, delta_body(2611, now)):
        viewer.data_received(server_frame(0x2, body))
    assert viewer.frames == 3
    assert viewer.gaps == 1, "only frame 11 is missing: 2611 is the next source's numbering"
