"""Load-generator process for ``facecast bench fanout``: lightweight viewers and paced sources.

The figures of a fan-out benchmark are only the server's if the load generator has CPU to
spare. On a 2-core machine the ``websockets`` client library costs about as much per received
message as the server does to send it, so these viewers speak the client side of RFC 6455
directly on an :class:`asyncio.Protocol`: the handshake, unmasked server frames parsed in
place, ping → pong, close. Each ``delta`` message is unpacked with msgpack for its frame number
and source timestamp; the payload is not decoded (decoding is the viewer library's business
and is measured by ``bench codec``). Sources send FAP frames prepared by the parent (plain
msgpack maps, number and timestamp filled in per send) on an absolute 30 fps schedule.

Client frames must be masked (RFC 6455 §5.3); they use the all-zero masking key, which leaves
the payload as it is. The key exists to stop cache poisoning through proxies that do not
understand WebSocket, which cannot happen on loopback, and the servers under test accept it.

One worker is one ``spawn`` process (:func:`worker_main`). The parent shares a two-slot
``window`` (Unix seconds: start, end; a lock-free shared array) and a ``stop`` event. Every
viewer reads the window's bounds from the shared array for each message, so no frame is missed
however late the worker's own 0.25 s poll loop runs; the loop only times the worker's CPU and
reports when it first saw the window (``armed_at``), which the parent checks.

Delivered fps is *frames received inside the window / the window's length* (as in
:mod:`client.load.worker`): a viewer the server closed or stopped feeding half-way shows
half the fps, not the rate of the frames it did get. A viewer was *receiving for the whole
window* when its connection was open before the window and still open at its end, its first
and last frames in the window fall within :data:`STALL_SECONDS` of the window's edges, and no
two of its frames in the window are further apart than that. Every close the worker did not
ask for (any code, 1000 and 1001 included, or a connection lost without a close) is recorded
as an error with the time it happened.

The worker reports on a queue, as builtins only:

* ``{"kind": "progress", ...}`` about four times a second (connected, streaming, CPU %);
* ``{"kind": "result", ...}`` once: per-viewer frames, fps and gaps in the window, how many
  viewers were receiving at the window's end and for all of it, latencies (``float64`` bytes,
  seconds, source stamp → receipt), and the worker's CPU in the window.

Every loop is bounded: connections by the configuration, time by ``max_seconds``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import math
import os
import resource
import struct
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import msgpack

SUBPROTOCOL = "facecast.v1"
"""Mirrors ``protocol.limits.SUBPROTOCOL`` (the worker stays free of numpy imports)."""
WS_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
MAX_LATENCIES = 4_000_000
"""Latency samples kept per worker (32 MB); beyond it the rest are counted, not stored."""
MAX_SECONDS = 900.0
PROGRESS_PERIOD = 0.25
STALL_SECONDS = 1.0
"""A viewer without a frame for this long inside the window was not receiving all of it (30
frames due); the same threshold as ``client.load.worker.STALL_SECONDS``."""
HANDSHAKE_LIMIT = 16 * 1024
"""Largest HTTP response head accepted from the server."""

_OP_CONT, _OP_BINARY, _OP_CLOSE, _OP_PING = 0x0, 0x2, 0x8, 0x9


class QueueLike(Protocol):
    def put(self, obj: Any, block: bool = ..., timeout: float | None = ...) -> None: ...


class EventLike(Protocol):
    def is_set(self) -> bool: ...


class WindowLike(Protocol):
    def __getitem__(self, index: int) -> float: ...


@dataclass(frozen=True, slots=True)
class WorkerConfig:
    """What one worker does; every field is a builtin so it crosses ``spawn`` as it is.

    Attributes:
        worker: index, echoed in every report.
        host, port: the server (loopback only; checked).
        viewers: session name of each viewer this worker opens.
        sources: sessions this worker publishes into, one source each.
        frames: FAP wire maps (``type``/``f``/``vis``...) cycled by the sources; ``n`` and
            ``t`` are set per send.
        mesh, codec, compact: what the viewers ask for (compact: the operator once, then the
            source's FAP frames; the viewer deforms).
        fps: source rate.
        phase: this worker's share of the source schedule offset, 0..1 of a period.
        connect_rate: viewer connections opened per second at most.
        max_seconds: hard deadline of the whole worker.
    """

    worker: int
    host: str
    port: int
    viewers: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    frames: tuple[dict[str, Any], ...] = ()
    mesh: str | None = None
    codec: str = "q16z"
    compact: bool = False
    fps: float = 30.0
    phase: float = 0.0
    connect_rate: float = 500.0
    max_seconds: float = 120.0


def _mask_frame(opcode: int, payload: bytes) -> bytes:
    """A client frame (FIN set) with the all-zero masking key (see the module docstring)."""
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        head = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
    return head + b"\0\0\0\0" + payload


def _never() -> list[float]:
    return [math.inf, math.inf]


@dataclass(slots=True)
class Shared:
    """State shared by every connection of one worker (one event loop, no locking).

    Attributes:
        window: the measuring window, Unix seconds [start, end); the parent's shared array
            (written by the parent, read by every viewer per message), inf until armed.
        stopping: set when the worker closes its own connections (those closes are no error).
    """

    window: WindowLike = field(default_factory=_never)
    stopping: bool = False
    latencies: array[float] = field(default_factory=lambda: array("d"))
    latencies_lost: int = 0
    errors: dict[str, int] = field(default_factory=dict)

    def error(self, text: str) -> None:
        key = text[:160]
        self.errors[key] = self.errors.get(key, 0) + 1


class _Conn(asyncio.Protocol):
    """One client WebSocket connection: handshake, then whole server messages to ``on_message``."""

    role = "connection"

    def __init__(self, shared: Shared, host: str, port: int, path: str) -> None:
        self.shared = shared
        self.transport: asyncio.Transport | None = None
        self.buf = bytearray()
        self.fragments: bytearray | None = None
        self.open = False
        self.closed = False
        self.closed_at: float | None = None
        """``time.time()`` when the connection closed (by either side), None while open."""
        self.done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._key = base64.b64encode(os.urandom(16))
        self._request = (
            (
                f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                "Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n"
            ).encode()
            + b"Sec-WebSocket-Key: "
            + self._key
            + b"\r\n\r\n"
        )

    # -- asyncio.Protocol ----------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        transport.write(self._request)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.closed_at is None:  # no close frame first: the server went away
            why = f"{type(exc).__name__}: {exc}" if exc is not None else "no close frame"
            self._ended(f"connection lost ({why})")
        self.closed = True
        if not self.done.done():
            self.done.set_result(None)

    def data_received(self, data: bytes) -> None:
        buf = self.buf
        buf += data
        if not self.open and not self._handshake():
            return
        pos, end = 0, len(buf)
        while end - pos >= 2:
            b0, b1 = buf[pos], buf[pos + 1]
            size = b1 & 0x7F
            head = 2
            if size == 126:
                if end - pos < 4:
                    break
                size = (buf[pos + 2] << 8) | buf[pos + 3]
                head = 4
            elif size == 127:
                if end - pos < 10:
                    break
                size = int.from_bytes(buf[pos + 2 : pos + 10], "big")
                head = 10
            stop = pos + head + size
            if stop > end:
                break
            opcode = b0 & 0x0F
            if opcode == _OP_BINARY and b0 & 0x80:
                self.on_message(bytes(buf[pos + head : stop]))
            else:
                self._control(b0, opcode, bytes(buf[pos + head : stop]))
            pos = stop
        if pos:
            del buf[:pos]

    # -- helpers -------------------------------------------------------------------------------
    def _handshake(self) -> bool:
        buf = self.buf
        mark = buf.find(b"\r\n\r\n")
        if mark < 0:
            if len(buf) > HANDSHAKE_LIMIT:
                self.fail("oversized handshake response")
            return False
        head = bytes(buf[:mark]).decode("latin-1")
        del buf[: mark + 4]
        lines = head.split("\r\n")
        if not lines[0].startswith("HTTP/1.1 101"):
            self.fail(f"handshake refused: {lines[0]}")
            return False
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        accept = base64.b64encode(hashlib.sha1(self._key + WS_GUID).digest()).decode()
        if headers.get("sec-websocket-accept") != accept:
            self.fail("handshake: bad Sec-WebSocket-Accept")
            return False
        if "sec-websocket-extensions" in headers:
            self.fail(f"server negotiated extensions: {headers['sec-websocket-extensions']}")
            return False
        self.open = True
        self.on_open()
        return True

    def _control(self, b0: int, opcode: int, payload: bytes) -> None:
        if opcode == _OP_PING:
            self.send(0xA, payload)
        elif opcode == _OP_CLOSE:
            if not self.closed:
                self.send(_OP_CLOSE, payload[:2])
                self.closed = True
                code = struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else 1005
                # 1000/1001 too: a viewer the server let go mid-run stopped receiving.
                self._ended(f"closed by server: {code} {payload[2:].decode(errors='replace')}")
                assert self.transport is not None
                self.transport.close()
        elif opcode in (_OP_BINARY, _OP_CONT):  # a fragmented message
            if opcode == _OP_BINARY:
                self.fragments = bytearray(payload)
            elif self.fragments is not None:
                self.fragments += payload
            if b0 & 0x80 and self.fragments is not None:
                whole, self.fragments = bytes(self.fragments), None
                self.on_message(whole)
        # pong and text frames are ignored: the protocol never sends text

    def send(self, opcode: int, payload: bytes) -> None:
        transport = self.transport
        if transport is not None and not transport.is_closing():
            transport.write(_mask_frame(opcode, payload))

    def _ended(self, why: str) -> None:
        """The connection is over at ``time.time()``; an error unless the worker is stopping."""
        if self.closed_at is not None:
            return
        self.closed_at = time.time()
        if not self.shared.stopping:
            self.shared.error(f"{self.role} {why}")

    def fail(self, why: str) -> None:
        self.shared.error(why)
        if self.closed_at is None:
            self.closed_at = time.time()
        self.closed = True
        if self.transport is not None:
            self.transport.close()
        if not self.done.done():
            self.done.set_result(None)

    def close(self) -> None:
        if not self.closed and self.open:
            self.send(_OP_CLOSE, struct.pack("!H", 1000))
        if self.closed_at is None:
            self.closed_at = time.time()
        self.closed = True
        if self.transport is not None:
            self.transport.close()

    # -- subclass hooks ------------------------------------------------------------------------
    def on_open(self) -> None: ...

    def on_message(self, data: bytes) -> None: ...


class Viewer(_Conn):
    """A viewer: counts frames (``delta``, or ``fap`` when compact) inside the shared window.

    ``first``/``last`` are the ``time.time()`` of its first and last frames inside the window,
    ``max_interval`` the longest time between two of them (s); ``bytes`` the whole messages'.
    """

    role = "viewer"

    def __init__(
        self,
        shared: Shared,
        host: str,
        port: int,
        session: str,
        mesh: str | None,
        codec: str,
        compact: bool = False,
    ) -> None:
        super().__init__(shared, host, port, "/ws/viewer")
        hello: dict[str, Any] = {
            "type": "hello",
            "role": "viewer",
            "v": 1,
            "session": session,
            "codec": codec,
            "compact": compact,
        }
        if mesh is not None:
            hello["mesh"] = mesh
        self._hello = msgpack.packb(hello, use_bin_type=True)
        self.session = session
        self.streaming = False
        self.frames = 0
        self.first = 0.0
        self.last = 0.0
        self.max_interval = 0.0
        self.gaps = 0
        self.last_number: int | None = None
        """The previous frame's number; None before the first and after a ``status``."""
        self.bytes = 0
        self.opened_at: float | None = None

    def on_open(self) -> None:
        self.opened_at = time.time()
        self.send(_OP_BINARY, self._hello)

    def on_message(self, data: bytes) -> None:
        now = time.time()
        msg = msgpack.unpackb(data, raw=False, strict_map_key=False)
        kind = msg.get("type")
        if kind == "delta":
            t_src = msg.get("t_src")
        elif kind == "fap":  # compact viewers: the source's frames, relayed
            t_src = msg.get("t")
        else:
            if kind == "error":
                self.shared.error(f"error message: {msg.get('message')}")
            elif kind == "status":  # the source came or went: its numbering is not the last one's
                self.last_number = None
            return
        self.streaming = True
        shared = self.shared
        window = shared.window  # read per message: see the module docstring
        if not window[0] <= now < window[1]:
            self.last_number = msg["n"]
            return
        number = msg["n"]
        if self.frames == 0:
            self.first = now
        else:
            last = self.last_number
            if last is not None and number > last + 1:
                self.gaps += number - last - 1
            if now - self.last > self.max_interval:
                self.max_interval = now - self.last
        self.last_number = number
        self.last = now
        self.frames += 1
        self.bytes += len(data)
        if t_src is not None:
            if len(shared.latencies) < MAX_LATENCIES:
                shared.latencies.append(now - t_src)
            else:
                shared.latencies_lost += 1

    def fps(self, window_s: float) -> float:
        """Delivered fps: frames inside the window / its length ``window_s`` (0 if empty)."""
        return self.frames / window_s if window_s > 0 else 0.0

    def receiving_at(self, t1: float) -> bool:
        """Open at the window's end ``t1`` and a window frame within :data:`STALL_SECONDS` of it."""
        if self.opened_at is None or self.frames == 0:
            return False
        if self.closed_at is not None and self.closed_at < t1:
            return False
        return self.last >= t1 - STALL_SECONDS

    def whole_window(self, t0: float, t1: float) -> bool:
        """Connected and receiving from ``t0`` to ``t1`` (see the module docstring)."""
        return (
            self.receiving_at(t1)
            and self.opened_at is not None
            and self.opened_at <= t0
            and self.first <= t0 + STALL_SECONDS
            and self.max_interval <= STALL_SECONDS
        )


class Source(_Conn):
    """A source: hello, wait for ``welcome``, then frames from :meth:`send_frame`."""

    role = "source"

    def __init__(self, shared: Shared, host: str, port: int, session: str, fps: float) -> None:
        super().__init__(shared, host, port, "/ws/source")
        self._hello = msgpack.packb(
            {"type": "hello", "role": "source", "v": 1, "session": session, "fps": fps},
            use_bin_type=True,
        )
        self.session = session
        self.welcomed: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self.sent = 0

    def on_open(self) -> None:
        self.send(_OP_BINARY, self._hello)

    def on_message(self, data: bytes) -> None:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=False)
        kind = msg.get("type")
        if kind == "welcome" and not self.welcomed.done():
            self.welcomed.set_result(None)
        elif kind == "error":
            self.shared.error(f"source error message: {msg.get('message')}")

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)
        if not self.welcomed.done():
            self.welcomed.set_exception(ConnectionError("source closed before welcome"))

    def send_frame(self, number: int, wire: dict[str, Any]) -> None:
        wire["n"] = number
        wire["t"] = time.time()
        self.send(_OP_BINARY, msgpack.packb(wire, use_bin_type=True))
        self.sent += 1


async def _pace(
    source: Source,
    frames: Sequence[dict[str, Any]],
    fps: float,
    start: float,
    deadline: float,
    late: list[float],
) -> None:
    """Frames on an absolute schedule (no drift); a late tick is sent at once and recorded."""
    loop = asyncio.get_running_loop()
    period = 1.0 / fps
    wires = [dict(f) for f in frames]
    number = 0
    while not source.closed and loop.time() < deadline:
        target = start + number * period
        delay = target - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        elif -delay > period:
            late.append(-delay)
        source.send_frame(number, wires[number % len(wires)])
        number += 1


def _raise_fd_limit(needed: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = needed + 256 if hard == resource.RLIM_INFINITY else min(hard, needed + 256)
    if want > soft:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


async def _connect(factory: Any, host: str, port: int, shared: Shared) -> bool:
    loop = asyncio.get_running_loop()
    try:
        async with asyncio.timeout(15.0):
            await loop.create_connection(factory, host, port)
    except (OSError, TimeoutError) as exc:
        shared.error(f"connect: {type(exc).__name__}: {exc}")
        return False
    return True


async def _main(
    cfg: WorkerConfig, out: QueueLike, window: WindowLike, stop: EventLike
) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    shared = Shared(window=window)
    deadline = loop.time() + min(cfg.max_seconds, MAX_SECONDS)
    late: list[float] = []
    sources, pacers = await _start_sources(cfg, shared, deadline, late)
    viewers, connecting = await _start_viewers(cfg, shared, stop, deadline)
    armed_at, cpu_window, cpu_max = await _watch(cfg, out, window, stop, deadline, viewers, sources)
    for pacer in pacers:
        pacer.cancel()
    for pending in list(connecting):
        pending.cancel()
    await asyncio.gather(*pacers, *connecting, return_exceptions=True)
    shared.stopping = True
    for conn in [*viewers, *sources]:
        conn.close()
    await asyncio.sleep(0.05)  # let the close frames go out
    return _result(cfg, viewers, sources, shared, late, (float(window[0]), float(window[1]))) | {
        "armed_at": armed_at,
        "cpu_pct": cpu_window,
        "cpu_max_pct": max(cpu_max, cpu_window),
    }


async def _start_sources(
    cfg: WorkerConfig, shared: Shared, deadline: float, late: list[float]
) -> tuple[list[Source], list[asyncio.Task[None]]]:
    """Connect the sources, wait for their welcomes, and start pacing each (late ticks go to
    ``late``): (the connected sources, their pacing tasks)."""
    loop = asyncio.get_running_loop()
    sources: list[Source] = []
    pacers: list[asyncio.Task[None]] = []
    for session in cfg.sources:
        src = Source(shared, cfg.host, cfg.port, session, cfg.fps)
        if await _connect(lambda src=src: src, cfg.host, cfg.port, shared):
            sources.append(src)
    if sources:
        with contextlib.suppress(ConnectionError, TimeoutError):
            async with asyncio.timeout(20.0):
                await asyncio.gather(*(s.welcomed for s in sources), return_exceptions=True)
        # Spread the sources over the period so frames arrive as from independent sources.
        count = len(sources)
        t = loop.time() + 0.05
        for k, src in enumerate(sources):
            offset = (cfg.phase + k / count) / cfg.fps
            pacers.append(
                asyncio.create_task(_pace(src, cfg.frames, cfg.fps, t + offset, deadline, late))
            )
    return sources, pacers


async def _start_viewers(
    cfg: WorkerConfig, shared: Shared, stop: EventLike, deadline: float
) -> tuple[list[Viewer], set[asyncio.Task[bool]]]:
    """Start connecting the viewers at ``cfg.connect_rate`` per second: (every viewer, the
    connections still being made)."""
    loop = asyncio.get_running_loop()
    viewers: list[Viewer] = []
    connecting: set[asyncio.Task[bool]] = set()
    next_at = loop.time()
    for session in cfg.viewers:
        if stop.is_set() or loop.time() > deadline:
            break
        viewer = Viewer(shared, cfg.host, cfg.port, session, cfg.mesh, cfg.codec, cfg.compact)
        viewers.append(viewer)
        task = asyncio.create_task(_connect(lambda v=viewer: v, cfg.host, cfg.port, shared))
        connecting.add(task)
        task.add_done_callback(connecting.discard)
        next_at += 1.0 / cfg.connect_rate
        delay = next_at - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
    return viewers, connecting


async def _watch(
    cfg: WorkerConfig,
    out: QueueLike,
    window: WindowLike,
    stop: EventLike,
    deadline: float,
    viewers: Sequence[Viewer],
    sources: Sequence[Source],
) -> tuple[float | None, float, float]:
    """Report progress every ``PROGRESS_PERIOD`` s until ``stop`` or the deadline, timing this
    process's CPU over the window: (when the window was first seen, Unix s; CPU % over the
    window; the highest CPU % of one period inside it)."""
    loop = asyncio.get_running_loop()
    cpu_t0: float | None = None
    cpu_t1: float | None = None
    wall_t0 = wall_t1 = 0.0
    armed_at: float | None = None
    last_cpu, last_wall = time.process_time(), time.monotonic()
    cpu_max = 0.0
    while loop.time() < deadline:
        t0, t1 = float(window[0]), float(window[1])
        now = time.time()
        if armed_at is None and math.isfinite(t0):
            armed_at = now
        if cpu_t0 is None and now >= t0:
            cpu_t0, wall_t0 = time.process_time(), now
        if cpu_t0 is not None and cpu_t1 is None and now >= t1:
            cpu_t1, wall_t1 = time.process_time(), now
        if stop.is_set():
            break
        cpu_now, wall_now = time.process_time(), time.monotonic()
        cpu_pct = 100.0 * (cpu_now - last_cpu) / max(wall_now - last_wall, 1e-6)
        last_cpu, last_wall = cpu_now, wall_now
        if cpu_t0 is not None and cpu_t1 is None:
            cpu_max = max(cpu_max, cpu_pct)
        with contextlib.suppress(Exception):
            out.put(_progress(cfg, viewers, sources, cpu_pct), timeout=1.0)
        await asyncio.sleep(PROGRESS_PERIOD)
    if cpu_t0 is not None and cpu_t1 is None:
        cpu_t1, wall_t1 = time.process_time(), time.time()
    cpu_window = 0.0
    if cpu_t0 is not None and cpu_t1 is not None and wall_t1 > wall_t0:
        cpu_window = 100.0 * (cpu_t1 - cpu_t0) / (wall_t1 - wall_t0)
    return armed_at, cpu_window, cpu_max


def _progress(
    cfg: WorkerConfig, viewers: Sequence[Viewer], sources: Sequence[Source], cpu_pct: float
) -> dict[str, Any]:
    return {
        "kind": "progress",
        "worker": cfg.worker,
        "connected": sum(1 for v in viewers if v.open and not v.closed),
        "streaming": sum(1 for v in viewers if v.streaming and not v.closed),
        "sources": sum(1 for s in sources if s.welcomed.done() and not s.closed),
        "cpu": cpu_pct,
    }


def _result(
    cfg: WorkerConfig,
    viewers: Sequence[Viewer],
    sources: Sequence[Source],
    shared: Shared,
    late: Sequence[float],
    window: tuple[float, float],
) -> dict[str, Any]:
    """The figures of one worker's viewers and sources over ``window`` (Unix s, [t0, t1))."""
    t0, t1 = window
    window_s = t1 - t0 if math.isfinite(t0) and math.isfinite(t1) and t1 > t0 else 0.0
    opened = [v for v in viewers if v.opened_at is not None]
    return {
        "kind": "result",
        "worker": cfg.worker,
        "viewers": len(cfg.viewers),
        "window": [t0, t1],
        "window_s": window_s,
        # as client.load.runner: connected = still connected and receiving at the window's end
        "connected": sum(1 for v in viewers if v.receiving_at(t1)),
        "ever_connected": len(opened),
        "whole_window": sum(1 for v in viewers if v.whole_window(t0, t1)),
        "closed_early": sum(1 for v in opened if v.closed_at is not None and v.closed_at < t1),
        "ended_early": sum(1 for v in opened if not v.receiving_at(t1)),
        "interval_max_s": max((v.max_interval for v in viewers), default=0.0),
        "streaming": sum(1 for v in viewers if v.streaming),
        "sessions": [v.session for v in viewers],
        "frames": [v.frames for v in viewers],
        "fps": [v.fps(window_s) for v in viewers],
        "gaps": [v.gaps for v in viewers],
        "bytes": sum(v.bytes for v in viewers),
        "latencies": shared.latencies.tobytes(),
        "latencies_lost": shared.latencies_lost,
        "sources": len(sources),
        "source_frames": sum(s.sent for s in sources),
        "source_late": len(late),
        "source_late_max_ms": 1e3 * max(late, default=0.0),
        "errors": dict(sorted(shared.errors.items(), key=lambda kv: -kv[1])[:5]),
    }


def worker_main(cfg: WorkerConfig, out: QueueLike, window: WindowLike, stop: EventLike) -> None:
    """Process entry point (importable for ``spawn``); reports a result or an error."""
    if cfg.host not in ("127.0.0.1", "::1", "localhost"):
        out.put({"kind": "error", "worker": cfg.worker, "error": f"{cfg.host} is not loopback"})
        return
    _raise_fd_limit(len(cfg.viewers) + len(cfg.sources))
    try:
        result = asyncio.run(_main(cfg, out, window, stop))
    except Exception as exc:  # the parent must hear about a crash, not wait for a result
        out.put({"kind": "error", "worker": cfg.worker, "error": f"{type(exc).__name__}: {exc}"})
        return
    out.put(result)
