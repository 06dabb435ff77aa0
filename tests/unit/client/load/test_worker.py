"""Load-test worker figures when the server drops or stalls viewers inside the window.

An in-process fake viewer endpoint on 127.0.0.1 streams 30 fps to every viewer; the session a
viewer asks for picks its fate once the test says so: ``close`` is closed (1001, non-fatal, so
the viewer library ends its iteration quietly), ``stall`` keeps the socket open and sends
nothing more, ``ok`` carries on. A viewer that is gone or starved by the end of the window must
neither count as connected nor report the rate of the frames it did get.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.server import ServerConnection, serve
from websockets.typing import Subprotocol

from client.load.config import LoadtestConfig
from client.load.summary import step_line, step_summary
from client.load.worker import STALL_SECONDS, WorkerConfig, _worker_main
from protocol.limits import SUBPROTOCOL
from protocol.messages import Codec, DeltaFrame, MeshInfo, ViewerHello
from protocol.wire import decode, encode

FPS = 30.0
PAYLOAD = np.zeros(3, np.float32).tobytes()
"""One vertex of f32 deltas: the worker does not decode, only the header matters."""


class Flag:
    """A ``multiprocessing.Event`` stand-in the worker polls with ``is_set``."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class Sink:
    def __init__(self) -> None:
        self.items: list[Any] = []

    def put(self, obj: Any, block: bool = True, timeout: float | None = None) -> None:
        self.items.append(obj)


@dataclass
class FakeServer:
    url: str
    misbehave: asyncio.Event
    connected: dict[str, int] = field(default_factory=dict)


@contextlib.asynccontextmanager
async def fake_server() -> AsyncIterator[FakeServer]:
    misbehave = asyncio.Event()
    counts: dict[str, int] = {}

    async def handler(ws: ServerConnection) -> None:
        data = await ws.recv()
        assert isinstance(data, bytes)
        hello = decode(data)
        assert isinstance(hello, ViewerHello)
        counts[hello.session] = counts.get(hello.session, 0) + 1
        await ws.send(encode(MeshInfo("fake", 1, Codec.F32, 0.001, 1.0)))
        start = time.monotonic()
        number = 0
        with contextlib.suppress(Exception):
            while True:
                if misbehave.is_set() and hello.session == "close":
                    await ws.close(1001, "going away")
                    return
                if misbehave.is_set() and hello.session == "stall":
                    await ws.wait_closed()
                    return
                now = time.time()
                await ws.send(encode(DeltaFrame(number, now, now, Codec.F32, PAYLOAD)))
                number += 1
                # An absolute schedule: 30 fps on average even when a tick runs late.
                await asyncio.sleep(max(0.0, start + number / FPS - time.monotonic()))

    async with serve(handler, "127.0.0.1", 0, subprotocols=[Subprotocol(SUBPROTOCOL)]) as server:
        port = server.sockets[0].getsockname()[1]
        fake = FakeServer(f"ws://127.0.0.1:{port}", misbehave, counts)
        yield fake


def worker_config(url: str, sessions: tuple[str, ...]) -> WorkerConfig:
    return WorkerConfig(
        worker=0,
        url=url,
        sessions=sessions,
        viewers=len(sessions),
        codec="f32",
        connect_concurrency=len(sessions),
        max_seconds=20.0,
    )


async def wait_for(condition: Any, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


@pytest.mark.timeout(30)
async def test_dropped_and_stalled_viewers_are_not_reported_as_holding() -> None:
    async with fake_server() as fake:
        measure, stop = Flag(), Flag()
        cfg = worker_config(fake.url, ("close", "stall", "ok"))
        worker = asyncio.create_task(_worker_main(cfg, Sink(), measure, stop))
        await wait_for(lambda: sum(fake.connected.values()) == 3, 10.0)
        await asyncio.sleep(0.3)
        measure.set()
        await asyncio.sleep(0.6)
        fake.misbehave.set()
        # Long enough after the stall for it to count as one, with margin for a slow machine.
        await asyncio.sleep(STALL_SECONDS + 0.6)
        stop.set()
        result = await asyncio.wait_for(worker, 10.0)

    window = result.window_s
    assert 1.5 < window < 4.0
    assert result.connected == 1  # only the ``ok`` viewer is connected and receiving
    assert result.ever_connected == 3
    assert result.failed == 0
    assert result.dropped_connections == 1
    assert result.stalled == 1
    assert result.ended_early == 2
    close_fps, stall_fps, ok_fps = result.fps
    # Delivered fps is over the whole window, not over the span in which frames flowed.
    for fps, frames in zip(result.fps, result.frames, strict=True):
        assert fps == pytest.approx(frames / window)
    assert ok_fps > 25.0
    assert close_fps < 0.6 * ok_fps
    assert stall_fps < 0.6 * ok_fps
    reasons = " | ".join(result.errors)
    assert "closed by the server before the step's stop" in reasons
    assert "stalled" in reasons

    cfg_step = LoadtestConfig(url=fake.url, steps=(3,))
    step = step_summary(3, [result], cfg_step, {"warnings": [], "errors": []})
    assert step["connected"] == 1
    assert step["ever_connected"] == 3
    assert (step["ended_early"], step["dropped_connections"], step["stalled"]) == (2, 1, 1)
    assert step["fps_median"] < 0.6 * ok_fps  # two of the three viewers were short-changed
    assert step["held"] is False
    line = step_line(step)
    assert "not held: 1/3 viewers receiving at the end, 2 ended early (1 closed, 1 stalled)" in line


@pytest.mark.timeout(30)
async def test_healthy_viewers_all_count_as_connected_at_full_rate() -> None:
    """The other side of the test above: nobody misbehaves, nobody is counted as ended."""
    async with fake_server() as fake:
        measure, stop = Flag(), Flag()
        cfg = worker_config(fake.url, ("ok", "ok"))
        worker = asyncio.create_task(_worker_main(cfg, Sink(), measure, stop))
        await wait_for(lambda: sum(fake.connected.values()) == 2, 10.0)
        await asyncio.sleep(0.3)
        measure.set()
        await asyncio.sleep(1.5)
        stop.set()
        result = await asyncio.wait_for(worker, 10.0)
    assert result.connected == result.ever_connected == 2
    assert result.ended_early == result.stalled == result.dropped_connections == 0
    assert all(25.0 < fps < 33.0 for fps in result.fps), result.fps
    assert result.errors == {}


@pytest.mark.timeout(30)
async def test_a_stop_before_the_window_opens_measures_nothing() -> None:
    """No measuring window: zero seconds and zero fps, not seconds since the epoch."""
    async with fake_server() as fake:
        measure, stop = Flag(), Flag()
        cfg = worker_config(fake.url, ("ok",))
        worker = asyncio.create_task(_worker_main(cfg, Sink(), measure, stop))
        await wait_for(lambda: sum(fake.connected.values()) == 1, 10.0)
        await asyncio.sleep(0.3)
        stop.set()
        result = await asyncio.wait_for(worker, 10.0)
    assert result.window_s == 0.0
    assert result.fps == [0.0]
    assert result.frames == [0]
