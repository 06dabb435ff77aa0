"""Bounds on what one WebSocket peer can make the event loop do, below the application.

A peer's bytes are parsed in the protocol's ``data_received``, in one go, before the loop runs
anything else. Unbounded, a flood of tiny frames froze every session: 2.4 M empty pings in 8 s
blocked the loop for 6.6 s in one stretch (each ping is parsed and answered with a pong write),
so the hello timeout of that very connection never fired. :class:`ReadGuards` (a mixin for
uvicorn's websockets-sansio protocol) bounds it three ways:

* **a read budget**: at most :data:`READ_BUDGET` bytes are parsed per loop turn; the rest waits
  (reading paused) for the next turn, so other connections and timers run in between;
* **a control-frame rate**: pings and pongs beyond :data:`CONTROL_RATE` per second (bursts of
  :data:`CONTROL_BURST`) close the connection with 1008; a client has no use for more (the
  server pings every 20 s);
* **fragment bounds**: a message still incomplete after :data:`MAX_FRAGMENTS` fragments is
  closed with 1009, after :data:`FRAGMENT_SECONDS` with 1008 (an endless message of empty
  continuation frames never grows, so the size limit alone never stops it).

PROTOCOL.md §5 lists these closes; like the WebSocket layer's other closes they come without
an ``error`` message (the application never saw the frames).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

log = logging.getLogger(__name__)

READ_BUDGET = 8192
"""Bytes of one connection parsed per loop turn (a source frame is ~300 bytes: 27 of them)."""

CONTROL_RATE = 20.0
"""Pings and pongs a peer may send per second, sustained."""

CONTROL_BURST = 60.0
"""Pings and pongs a peer may send at once."""

MAX_FRAGMENTS = 64
"""Fragments one message may have."""

FRAGMENT_SECONDS = 5.0
"""Seconds a fragmented message may take to complete."""


class ReadGuards:
    """Mixin for the WebSocket protocol (see the module doc). The protocol calls
    :meth:`parse_bounded` from ``data_received`` with its own parsing function, and
    :meth:`control_frame` / :meth:`fragment` from its frame handlers."""

    loop: asyncio.AbstractEventLoop
    transport: asyncio.Transport
    read_paused: bool
    conn: Any
    queue: asyncio.Queue[Any]
    close_sent: bool

    _pending: bytes | None = None
    _pending_at: int = 0
    _budget_paused: bool = False
    _refused: bool = False
    _control_tokens: float = CONTROL_BURST
    _control_at: float = 0.0
    _fragments: int = 0
    _fragment_timer: asyncio.TimerHandle | None = None

    def parse_bounded(self, data: bytes) -> None:
        """Parse ``data`` at most :data:`READ_BUDGET` bytes per loop turn, in order."""
        if self._refused:
            return
        if self._pending is not None:  # still working through earlier bytes: keep the order
            self._pending = self._pending[self._pending_at :] + data
            self._pending_at = 0
            return
        if len(data) <= READ_BUDGET:
            self.parse_now(data)
            return
        self._pending, self._pending_at = data, 0
        if not self._budget_paused:
            self._budget_paused = True
            self.transport.pause_reading()
        self._next_chunk()

    def _next_chunk(self) -> None:
        pending = self._pending
        if pending is None or self._refused or self.transport.is_closing():
            self._pending = None
            return
        at = self._pending_at
        chunk = pending[at : at + READ_BUDGET]
        self._pending_at = at + len(chunk)
        if self._pending_at >= len(pending):
            self._pending = None
        self.parse_now(chunk)
        if self._pending is not None:
            self.loop.call_soon(self._next_chunk)
        elif self._budget_paused:
            self._budget_paused = False
            if not self.read_paused and not self.transport.is_closing():
                self.transport.resume_reading()  # unless the app's own backlog paused it

    def parse_now(self, data: bytes) -> None:
        """The protocol's own parsing of ``data`` (implemented by the protocol class)."""
        raise NotImplementedError

    # -- frames -----------------------------------------------------------------------------
    def control_frame(self) -> bool:
        """Count one ping or pong; False (and the connection closed, 1008) past the rate."""
        if self._refused:
            return False
        now = self.loop.time()
        if self._control_at:
            elapsed = now - self._control_at
            self._control_tokens = min(CONTROL_BURST, self._control_tokens + elapsed * CONTROL_RATE)
        self._control_at = now
        if self._control_tokens >= 1.0:
            self._control_tokens -= 1.0
            return True
        self.refuse(1008, f"more than {CONTROL_RATE:g} pings and pongs a second")
        return False

    def fragment(self, first: bool, fin: bool) -> bool:
        """Count one data frame of a message; False (and the connection closed) when a
        fragmented message passes its bounds."""
        if self._refused:
            return False
        if first:
            self._fragments = 1
            self._stop_fragment_timer()
            if not fin:
                self._fragment_timer = self.loop.call_later(FRAGMENT_SECONDS, self._too_slow)
            return True
        self._fragments += 1
        if self._fragments > MAX_FRAGMENTS:
            self.refuse(1009, f"a message in more than {MAX_FRAGMENTS} fragments")
            return False
        if fin:
            self._stop_fragment_timer()
        return True

    def _too_slow(self) -> None:
        self._fragment_timer = None
        self.refuse(1008, f"a fragmented message not complete within {FRAGMENT_SECONDS:g} s")

    def _stop_fragment_timer(self) -> None:
        if self._fragment_timer is not None:
            self._fragment_timer.cancel()
            self._fragment_timer = None

    def refuse(self, code: int, reason: str) -> None:
        """Close the connection now with ``code``: a close frame, then the transport; the app
        sees the disconnect with that code. What the peer still sends is dropped unparsed."""
        if self._refused:
            return
        self._refused = True
        self._pending = None
        self._stop_fragment_timer()
        log.warning("websocket peer closed code=%d reason=%s", code, reason)
        transport = self.transport
        if not self.close_sent and not transport.is_closing():
            try:
                self.conn.send_close(code, reason)
                transport.write(b"".join(self.conn.data_to_send()))
            except Exception:  # the connection may already be past sending
                log.debug("close frame not sent", exc_info=True)
        self.close_sent = True
        self.queue.put_nowait({"type": "websocket.disconnect", "code": code, "reason": reason})
        transport.close()
