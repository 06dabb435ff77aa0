"""One step's figures (summarise_step): what counts as a held step, and the largest count held."""

from __future__ import annotations

import pytest

from server.bench.fanout.plan import FPS
from server.bench.fanout.summary import summarise_step
from server.bench.fanout.worker import Shared
from tests.support.fanout import (
    T0,
    T1,
    FakeClock,
    close_from_server,
    delta_body,
    feed,
    open_viewer,
    server_frame,
    window_step,
    worker_result,
)


# --- a step ----------------------------------------------------------------------------------
async def test_one_viewer_dropped_after_a_second_is_not_a_held_step(clock: FakeClock) -> None:
    """30 frames, then closed; it used to read 29.8 fps, connected, held."""
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    feed(viewer, clock, T0, T0 + 1.0)
    close_from_server(viewer, clock, T0 + 1.0)
    s = summarise_step(window_step(1), [worker_result([viewer], shared)], [], (T0, T1))
    assert s["fps_median"] == pytest.approx(3.0)
    assert s["connected"] == 0
    assert s["ever_connected"] == 1
    assert s["closed_early"] == s["ended_early"] == 1
    assert s["whole_window"] == 0
    assert not s["held"]
    assert any("closed by server: 1000" in e for e in s["errors"])


@pytest.mark.parametrize(("dropped", "held"), [(0, True), (1, True), (2, False)])
async def test_a_step_holds_with_at_most_one_percent_of_its_viewers_ended_early(
    clock: FakeClock, dropped: int, held: bool
) -> None:
    """As ``facecast loadtest``: >= 99 % receiving (here: for the whole window)."""
    shared = Shared(window=[T0, T1])
    viewers = [open_viewer(shared) for _ in range(100)]
    for k, v in enumerate(viewers):
        feed(v, clock, T0 - 0.5, (T0 + 5.0) if k < dropped else (T1 + 0.2))
    for v in viewers[:dropped]:
        close_from_server(v, clock, T0 + 5.0)
    s = summarise_step(window_step(100), [worker_result(viewers, shared)], [], (T0, T1))
    assert s["whole_window"] == 100 - dropped
    assert s["fps_median"] == pytest.approx(30.0)
    assert s["held"] is held


async def test_a_step_short_of_frames_is_not_held(clock: FakeClock) -> None:
    """Every viewer on to the end, no gap, median 30 fps, but one of three got half its frames
    (its frames came at 15 fps: nothing was dropped, there was less to send)."""
    shared = Shared(window=[T0, T1])
    viewers = [open_viewer(shared) for _ in range(3)]
    feed(viewers[0], clock, T0 - 0.5, T1 + 0.2)
    feed(viewers[1], clock, T0 - 0.5, T1 + 0.2)
    slow = viewers[2]
    n, t = 0, T0 - 0.5
    while t < T1 + 0.2:  # 15 fps, no interval anywhere near STALL_SECONDS
        clock.now = t
        slow.data_received(server_frame(0x2, delta_body(n, t)))
        n, t = n + 1, t + 2 / FPS
    s = summarise_step(window_step(3), [worker_result(viewers, shared)], [], (T0, T1))
    assert s["fps_median"] == pytest.approx(30.0)
    assert s["whole_window"] == 3
    assert s["viewers_without_gap"] == 1.0
    assert s["frames"] < 0.98 * s["frames_expected"]
    assert not s["held"]


@pytest.mark.parametrize(("armed_at", "late"), [(T0 - 0.9, False), (T0 + 0.3, True), (None, True)])
async def test_a_worker_that_saw_the_window_late_is_flagged(
    clock: FakeClock, armed_at: float | None, late: bool
) -> None:
    shared = Shared(window=[T0, T1])
    viewer = open_viewer(shared)
    feed(viewer, clock, T0 - 0.5, T1 + 0.2)
    s = summarise_step(
        window_step(1), [worker_result([viewer], shared, armed_at=armed_at)], [], (T0, T1)
    )
    assert s["workers_armed_late"] == ([0] if late else [])
    assert any("saw the window" in w for w in s["warnings"]) is late
    assert s["held"]  # the viewers read the window themselves: no frame was lost
