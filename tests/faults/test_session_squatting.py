"""Viewers need no credentials by default, so anyone can open viewers on made-up session names.
255 of them (the demo makes 256, the default ``max_sessions``) must not lock out a new source,
and 5 well-behaved viewers keep >= 29.5 fps with no wait over 100 ms while they sit there."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from typing import Any

import pytest

from protocol.messages import Codec, MeshInfo, SourceHello, ViewerHello, Welcome
from protocol.wire import encode
from tests.support.faults import MAX_GAP_MS, Probe, Spawn, alive, assert_fps
from tests.support.live_server import ServerProcess, recv_until, ws_connect

SQUATTERS = 255
ATTACKER = "127.0.0.2"


async def _squatter(server: ServerProcess, n: int, stack: contextlib.AsyncExitStack) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind((ATTACKER, 0))
    sock.setblocking(False)
    await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", server.port))
    ws: Any = await stack.enter_async_context(ws_connect(f"{server.ws}/ws/viewer", sock=sock))
    await ws.send(encode(ViewerHello(f"made-up-{n}", None, Codec.Q16Z)))
    await recv_until(ws, MeshInfo)


@pytest.mark.timeout(120)
async def test_viewers_squatting_made_up_sessions_never_lock_out_a_source(spawn: Spawn) -> None:
    server = spawn()
    probe = Probe(server, "probe-squat", viewers=5, seconds=10.0).start()
    try:
        async with contextlib.AsyncExitStack() as stack:
            for n in range(SQUATTERS):
                await _squatter(server, n, stack)
            async with ws_connect(f"{server.ws}/ws/source") as source:
                await source.send(encode(SourceHello("a-new-live-session", 30.0)))
                welcome = await recv_until(source, Welcome)
            result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(f"\nsquatting: {SQUATTERS} viewer-only sessions, a new source welcomed; probe min fps "
          f"{result['min_fps']}, longest wait {result['max_gap_ms']} ms")  # fmt: skip
    assert welcome.session == "a-new-live-session"
    assert_fps(result, max_gap_ms=MAX_GAP_MS)
    assert alive(server)
