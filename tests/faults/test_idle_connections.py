"""Sockets that never finish their request: one address may keep at most
``max_connections_per_host`` of them, each for at most ``handshake_timeout``; the rest are
closed at the accept. Meanwhile ``/healthz`` and new viewers from another address get in, and
5 well-behaved viewers keep >= 29.5 fps with no wait over 100 ms between frames.

CI form: 3,000 half-sent requests. Long form (FACECAST_SLOW=1): 20,000 idle sockets in two
rounds, the descriptor limit of this machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import selectors
import socket
import time

import httpx
import pytest

from protocol.messages import Codec, MeshInfo
from tests.support.faults import (
    MAX_GAP_MS,
    SLOW,
    Probe,
    Spawn,
    alive,
    assert_fps,
    long_form,
    scale,
)
from tests.support.live_server import ServerProcess, viewer

ATTACKER = "127.0.0.2"
"""Another loopback address: the attack's sockets, told apart from the probe's (127.0.0.1)."""
PER_HOST = 256
HANDSHAKE = 2.0


def _open(port: int, count: int, payload: bytes) -> list[socket.socket]:
    """``count`` connections from :data:`ATTACKER`, each having sent ``payload`` (a request
    that never ends, or nothing)."""
    socks = []
    for _ in range(count):
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.bind((ATTACKER, 0))
        sock.settimeout(5.0)
        try:
            sock.connect(("127.0.0.1", port))
            if payload:
                sock.sendall(payload)
        except OSError:
            sock.close()
            continue
        sock.setblocking(False)
        socks.append(sock)
    return socks


def _still_open(socks: list[socket.socket], wait: float = 0.5) -> int:
    """How many of ``socks`` the server has not closed (a closed one reads as EOF or reset)."""
    selector = selectors.DefaultSelector()
    for sock in socks:
        selector.register(sock, selectors.EVENT_READ, sock)
    closed: set[socket.socket] = set()
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        for key, _ in selector.select(timeout=0.05):
            peer: socket.socket = key.data
            with contextlib.suppress(BlockingIOError):
                try:
                    data = peer.recv(1024)
                except ConnectionResetError:
                    data = b""
                if not data:
                    closed.add(peer)
                    selector.unregister(peer)
    selector.close()
    return len(socks) - len(closed)


async def _attack(server: ServerProcess, count: int, payload: bytes) -> dict[str, float]:
    socks = await asyncio.to_thread(_open, server.port, count, payload)
    try:
        held = await asyncio.to_thread(_still_open, socks)
        health = await asyncio.to_thread(httpx.get, f"{server.base}/healthz", timeout=5)
        async with viewer(server, "newcomer", Codec.Q16Z) as (_, info):
            assert isinstance(info, MeshInfo)
        await asyncio.sleep(HANDSHAKE + 1.0)
        after = await asyncio.to_thread(_still_open, socks)
        return {"opened": len(socks), "held": held, "health": health.status_code, "after": after}
    finally:
        for sock in socks:
            sock.close()


@pytest.mark.timeout(180)
@pytest.mark.parametrize(
    ("payload", "count"),
    [
        (b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n", 3000),
        pytest.param(b"", 20_000, marks=long_form),
    ],
    ids=["half-sent requests", "idle sockets"],
)
async def test_unfinished_connections_are_capped_per_address_and_timed_out(
    spawn: Spawn, payload: bytes, count: int
) -> None:
    server = spawn(
        env={
            "FACECAST_HANDSHAKE_TIMEOUT": str(HANDSHAKE),
            "FACECAST_MAX_CONNECTIONS_PER_HOST": str(PER_HOST),
        }
    )
    probe = Probe(server, "probe-idle", viewers=5, seconds=scale(10.0, 20.0)).start()
    try:
        await asyncio.sleep(1.0)
        rounds = 2 if SLOW else 1  # the long form opens its 20,000 in two rounds of 10,000
        outcomes = [await _attack(server, count // rounds, payload) for _ in range(rounds)]
        result = await asyncio.to_thread(probe.result)
    finally:
        probe.kill()
    print(f"\nidle connections: {outcomes}; probe min fps {result['min_fps']}, longest wait "
          f"{result['max_gap_ms']} ms")  # fmt: skip
    for outcome in outcomes:
        assert outcome["opened"] > PER_HOST
        assert outcome["held"] <= PER_HOST, "one address held more than its cap"
        assert outcome["health"] == 200
        assert outcome["after"] == 0, "a connection outlived the handshake timeout"
    assert_fps(result, max_gap_ms=MAX_GAP_MS)
    assert alive(server)
