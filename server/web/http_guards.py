"""Bounds on TCP connections from the accept on, before any request is read.

uvicorn keeps a socket that never completes its request for as long as the peer likes, and
counts nothing per address: 2,000 half-sent requests were held for a minute, and two clients
with 10,200 idle sockets each took the server to its descriptor limit, after which
``/healthz`` and new viewers were refused. :class:`GuardedH11Protocol` adds:

* **a per-address cap** on connections that have not yet sent a whole request head
  (``max_connections_per_host``, the same figure the WebSocket endpoints apply to open
  connections; 0 turns both off, as behind a proxy every peer has the proxy's address);
* **a handshake timeout**: a request head not complete within ``handshake_timeout`` seconds of
  the accept closes the connection (a WebSocket then has its ``hello_timeout`` after the
  upgrade);
* **a descriptor budget**: the server raises its soft descriptor limit to the hard one at
  start-up and accepts at most that many connections minus :data:`FD_RESERVE`, which stay for
  its own files, pipes and child processes; past it a new connection is closed at once.

Refused connections are closed without a word: nothing has been read, so nothing can be
answered.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

FD_RESERVE = 256
"""Descriptors never used for connections: files, pipes, child processes, the listener."""


def raise_descriptor_limit() -> int:
    """Raise the soft ``RLIMIT_NOFILE`` to the hard limit; the connections to accept at most."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY:
        hard = max(soft, 1 << 20)
    if soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError) as exc:
            log.warning("cannot raise the descriptor limit from %d to %d: %s", soft, hard, exc)
    return max(16, soft - FD_RESERVE)


class PendingLimits:
    """Connections per peer address that have not completed a request head yet, and the
    total number of connections this server may hold."""

    def __init__(self, per_host: int, max_connections: int, handshake_timeout: float) -> None:
        self.per_host = per_host
        self.max_connections = max_connections
        self.handshake_timeout = handshake_timeout
        self._pending: dict[str, int] = {}
        self.refused = 0

    def acquire(self, host: str, open_connections: int) -> bool:
        if open_connections > self.max_connections:
            self.refused += 1
            return False
        count = self._pending.get(host, 0)
        if self.per_host and count >= self.per_host:
            self.refused += 1
            return False
        self._pending[host] = count + 1
        return True

    def release(self, host: str) -> None:
        count = self._pending.get(host, 0) - 1
        if count > 0:
            self._pending[host] = count
        else:
            self._pending.pop(host, None)

    def pending(self, host: str) -> int:
        return self._pending.get(host, 0)


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with the bounds of the module doc; ``limits`` is set on a
    subclass per server (:func:`guarded_protocol`)."""

    limits: PendingLimits

    _pending_host: str | None = None
    _handshake_timer: asyncio.TimerHandle | None = None
    _started_cycle: Any = None
    """The request cycle in place when the current handshake timer was armed."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        host = self.client[0] if self.client else "?"
        if not self.limits.acquire(host, len(self.connections)):
            if self.limits.refused % 1000 == 1:
                log.warning(
                    "refusing connections peer=%s pending=%d open=%d (refused so far: %d)",
                    host,
                    self.limits.pending(host),
                    len(self.connections),
                    self.limits.refused,
                )
            transport.abort()
            return
        self._pending_host = host
        self._handshake_timer = self.loop.call_later(
            self.limits.handshake_timeout, self._handshake_expired
        )

    def _request_started(self) -> None:
        """The request head is in: the connection is no longer pending."""
        if self._handshake_timer is not None:
            self._handshake_timer.cancel()
            self._handshake_timer = None
        if self._pending_host is not None:
            self.limits.release(self._pending_host)
            self._pending_host = None

    def _handshake_expired(self) -> None:
        self._handshake_timer = None
        if not self.transport.is_closing():
            log.info("closed peer=%s reason=no-request-within-handshake-timeout", self.client)
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        cycle = self.cycle
        if self._handshake_timer is None and (cycle is None or cycle.response_complete):
            # A keep-alive connection starting its next request: that head is due in time too.
            self._started_cycle = cycle
            self._handshake_timer = self.loop.call_later(
                self.limits.handshake_timeout, self._handshake_expired
            )
        super().data_received(data)

    def handle_events(self) -> None:
        super().handle_events()
        started = self.cycle is not None and self.cycle is not self._started_cycle
        if started or self.transport.is_closing():
            self._request_started()

    def handle_websocket_upgrade(self, event: Any) -> None:
        self._request_started()
        super().handle_websocket_upgrade(event)

    def connection_lost(self, exc: Exception | None) -> None:
        self._request_started()
        super().connection_lost(exc)


def guarded_protocol(limits: PendingLimits) -> type[GuardedH11Protocol]:
    """A :class:`GuardedH11Protocol` class bound to ``limits`` (one per server)."""
    return type("FacecastHTTPProtocol", (GuardedH11Protocol,), {"limits": limits})
