"""``facecast bench fanout``: what counts as held, the window, the raw payload cycle, CPU.

Viewers are fed server frames through their parser with a fake clock, so every case is exact:
no server, no timing. (They are async only because a connection needs a running loop.)
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import subprocess
import sys
import threading
import time
from typing import Any, NamedTuple

import msgpack
import psutil
import pytest

import server.bench.fanout_worker as worker
from server.bench.fanout import (
    FPS,
    CpuClock,
    Snapshot,
    Step,
    _sessions_held,
    _sessions_report,
    _summary,
    machine_figures,
    server_figures,
)
from server.bench.fanout_worker import Shared, Viewer, WorkerConfig, _result

T0, T1 = 1000.0, 1010.0
"""The measuring window of these tests (fake Unix seconds)."""


class _Clock:
    """Stands in for the worker module's ``time``: ``time()`` is whatever ``now`` is set to."""

    def __init__(self) -> None:
        self.now = 0.0

    def time(self) -> float:
        return self.now

    def process_time(self) -> float:
        return 0.0


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> _Clock:
    fake = _Clock()
    monkeypatch.setattr(worker, "time", fake)
    return fake


class _Transport:
    def __init__(self) -> None:
        self.written: list[bytes] = []
        self.closing = False

    def write(self, data: bytes) -> None:
        self.written.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closing

    def close(self) -> None:
        self.closing = True


def _frame(opcode: int, payload: bytes) -> bytes:
    assert len(payload) < 126
    return struct.pack("!BB", 0x80 | opcode, len(payload)) + payload


def _delta(n: int, t: float) -> bytes:
    body = msgpack.packb(
        {"type": "delta", "n": n, "t_srv": t, "codec": "q16z", "t_src": t, "d": b"xyz"},
        use_bin_type=True,
    )
    return _frame(0x2, body)


def _viewer(shared: Shared, clock: _Clock, opened: float = T0 - 2.0) -> Viewer:
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    viewer.transport = _Transport()  # type: ignore[assignment]
    viewer.open = True
    viewer.opened_at = opened
    return viewer


def _feed(viewer: Viewer, clock: _Clock, start: float, stop: float, first: int = 0) -> int:
    """Frames at 30 fps with receipt times in [start, stop); returns the next frame number."""
    n = first
    k = 0
    while start + k / FPS < stop:
        clock.now = start + k / FPS
        viewer.data_received(_delta(n, clock.now))
        n += 1
        k += 1
    return n


def _close_from_server(viewer: Viewer, clock: _Clock, at: float, code: int = 1000) -> None:
    clock.now = at
    viewer.data_received(_frame(0x8, struct.pack("!H", code) + b"bye"))


def _results(
    viewers: list[Viewer], shared: Shared, armed_at: float | None = T0 - 0.9
) -> dict[str, Any]:
    cfg = WorkerConfig(worker=0, host="127.0.0.1", port=1, viewers=("s",) * len(viewers))
    return _result(cfg, viewers, [], shared, [], (T0, T1)) | {
        "armed_at": armed_at,
        "cpu_pct": 10.0,
        "cpu_max_pct": 10.0,
    }


def _step(n: int) -> Step:
    return Step("test", 1, 1, ("s",) * n, seconds=T1 - T0)


# --- one viewer ------------------------------------------------------------------------------
async def test_a_viewer_streaming_through_the_window_is_held(clock: _Clock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    _feed(viewer, clock, T0 - 1.0, T1 + 0.5)
    assert viewer.frames == 300
    assert viewer.fps(T1 - T0) == pytest.approx(30.0)
    assert viewer.receiving_at(T1)
    assert viewer.whole_window(T0, T1)
    assert not shared.errors


async def test_a_viewer_the_server_closed_early_is_not_held_and_the_close_is_an_error(
    clock: _Clock,
) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    _feed(viewer, clock, T0 - 1.0, T0 + 1.0)
    _close_from_server(viewer, clock, T0 + 1.0, code=1001)  # "going away" is no excuse
    # one second of a ten-second window: 3 fps, not the 30 of the frames it did get
    assert viewer.fps(T1 - T0) == pytest.approx(3.0)
    assert not viewer.receiving_at(T1)
    assert not viewer.whole_window(T0, T1)
    assert viewer.closed_at == T0 + 1.0
    assert any("closed by server: 1001" in e for e in shared.errors)


async def test_a_viewer_that_stalled_inside_the_window_is_not_held(clock: _Clock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    n = _feed(viewer, clock, T0 - 1.0, T0 + 3.0)
    _feed(viewer, clock, T0 + 5.0, T1 + 0.5, first=n + 60)  # two silent seconds
    assert viewer.receiving_at(T1)  # still fine at the end ...
    assert not viewer.whole_window(T0, T1)  # ... but not for all of it
    assert viewer.max_interval > worker.STALL_SECONDS


async def test_a_viewer_that_connected_after_the_window_opened_is_not_held(clock: _Clock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock, opened=T0 + 0.5)
    _feed(viewer, clock, T0 + 0.5, T1 + 0.5)
    assert viewer.receiving_at(T1)
    assert not viewer.whole_window(T0, T1)


async def test_the_workers_own_closes_are_no_error(clock: _Clock) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    _feed(viewer, clock, T0 - 1.0, T1 + 0.5)
    shared.stopping = True
    _close_from_server(viewer, clock, T1 + 1.0)  # e.g. the raw server's 1001 at its stop
    assert not shared.errors
    assert viewer.whole_window(T0, T1)


async def test_viewers_read_the_window_as_the_parent_arms_it(clock: _Clock) -> None:
    """No poll loop runs here: a frame right after the parent writes the window counts."""
    window = [math.inf, math.inf]  # the shared array, as the parent and worker see it
    shared = Shared(window=window)
    viewer = _viewer(shared, clock)
    clock.now = T0 - 0.5
    viewer.data_received(_delta(1, clock.now))
    assert viewer.frames == 0
    window[0], window[1] = T0, T1  # the parent arms; the worker's loop has not woken
    clock.now = T0 + 0.001
    viewer.data_received(_delta(2, clock.now))
    assert viewer.frames == 1
    assert viewer.first == T0 + 0.001


# --- a step ----------------------------------------------------------------------------------
async def test_one_viewer_dropped_after_a_second_is_not_a_held_step(clock: _Clock) -> None:
    """30 frames, then closed; it used to read 29.8 fps, connected, held."""
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    _feed(viewer, clock, T0, T0 + 1.0)
    _close_from_server(viewer, clock, T0 + 1.0)
    s = _summary(_step(1), [_results([viewer], shared)], [], (T0, T1))
    assert s["fps_median"] == pytest.approx(3.0)
    assert s["connected"] == 0
    assert s["ever_connected"] == 1
    assert s["closed_early"] == s["ended_early"] == 1
    assert s["whole_window"] == 0
    assert not s["held"]
    assert any("closed by server: 1000" in e for e in s["errors"])


@pytest.mark.parametrize(("dropped", "held"), [(0, True), (1, True), (2, False)])
async def test_a_step_holds_with_at_most_one_percent_of_its_viewers_ended_early(
    clock: _Clock, dropped: int, held: bool
) -> None:
    """As ``facecast loadtest``: >= 99 % receiving (here: for the whole window)."""
    shared = Shared(window=[T0, T1])
    viewers = [_viewer(shared, clock) for _ in range(100)]
    for k, v in enumerate(viewers):
        _feed(v, clock, T0 - 0.5, (T0 + 5.0) if k < dropped else (T1 + 0.2))
    for v in viewers[:dropped]:
        _close_from_server(v, clock, T0 + 5.0)
    s = _summary(_step(100), [_results(viewers, shared)], [], (T0, T1))
    assert s["whole_window"] == 100 - dropped
    assert s["fps_median"] == pytest.approx(30.0)
    assert s["held"] is held


async def test_a_step_short_of_frames_is_not_held(clock: _Clock) -> None:
    """Every viewer on to the end, no gap, median 30 fps, but one of three got half its frames
    (its frames came at 15 fps: nothing was dropped, there was less to send)."""
    shared = Shared(window=[T0, T1])
    viewers = [_viewer(shared, clock) for _ in range(3)]
    _feed(viewers[0], clock, T0 - 0.5, T1 + 0.2)
    _feed(viewers[1], clock, T0 - 0.5, T1 + 0.2)
    slow = viewers[2]
    n, t = 0, T0 - 0.5
    while t < T1 + 0.2:  # 15 fps, no interval anywhere near STALL_SECONDS
        clock.now = t
        slow.data_received(_delta(n, t))
        n, t = n + 1, t + 2 / FPS
    s = _summary(_step(3), [_results(viewers, shared)], [], (T0, T1))
    assert s["fps_median"] == pytest.approx(30.0)
    assert s["whole_window"] == 3
    assert s["viewers_without_gap"] == 1.0
    assert s["frames"] < 0.98 * s["frames_expected"]
    assert not s["held"]


@pytest.mark.parametrize(("armed_at", "late"), [(T0 - 0.9, False), (T0 + 0.3, True), (None, True)])
async def test_a_worker_that_saw_the_window_late_is_flagged(
    clock: _Clock, armed_at: float | None, late: bool
) -> None:
    shared = Shared(window=[T0, T1])
    viewer = _viewer(shared, clock)
    _feed(viewer, clock, T0 - 0.5, T1 + 0.2)
    s = _summary(_step(1), [_results([viewer], shared, armed_at=armed_at)], [], (T0, T1))
    assert s["workers_armed_late"] == ([0] if late else [])
    assert any("saw the window" in w for w in s["warnings"]) is late
    assert s["held"]  # the viewers read the window themselves: no frame was lost


async def test_sessions_are_held_only_when_every_viewer_held_all_window(clock: _Clock) -> None:
    end = T0 + 100.0  # a long window: 1.5 s missing still leaves 29.55 fps
    shared = Shared(window=[T0, end])
    viewers = [_viewer(shared, clock) for _ in range(2)]
    viewers[0].session, viewers[1].session = "a", "b"
    _feed(viewers[0], clock, T0 - 0.5, end + 0.2)
    _feed(viewers[1], clock, T0 - 0.5, end - 1.5)  # its source went quiet before the end
    cfg = WorkerConfig(worker=0, host="127.0.0.1", port=1, viewers=("a", "b"))
    result = _result(cfg, viewers, [], shared, [], (T0, end)) | {
        "armed_at": T0 - 1.0,
        "cpu_pct": 1.0,
        "cpu_max_pct": 1.0,
    }
    step = _summary(Step("s", 1, 1, ("a", "b"), ("a", "b"), seconds=end - T0), [result], [])
    assert step["sessions_below_held"] == 0  # above the fps bar alone
    assert step["whole_window"] == 1
    assert step["frames"] >= 0.98 * step["frames_expected"]
    assert not _sessions_held(step, 2)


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
    assert not _sessions_held(step, 32)
    assert _sessions_held(step | {"viewers_without_gap": 1.0}, 32)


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
    r = _sessions_report("compact", 10_000, steps, {})
    assert r["max_sessions_held"] == 250
    assert r["measured_per_core"] == 250.0  # 250 / max(1, 0.44 cores)
    assert r["per_core"] == pytest.approx(1e6 / (30 * 59.0), abs=0.1)
    assert r["per_core_extrapolated"] is True
    assert r["session_cap"] == 256
    assert r["met"] is True  # judged on the extrapolated figure, which says so
    assert r["goal_judged_on"].startswith("per_core")
    assert r["measured_met"] is False


# --- CPU figures -----------------------------------------------------------------------------
def _snap(wall: float, **kw: float) -> Snapshot:
    base = dict.fromkeys(
        ("server", "server_user", "server_system", "busy", "steal", "driver", "bench"), 0.0
    )
    return Snapshot(wall=wall, **(base | kw))


def test_cpu_per_frame_is_the_servers_rate_over_the_window() -> None:
    cpu = CpuClock(os.getpid())
    a = _snap(T0 + 0.02, server=5.0, server_user=3.0, server_system=1.0)
    b = _snap(T1 + 0.08, server=6.0, server_user=3.6, server_system=1.4)
    fig = server_figures(a, b, 1000, (T0, T1), cpu)
    # 1 s of CPU in 10.06 s read; the window is 10 s: 0.994 s for its 1000 frames
    assert fig["cpu_us_per_frame"] == pytest.approx(1e6 * 1.0 / 10.06 * 10.0 / 1000, abs=0.01)
    assert fig["system_share"] == pytest.approx(0.4)
    assert fig["sampled_after_edges_ms"] == [20.0, 80.0]
    assert fig["cpu_clock"] == cpu.source


def test_other_processes_exclude_steal_and_this_benchmark() -> None:
    a = _snap(0.0)
    b = _snap(2.0, busy=3.0, steal=1.0, server=1.0, driver=0.2, bench=0.2)
    m = machine_figures(a, b, clients_cores=0.3)
    assert m["busy_cores"] == 1.5
    assert m["steal_cores"] == 0.5  # reported, never counted as other processes
    assert m["bench_cores"] == pytest.approx(0.5 + 0.1 + 0.1 + 0.3)
    assert m["other_processes_cores"] == pytest.approx(0.5)


def test_machine_busy_leaves_out_idle_iowait_steal_and_guest(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import server.bench.fanout as fanout

    class Times(NamedTuple):
        user: float
        nice: float
        system: float
        idle: float
        iowait: float
        irq: float
        softirq: float
        steal: float
        guest: float
        guest_nice: float

    # Linux counts guest time inside user already: 10 s of user includes the 3 s of guest
    fake = Times(10.0, 1.0, 2.0, 50.0, 5.0, 0.5, 0.5, 4.0, 3.0, 0.0)
    monkeypatch.setattr(psutil, "cpu_times", lambda: fake)
    assert fanout._machine_busy() == (14.0, 4.0)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's process CPU clock")
def test_cpu_clock_reads_a_process_in_nanoseconds() -> None:
    mine = CpuClock(os.getpid())
    assert mine.source == "process-cpu-clock"
    assert mine.resolution_s <= 1e-6
    before = mine.seconds()
    middle = time.process_time()  # the same clock, read through this process's own id
    after = mine.seconds()
    assert before <= middle <= after

    busy = "import sys\nx = sum(range(3_000_000))\nprint('done', flush=True)\nsys.stdin.readline()"
    child = subprocess.Popen(
        [sys.executable, "-c", busy], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "done"  # now it waits: its CPU stays put
        theirs = CpuClock(child.pid)
        assert theirs.source == "process-cpu-clock"
        t = psutil.Process(child.pid).cpu_times()
        # psutil's ticks and the ns clock count the same runtime, to a tick or two
        assert theirs.seconds() == pytest.approx(t.user + t.system, abs=0.03)
        assert theirs.seconds() > 0.01  # it did run: the import and the sum
    finally:
        assert child.stdin is not None
        child.stdin.close()
        child.wait(10)


def test_cpu_clock_falls_back_to_psutil(monkeypatch: pytest.MonkeyPatch) -> None:
    import server.bench.fanout as fanout

    monkeypatch.setattr(fanout, "_process_clock_works", lambda: False)
    clock = CpuClock(os.getpid())
    assert clock.describe() == {"source": "psutil", "resolution_s": 0.01}
    t = psutil.Process().cpu_times()
    assert clock.seconds() >= t.user + t.system


# --- the raw reference's bytes ---------------------------------------------------------------
class _Out:
    def __init__(self) -> None:
        self.items: list[dict[str, Any]] = []
        self.ready = threading.Event()

    def put(self, obj: Any, block: bool = True, timeout: float | None = None) -> None:
        self.items.append(obj)
        self.ready.set()


def _binary(data: str | bytes) -> bytes:
    assert isinstance(data, bytes), "the protocol is binary only"
    return data


@pytest.mark.timeout(30)
async def test_raw_reference_answers_each_source_frame_with_its_cycle_payload() -> None:
    """Frame n gets payload n % cycle, with the source's own stamp: same bytes, same basis."""
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from server.bench.fanout_raw import _serve

    payloads = [f"payload-{k}".encode() * (k + 1) for k in range(7)]
    out, stop = _Out(), threading.Event()
    server = asyncio.create_task(_serve(payloads, "q16z", out, stop, 20.0))
    try:
        async with asyncio.timeout(15.0):
            assert await asyncio.to_thread(out.ready.wait, 10.0), "no port reported"
            base = f"ws://127.0.0.1:{out.items[0]['port']}"
            proto = [Subprotocol(worker.SUBPROTOCOL)]
            async with (
                connect(f"{base}/ws/viewer", subprotocols=proto) as viewer,
                connect(f"{base}/ws/source", subprotocols=proto) as source,
            ):
                await viewer.send(msgpack.packb({"type": "hello", "role": "viewer"}))
                await source.send(msgpack.packb({"type": "hello", "role": "source"}))
                welcome = msgpack.unpackb(_binary(await source.recv()))
                assert welcome["type"] == "welcome"
                await asyncio.sleep(0.2)  # the viewer's hello is in before the frames
                numbers = list(range(3, 3 + 2 * len(payloads)))
                for n in numbers:
                    frame = {"type": "fap", "n": n, "t": 100.0 + n, "f": {1: 2}}
                    await source.send(msgpack.packb(frame, use_bin_type=True))
                got = [msgpack.unpackb(_binary(await viewer.recv())) for _ in numbers]
    finally:
        stop.set()
        await server
    assert [m["n"] for m in got] == numbers
    assert [m["d"] for m in got] == [payloads[n % len(payloads)] for n in numbers]
    assert [m["t_src"] for m in got] == [100.0 + n for n in numbers]
    assert {m["codec"] for m in got} == {"q16z"}
