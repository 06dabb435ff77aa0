"""Floods below the application: pings before the hello, unsolicited pongs after it, and an
endless fragmented message. One client without credentials must not stop everyone: it is
closed (1008 / 1009) within a second, and 5 well-behaved viewers keep >= 29.5 fps with no wait
over 100 ms between frames while it tries.

Each flood is as fast as one socket can send (hundreds of thousands of frames a second); the
server parses a bounded amount per loop turn (server/web/ws_guards.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from collections.abc import Callable

import pytest

from protocol.messages import Codec, ViewerHello
from protocol.wire import encode
from tests.support.faults import (
    MAX_GAP_MS,
    Probe,
    alive,
    assert_fps,
    raw_ws,
    read_close_code,
    ws_frame,
)
from tests.support.live_server import ServerProcess

PING, PONG, CONT, BINARY = 0x9, 0xA, 0x0, 0x2
FLOOD_SECONDS = 4.0


def _blast(sock: socket.socket, burst: bytes, seconds: float, sent: list[int]) -> None:
    """Send ``burst`` again and again for ``seconds`` or until the server closes the socket."""
    deadline = time.monotonic() + seconds
    sock.settimeout(1.0)
    with contextlib.suppress(OSError):
        while time.monotonic() < deadline:
            sock.sendall(burst)
            sent[0] += len(burst)


def _flood(
    server: ServerProcess, prepare: Callable[[socket.socket], bytes], frames: bytes
) -> tuple[int | None, float, int]:
    """Open a raw viewer connection, ``prepare`` it, then send ``frames`` in a loop; returns the
    close code the server sent, how long until it came, and the bytes the flood got out."""
    with raw_ws(server.port, "/ws/viewer") as (sock, head):
        assert b" 101 " in head.split(b"\r\n", 1)[0], head[:80]
        rest = prepare(sock)
        sent = [0]
        started = time.monotonic()
        blaster = threading.Thread(target=_blast, args=(sock, frames, FLOOD_SECONDS, sent))
        blaster.start()
        code = read_close_code(sock, rest, timeout=FLOOD_SECONDS + 5)
        took = time.monotonic() - started
        blaster.join(FLOOD_SECONDS + 5)
    return code, took, sent[0]


def _no_hello(sock: socket.socket) -> bytes:
    return b""


def _hello(sock: socket.socket) -> bytes:
    sock.sendall(ws_frame(encode(ViewerHello("flooded", None, Codec.Q16Z))))
    return b""


def _fragment_start(sock: socket.socket) -> bytes:
    sock.sendall(ws_frame(b"\x81", BINARY, fin=False))  # a message that never ends
    return b""


FLOODS = {
    "pings before hello": (_no_hello, ws_frame(b"", PING) * 20_000, 1008),
    "pongs after hello": (_hello, ws_frame(b"", PONG) * 20_000, 1008),
    "endless fragments": (_fragment_start, ws_frame(b"", CONT, fin=False) * 20_000, 1009),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", list(FLOODS))
async def test_a_control_flood_is_closed_and_the_other_viewers_keep_their_frames(
    hard_server: ServerProcess, kind: str
) -> None:
    prepare, frames, want = FLOODS[kind]
    probe = Probe(hard_server, f"probe-{kind.split()[0]}", viewers=5, seconds=8.0).start()
    try:
        await asyncio.sleep(1.5)
        code, took, sent = await asyncio.to_thread(_flood, hard_server, prepare, frames)
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(
        f"\n{kind}: closed {code} after {took:.2f} s ({sent / 1e6:.1f} MB sent); probe min fps "
        f"{result['min_fps']}, longest wait {result['max_gap_ms']} ms"
    )
    assert code == want
    assert took < 2.0, "the flood was not stopped at once"
    assert_fps(result, max_gap_ms=MAX_GAP_MS)
    assert alive(hard_server)
