"""Fakes for the ``facecast bench fanout`` load worker: a clock, a transport, server frames.

Viewers (:class:`server.bench.fanout.worker.Viewer`) are fed server frames through their parser
with a fake clock, so every case is exact: no server, no timing. The measuring window of these
helpers is [:data:`T0`, :data:`T1`) in fake Unix seconds.
"""

from __future__ import annotations

import asyncio
import struct
from typing import Any

import msgpack

from server.bench.fanout.plan import FPS, Step
from server.bench.fanout.worker import Shared, Viewer, WorkerConfig, _result

T0, T1 = 1000.0, 1010.0
"""The measuring window of these tests (fake Unix seconds)."""


class FakeClock:
    """Stands in for the worker module's ``time``: ``time()`` is whatever ``now`` is set to."""

    def __init__(self) -> None:
        self.now = 0.0

    def time(self) -> float:
        return self.now

    def process_time(self) -> float:
        return 0.0


class FakeTransport(asyncio.Transport):
    """Keeps what the viewer writes (its pongs and close frames)."""

    def __init__(self) -> None:
        super().__init__()
        self.written: list[bytes] = []
        self.closing = False

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.written.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closing

    def close(self) -> None:
        self.closing = True


def server_frame(opcode: int, payload: bytes, fin: bool = True) -> bytes:
    """An unmasked server WebSocket frame, with a 7-, 16- or 64-bit payload length."""
    b0 = (0x80 if fin else 0) | opcode
    n = len(payload)
    if n < 126:
        return struct.pack("!BB", b0, n) + payload
    if n < 1 << 16:
        return struct.pack("!BBH", b0, 126, n) + payload
    return struct.pack("!BBQ", b0, 127, n) + payload


def delta_body(n: int, t_src: float, size: int = 3) -> bytes:
    """A ``delta`` message for frame ``n`` stamped ``t_src`` with a ``size``-byte payload."""
    return msgpack.packb(
        {
            "type": "delta",
            "n": n,
            "t_srv": t_src,
            "codec": "q16z",
            "t_src": t_src,
            "d": b"x" * size,
        },
        use_bin_type=True,
    )


def open_viewer(shared: Shared, opened: float = T0 - 2.0) -> Viewer:
    """A viewer whose connection opened at ``opened`` (fake Unix s), on a fake transport."""
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    viewer.transport = FakeTransport()
    viewer.open = True
    viewer.opened_at = opened
    return viewer


def feed(viewer: Viewer, clock: FakeClock, start: float, stop: float, first: int = 0) -> int:
    """Frames at 30 fps with receipt times in [start, stop); returns the next frame number."""
    n = first
    k = 0
    while start + k / FPS < stop:
        clock.now = start + k / FPS
        viewer.data_received(server_frame(0x2, delta_body(n, clock.now)))
        n += 1
        k += 1
    return n


def close_from_server(viewer: Viewer, clock: FakeClock, at: float, code: int = 1000) -> None:
    """The server closes ``viewer``'s connection at ``at`` with ``code``."""
    clock.now = at
    viewer.data_received(server_frame(0x8, struct.pack("!H", code) + b"bye"))


def worker_result(
    viewers: list[Viewer], shared: Shared, armed_at: float | None = T0 - 0.9
) -> dict[str, Any]:
    """One worker's result message for ``viewers`` over the window, as it would send it."""
    cfg = WorkerConfig(worker=0, host="127.0.0.1", port=1, viewers=("s",) * len(viewers))
    return _result(cfg, viewers, [], shared, [], (T0, T1)) | {
        "armed_at": armed_at,
        "cpu_pct": 10.0,
        "cpu_max_pct": 10.0,
    }


def window_step(n: int) -> Step:
    """A step of ``n`` viewers of session ``s`` measured over the window."""
    return Step("test", 1, 1, ("s",) * n, seconds=T1 - T0)
