"""A direct source's WebSocket frames: the server's fast path and the full parser agree.

Whole single-frame binary messages are unmasked by facecast's own protocol class
(``server/web/uvicorn_ws.py``); everything else must still reach websockets' parser from the right
byte on. Written by hand over a plain socket, so every framing case a client library never
produces on its own (several frames per write, frames split across writes, fragments, control
frames in between, bad masks, oversize) is exercised against the real server.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time

from protocol.compact_operator import CompactOperator
from protocol.frame import FapFrame
from protocol.messages import Bye, FapMessage, SourceHello
from protocol.wire import encode
from tests.support.faults import raw_ws, read_close_code, ws_frame
from tests.support.live_server import ServerProcess, frame, recv_until, viewer

PING, CONT, BINARY = 0x9, 0x0, 0x2

_pause = threading.Event().wait  # a plain sleep for the sending thread (never set)


def _hello(sock: socket.socket, session: str) -> None:
    sock.sendall(ws_frame(encode(SourceHello(session, 60.0))))
    sock.settimeout(5)
    data = b""
    while b"welcome" not in data:  # the welcome is a small unmasked binary frame
        chunk = sock.recv(4096)
        assert chunk, "no welcome"
        data += chunk


def _fap(n: int, wide: bool = False) -> bytes:
    """Frame ``n``; ``wide`` adds FAPs past 125 bytes (the 16-bit length form)."""
    if not wide:
        return encode(FapMessage(frame(n)))
    values = {3: float(10 + n), 31: 50.0, **{k: 1.5 + k for k in range(4, 30)}}
    return encode(FapMessage(FapFrame.from_mapping(values, number=n, timestamp=time.time())))


def _masked(payload: bytes, key: bytes) -> bytes:
    """A client binary frame with the mask ``key`` (7- or 16-bit length)."""
    n = len(payload)
    head = bytes([0x82, 0x80 | n]) if n < 126 else bytes([0x82, 0xFE]) + n.to_bytes(2, "big")
    return head + key + bytes(b ^ key[i % 4] for i, b in enumerate(payload))


def _lookalikes(first: int, second: int) -> list[tuple[bytes, int]]:
    """Frames ``first`` and ``second`` cut where the next read begins with bytes that look like
    a frame head (0x82 0x8a): right after the head, and right after the mask."""
    a, b = _fap(first), _fap(second, wide=True)
    after_head = _masked(a, b"\x82\x8a\x01\x02")  # the mask itself looks like a head
    key = bytes([b[0] ^ 0x82, b[1] ^ 0x8A, 3, 4])  # the masked payload looks like a head
    after_mask = _masked(b, key)
    return [(after_head, 2), (after_mask, 8)]


def _send_patterns(port: int, session: str) -> list[int]:
    """Frames 1..N in every framing a client may use; returns the numbers sent."""
    with raw_ws(port, "/ws/source") as (sock, head):
        assert b" 101 " in head
        _hello(sock, session)
        sent: list[int] = []

        def f(n: int, wide: bool = False) -> bytes:
            sent.append(n)
            return ws_frame(_fap(n, wide))

        sock.sendall(f(1) + f(2) + f(3, wide=True))  # three whole frames in one write
        _pause(0.05)
        split = f(4, wide=True) + f(5)
        for cut in (3, 6, 140):  # inside a head, inside a mask, inside a payload
            sock.sendall(split[:cut])
            _pause(0.02)
            split = split[cut:]
        sock.sendall(split)
        _pause(0.05)
        payload = _fap(6)
        sent.append(6)
        fragments = ws_frame(payload[:10], BINARY, fin=False) + ws_frame(payload[10:], CONT)
        sock.sendall(fragments + f(7))  # a fragmented message, then a whole one
        _pause(0.05)
        sock.sendall(f(8) + ws_frame(b"hi", PING) + f(9))  # a control frame in between
        _pause(0.05)
        sock.sendall(f(10))  # after the parser had work again, back on the fast path
        _pause(0.05)
        for data, cut in _lookalikes(11, 12):  # a read that ends on a frame's head or mask
            sent.append(11 + len(sent) - 10)
            sock.sendall(data[:cut])
            _pause(0.05)
            sock.sendall(data[cut:])
            _pause(0.05)
        sock.sendall(f(13))
        _pause(0.2)
        sock.sendall(ws_frame(encode(Bye())))
        _pause(0.1)
        return sent


async def test_every_framing_reaches_viewers_once_and_in_order(dev_server: ServerProcess) -> None:
    session = "parse-framings"
    async with viewer(dev_server, session, compact=True) as (ws, _):
        # A viewer still taking its operator is busy: a burst would rightly replace frames
        # in its one-frame mailbox. Idle, it is written every frame of a burst.
        await recv_until(ws, CompactOperator)
        sender = asyncio.create_task(asyncio.to_thread(_send_patterns, dev_server.port, session))
        got: list[int] = []
        deadline = time.monotonic() + 10
        while len(got) < 13 and time.monotonic() < deadline - 0.5:
            try:
                msg = await recv_until(ws, FapMessage, seconds=deadline - time.monotonic())
            except TimeoutError:
                break
            got.append(msg.frame.number)
        sent = await sender
    assert got == sent == list(range(1, 14)), (got, sent)


def _close_after_good_frames(port: int, session: str, bad: bytes) -> tuple[int | None, int]:
    with raw_ws(port, "/ws/source") as (sock, _):
        _hello(sock, session)
        sock.sendall(ws_frame(_fap(1)) + ws_frame(_fap(2)) + bad)
        return read_close_code(sock), 2


def test_an_unmasked_frame_after_good_ones_is_a_protocol_error(dev_server: ServerProcess) -> None:
    code, _ = _close_after_good_frames(
        dev_server.port, "parse-unmasked", ws_frame(_fap(3), mask=False)
    )
    assert code == 1002


def test_a_frame_over_the_size_limit_is_refused_with_1009(dev_server: ServerProcess) -> None:
    # only the head of a 2 MiB frame: its length field alone must be refused (sending all of
    # it would race the server's close)
    huge = ws_frame(b"\x80" + b"x" * (2 * 1024 * 1024))[:4096]
    code, _ = _close_after_good_frames(dev_server.port, "parse-huge", huge)
    assert code == 1009


def test_reserved_bits_are_a_protocol_error(dev_server: ServerProcess) -> None:
    good = ws_frame(_fap(3))
    rsv = bytes([good[0] | 0x40]) + good[1:]  # RSV1 without a negotiated extension
    code, _ = _close_after_good_frames(dev_server.port, "parse-rsv", rsv)
    assert code == 1002
