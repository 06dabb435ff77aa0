"""SourceClient / ViewerClient against a scripted WebSocket server on loopback.

A minimal facecast.v1 peer (websockets' asyncio server) lets each test decide exactly when the
connection drops and with which close code, which the real server cannot be made to do on cue.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from http import HTTPStatus

import numpy as np
import pytest
from websockets.asyncio.server import ServerConnection, serve
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from client.backoff import BackoffPolicy
from client.connection import CLOSE_TIMEOUT, open_link
from client.errors import ConnectError, ServerRefused
from client.source import SourceClient
from client.viewer import ViewerClient
from protocol.codecs import encode_deltas
from protocol.frame import FapFrame
from protocol.limits import SUBPROTOCOL
from protocol.messages import (
    Codec,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from protocol.wire import decode, encode

WS_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455 §1.3
FAST = BackoffPolicy(initial=0.01, maximum=0.05, jitter=0.0, max_attempts=20)
V = 5
STEP = 1e-3

Handler = Callable[[ServerConnection], Awaitable[None]]


@asynccontextmanager
async def scripted(
    handler: Handler,
    subprotocol: str | None = SUBPROTOCOL,
    process_request: Callable[[ServerConnection, Request], Response | None] | None = None,
) -> AsyncIterator[str]:
    """A loopback server running ``handler`` per connection; yields its ws:// base URL."""
    protocols = [Subprotocol(subprotocol)] if subprotocol else None

    def select(conn: ServerConnection, offered: object) -> Subprotocol | None:
        return Subprotocol(subprotocol) if subprotocol else None

    async with serve(
        handler,
        "127.0.0.1",
        0,
        subprotocols=protocols,
        select_subprotocol=select,
        process_request=process_request,
    ) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        yield f"ws://127.0.0.1:{port}"


async def test_source_reconnects_after_a_drop_and_counts_it() -> None:
    connections: list[list[FapFrame]] = []

    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, SourceHello)
        await ws.send(encode(Welcome(hello.session, 60.0)))
        frames: list[FapFrame] = []
        connections.append(frames)
        async for data in ws:
            msg = decode(data)  # type: ignore[arg-type]
            if isinstance(msg, FapMessage):
                frames.append(msg.frame)
                if len(connections) == 1 and len(frames) == 3:
                    await ws.close(1011, "simulated crash")
                    return

    async with (
        scripted(handler) as url,
        SourceClient(url, "s1", fps=30, backoff=FAST) as source,
    ):
        sent = []
        for i in range(10):
            # A .fap file's stream-relative time (i / fps) is replaced by the send time.
            frame = FapFrame.from_mapping({3: 100.0 + i}, number=i + 1, timestamp=i / 30)
            sent.append(await source.send(frame))
            await asyncio.sleep(0.02)
        counters = source.counters
    assert counters.reconnects == 1
    # The reader saw the close before the next send: that frame went on the new connection
    # (it used to be written into the dead socket and lost).
    assert counters.dropped == 0
    assert sent == [True] * 10
    assert len(connections) == 2
    assert [f.number for f in connections[0]] == [1, 2, 3]
    assert [f.number for f in connections[1]] == list(range(4, 11))
    # Frames carry a Unix timestamp stamped at send time.
    for frame in connections[0] + connections[1]:
        assert frame.timestamp is not None
        assert abs(frame.timestamp - time.time()) < 5


async def test_source_refused_by_error_message_is_not_retried() -> None:
    attempts = 0

    async def handler(ws: ServerConnection) -> None:
        nonlocal attempts
        attempts += 1
        await ws.recv()
        await ws.send(encode(ErrorMessage(1008, "bad source token")))
        await ws.close(1008, "bad source token")

    async with scripted(handler) as url:
        with pytest.raises(ServerRefused, match="bad source token") as info:
            async with SourceClient(url, "s1", token="nope", backoff=FAST):
                pass
    assert info.value.close_code == 1008
    assert "token" in str(info.value)
    assert attempts == 1


async def test_a_frame_that_waited_out_a_slow_reconnect_is_dropped_as_stale() -> None:
    # The server closed (1001) after one frame and answers the reconnect only 0.8 s later:
    # the frame handed to send() meanwhile is a pose that old, and must not go out as new.
    connections: list[list[int]] = []

    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, SourceHello)
        if connections:
            await asyncio.sleep(0.8)
        await ws.send(encode(Welcome(hello.session, 60.0)))
        numbers: list[int] = []
        connections.append(numbers)
        async for data in ws:
            msg = decode(data)  # type: ignore[arg-type]
            if isinstance(msg, FapMessage):
                numbers.append(msg.frame.number)
                if len(connections) == 1:
                    await ws.close(1001, "going away")
                    return

    async with scripted(handler) as url, SourceClient(url, "s1", backoff=FAST) as source:
        assert await source.send(FapFrame.from_mapping({3: 1.0}, number=1))
        await asyncio.sleep(0.1)  # the close reaches the client's reader
        assert not await source.send(FapFrame.from_mapping({3: 2.0}, number=2))
        assert await source.send(FapFrame.from_mapping({3: 3.0}, number=3))
        await asyncio.sleep(0.1)
        counters = source.counters
    assert (counters.sent, counters.dropped, counters.reconnects) == (2, 1, 1)
    assert connections == [[1], [3]]


async def test_try_again_later_is_retried_not_a_refusal() -> None:
    # 1013 means "not now" (the session has a source, the mesh is loading, the server is
    # full): a source must retry, as after a network blip its own stale lease answers so.
    attempts = 0

    async def handler(ws: ServerConnection) -> None:
        nonlocal attempts
        attempts += 1
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, SourceHello)
        if attempts <= 2:
            await ws.send(encode(ErrorMessage(1013, "session 's1' already has a source")))
            await ws.close(1013, "try again later")
            return
        await ws.send(encode(Welcome(hello.session, 60.0)))
        await ws.wait_closed()

    async with scripted(handler) as url, SourceClient(url, "s1", backoff=FAST) as source:
        assert source.connected
    assert attempts == 3


async def test_a_draining_servers_refused_upgrade_is_retried_on_reconnect() -> None:
    # A server draining for shutdown answers new upgrades with 403 for a second or two: a
    # reconnecting viewer used to give up for good ("check --token").
    connections = 0

    def gate(conn: ServerConnection, request: Request) -> Response | None:
        nonlocal connections
        connections += 1
        if connections in (2, 3):
            return conn.respond(HTTPStatus.FORBIDDEN, "draining\n")
        return None

    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, ViewerHello)
        await ws.send(encode(MeshInfo("m", V, hello.codec, STEP, 1.0)))
        n = connections
        payload = encode_deltas(hello.codec, np.zeros((V, 3), np.float32), STEP)
        await ws.send(encode(DeltaFrame(n, time.time(), time.time(), hello.codec, payload)))
        if n == 1:
            await ws.close(1001, "restarting")
        else:
            await ws.wait_closed()

    async with (
        scripted(handler, process_request=gate) as url,
        ViewerClient(url, "s1", codec="q16", backoff=FAST) as viewer,
    ):
        numbers = []
        async with asyncio.timeout(10):
            async for update in viewer:
                numbers.append(update.number)
                if len(numbers) == 2:
                    break
    assert numbers == [1, 4]
    assert connections == 4
    assert viewer.counters.reconnects == 1


@pytest.mark.parametrize("role", ["viewer", "source"])
async def test_a_503_retry_after_is_waited_out_before_the_next_attempt(role: str) -> None:
    # facecast answers upgrades during its drain with 503 + Retry-After: 1. Both clients wait
    # that long instead of spending their (here 10 ms) back-off steps against it.
    attempts: list[float] = []

    def gate(conn: ServerConnection, request: Request) -> Response | None:
        attempts.append(time.monotonic())
        if len(attempts) == 2:
            response = conn.respond(HTTPStatus.SERVICE_UNAVAILABLE, "shutting down\n")
            response.headers["Retry-After"] = "1"
            return response
        return None

    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        if isinstance(hello, ViewerHello):
            await ws.send(encode(MeshInfo("m", V, hello.codec, STEP, 1.0)))
            payload = encode_deltas(hello.codec, np.zeros((V, 3), np.float32), STEP)
            n = len(attempts)
            await ws.send(encode(DeltaFrame(n, time.time(), time.time(), hello.codec, payload)))
        else:
            assert isinstance(hello, SourceHello)
            await ws.send(encode(Welcome(hello.session, 60.0)))
        if len(attempts) == 1:
            await ws.close(1001, "restarting")
        else:
            await ws.wait_closed()

    async with scripted(handler, process_request=gate) as url, asyncio.timeout(15):
        if role == "viewer":
            async with ViewerClient(url, "s1", codec="q16", backoff=FAST) as viewer:
                numbers = []
                async for update in viewer:
                    numbers.append(update.number)
                    if len(numbers) == 2:
                        break
            assert numbers == [1, 3]
        else:
            async with SourceClient(url, "s1", backoff=FAST) as source:
                await asyncio.sleep(0.2)  # the server's 1001 arrives
                number = 0
                while len(attempts) < 3:
                    number += 1
                    await source.send(FapFrame.from_mapping({3: 100.0}, number=number))
                    await asyncio.sleep(0.05)
    assert len(attempts) == 3
    assert attempts[2] - attempts[1] >= 0.95


async def test_a_refusal_stays_a_refusal_when_the_server_never_finishes_the_close() -> None:
    # A server (or a proxy) that sends its `error` and then ignores the client's close frame:
    # the close used to run inside the handshake's timeout, which fired first, so "bad token"
    # came out as "no reply to hello" and was retried as if the server were slow.
    async def silent_after_error(
        reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        request = await reader.readuntil(b"\r\n\r\n")
        key = next(
            line.split(b":", 1)[1].strip()
            for line in request.split(b"\r\n")
            if line.lower().startswith(b"sec-websocket-key:")
        )
        accept = base64.b64encode(hashlib.sha1(key + WS_GUID).digest())
        writer.write(
            b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Accept: " + accept + b"\r\n"
            b"Sec-WebSocket-Protocol: " + SUBPROTOCOL.encode() + b"\r\n\r\n"
        )
        body = encode(ErrorMessage(1008, "bad token"))
        writer.write(bytes([0x82, len(body)]) + body)  # one unmasked binary frame (< 126 B)
        await writer.drain()
        with contextlib.suppress(ConnectionError):
            while await reader.read(1024):  # the client's hello and close frame: ignored
                pass
        writer.close()

    server = await asyncio.start_server(silent_after_error, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        started = time.monotonic()
        with pytest.raises(ServerRefused, match="bad token") as refused:
            await open_link(
                f"ws://127.0.0.1:{port}/ws/source", SourceHello("s1", 30.0), open_timeout=0.5
            )
        assert refused.value.close_code == 1008
        assert time.monotonic() - started < CLOSE_TIMEOUT + 2.0
    finally:
        server.close()
        await server.wait_closed()


async def test_a_server_that_accepts_then_closes_sees_the_back_off_grow() -> None:
    # A full server sends mesh_info, then 1013 and closes. The viewer used to count that as
    # a working connection and retry at the first delay forever (~60 connections in 5 s).
    policy = BackoffPolicy(initial=0.01, maximum=1.0, factor=2.0, jitter=0.0, max_attempts=6)
    connections = 0

    async def handler(ws: ServerConnection) -> None:
        nonlocal connections
        connections += 1
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, ViewerHello)
        await ws.send(encode(MeshInfo("m", V, hello.codec, STEP, 1.0)))
        await ws.send(encode(ErrorMessage(1013, "the server already runs 1 sessions")))
        await ws.close(1013, "try again later")

    started = time.monotonic()
    async with scripted(handler) as url:
        viewer = ViewerClient(url, "s1", codec="q16", backoff=policy)

        async def watch() -> None:
            async with asyncio.timeout(10), viewer:
                async for _ in viewer:
                    pass

        with pytest.raises(ConnectError, match="gave up after 6 reconnect attempts"):
            await watch()
    assert connections == 7  # the first, then one per delay: 0.01, 0.02, ... 0.32 s
    assert time.monotonic() - started >= 0.6


async def test_wrong_subprotocol_is_a_clear_connect_error() -> None:
    async def handler(ws: ServerConnection) -> None:
        await ws.recv()

    async with scripted(handler, subprotocol=None) as url:
        with pytest.raises(ServerRefused, match=r"facecast\.v1"):
            async with SourceClient(url, "s1"):
                pass


async def test_nothing_listening_is_a_connect_error() -> None:
    async with scripted(lambda ws: ws.wait_closed()) as url:
        pass  # the server is closed again: its port refuses connections now
    with pytest.raises(ConnectError, match="cannot connect") as info:
        async with ViewerClient(url, "s1"):
            pass
    assert not isinstance(info.value, ServerRefused)


async def test_viewer_counts_gaps_decodes_and_reconnects() -> None:
    deltas = np.arange(V * 3, dtype=np.float32).reshape(V, 3) * 1e-3
    # Frame numbers sent on the first and second connection; the second starts, as a server
    # does, with the session's held pose: frame 6 again, already seen.
    plans = [[1, 2, 5, 6], [6, 7, 8]]

    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, ViewerHello)
        await ws.send(encode(MeshInfo("m", V, hello.codec, STEP, 1.0)))
        plan = plans.pop(0) if plans else []
        for n in plan:
            payload = encode_deltas(hello.codec, deltas * n, STEP)
            await ws.send(encode(DeltaFrame(n, time.time(), time.time(), hello.codec, payload)))
        if plans:
            await ws.close(1001, "restarting")
        else:
            await ws.wait_closed()

    async with scripted(handler) as url, ViewerClient(url, "s1", codec="q16", backoff=FAST) as v:
        got = []
        async for update in v:
            got.append(update)
            if update.number == 8:
                break
        counters = v.counters
    assert [u.number for u in got] == [1, 2, 5, 6, 7, 8]  # the held pose 6 not twice
    assert counters.received == 6
    assert counters.gaps == 2  # 3 and 4
    assert counters.reconnects == 1
    assert counters.latency_count == 5  # every frame but the first connection's first
    assert counters.latency_mean is not None
    assert 0 <= counters.latency_mean <= counters.latency_max < 5
    for u in got:
        assert u.deltas is not None
        assert u.deltas.shape == (V, 3)
        assert u.deltas.dtype == np.float32
        np.testing.assert_allclose(u.deltas, deltas * u.number, atol=STEP / 2 + 1e-7)
        if u.number == 1:
            assert u.latency is None
            continue
        assert u.latency is not None
        assert 0 <= u.latency < 5


async def test_viewer_counts_no_gap_across_a_source_change() -> None:
    # The page's source (frames 40..42) releases control and the demo (frames 2611..) resumes:
    # the server says so with a status, and the demo's numbering is not 2568 drops.
    async def handler(ws: ServerConnection) -> None:
        hello = decode(await ws.recv())  # type: ignore[arg-type]
        assert isinstance(hello, ViewerHello)
        await ws.send(encode(MeshInfo("m", V, hello.codec, STEP, 1.0)))
        payload = encode_deltas(hello.codec, np.zeros((V, 3), np.float32), STEP)
        for n in (40, 42):
            await ws.send(encode(DeltaFrame(n, time.time(), time.time(), hello.codec, payload)))
        await ws.send(encode(Status(True, 30.0, message="source connected")))
        for n in (2611, 2612, 2614):
            await ws.send(encode(DeltaFrame(n, time.time(), time.time(), hello.codec, payload)))
        await ws.wait_closed()

    async with scripted(handler) as url, ViewerClient(url, "s1", codec="q16") as viewer:
        async for update in viewer:
            if update.number == 2614:
                break
        counters = viewer.counters
    assert counters.received == 5
    assert counters.gaps == 2, "41 and 2613: one missing frame in each source's numbering"


async def test_viewer_policy_close_raises_instead_of_retrying() -> None:
    async def handler(ws: ServerConnection) -> None:
        await ws.recv()
        await ws.send(encode(MeshInfo("m", V, Codec.F32, STEP, 1.0)))
        await ws.close(1008, "viewer token revoked")

    async with scripted(handler) as url, ViewerClient(url, "s1", codec="f32", backoff=FAST) as v:
        with pytest.raises(ServerRefused, match="revoked") as info:
            async for _ in v:
                pass
    assert info.value.close_code == 1008
