"""The TCP-level guards: a request head is due within the handshake timeout of the accept,
and of the end of the previous response on a keep-alive connection too."""

from __future__ import annotations

import asyncio
import socket

from server.web.http_guards import PendingLimits
from tests.support.live_server import ServerProcess


def _wait_closed(sock: socket.socket, seconds: float) -> bool:
    sock.settimeout(seconds)
    try:
        while sock.recv(4096):
            pass
    except TimeoutError:
        return False
    return True


async def test_a_slow_head_on_a_keep_alive_connection_is_closed() -> None:
    server = ServerProcess([], env={"FACECAST_HANDSHAKE_TIMEOUT": "1.0"}).start()
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
            sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert sock.recv(4096).startswith(b"HTTP/1.1 200")
            sock.sendall(b"GET /healthz HTTP/1.1\r\n")  # the next head, never finished
            closed = await asyncio.to_thread(_wait_closed, sock, 4.0)
        assert closed, "a keep-alive request head trickled in without a deadline"
    finally:
        server.stop()


def test_pending_connections_are_capped_per_address_and_in_all() -> None:
    limits = PendingLimits(per_host=2, max_connections=10, handshake_timeout=1.0)
    assert limits.acquire("a", 0)
    assert limits.acquire("a", 1)
    assert not limits.acquire("a", 2)  # the address's cap
    assert limits.acquire("b", 2)  # another address still gets in
    assert not limits.acquire("c", 11)  # past the descriptor budget: nobody
    limits.release("a")
    assert limits.acquire("a", 3)
