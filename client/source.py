"""Asyncio FAP source: connects to ``/ws/source``, says hello, sends frames, reconnects on loss.

Example::

    async with SourceClient("ws://127.0.0.1:8765", "demo2", fps=30) as source:
        pacer = Pacer(30)
        for i in range(300):
            await pacer.tick()
            await source.send(FapFrame.from_mapping({3: 600.0}, number=i))

Frames are stamped with ``time.time()`` (Unix seconds) when they carry no Unix timestamp, so a
viewer on the same machine measures source → viewer latency as ``time.time() - source_time``;
across machines that figure includes the clock offset between them.

Failures and reconnects follow the rules of :mod:`client.connection` (refusals are never
retried; a lost connection is, with back-off). A frame that finds the connection dead is
dropped (counted in ``dropped``), since a live stream has no use for stale frames; when the
server had already closed the connection (idle timeout) and the reconnect is quick
(:data:`STALE_FRAME_SECONDS`), the frame goes out on the new one.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass

from websockets.exceptions import ConnectionClosed

from client.backoff import BackoffPolicy
from client.connection import Link, ReconnectingClient, closed_error, open_link
from client.endpoints import endpoint_url
from client.errors import ConnectError, ServerRefused
from protocol.frame import FapFrame
from protocol.messages import ErrorMessage, FapMessage, SourceHello, Status, Welcome

log = logging.getLogger(__name__)

STALE_FRAME_SECONDS = 0.5
"""A frame whose send had to wait longer than this for a reconnect is stale: dropped."""

RELATIVE_TIME_LIMIT = 1e9
"""Timestamps below this (before September 2001 as Unix time) are stream-relative (a ``.fap``
file's ``index / fps``): the client replaces them with the send time so viewers can measure
latency."""


@dataclass(slots=True)
class SourceCounters:
    """Counters of one :class:`SourceClient` (monotonic over its life)."""

    sent: int = 0
    dropped: int = 0
    reconnects: int = 0
    bytes_sent: int = 0


class SourceClient(ReconnectingClient):
    """A FAP source for one session. Use as ``async with SourceClient(...) as source``.

    Args:
        url: server base (``ws://127.0.0.1:8765``) or the ``/ws/source`` endpoint.
        session: session id to animate.
        token: source token, when the server requires one (loopback needs none in dev mode).
        fps: the rate announced in ``hello`` (the server may rate-limit above it).
        reconnect: retry lost connections with back-off (False: raise ConnectError on loss).
        backoff: the back-off policy for reconnects.
    """

    counters: SourceCounters

    def __init__(
        self,
        url: str,
        session: str,
        token: str | None = None,
        fps: float = 30.0,
        *,
        reconnect: bool = True,
        backoff: BackoffPolicy | None = None,
    ) -> None:
        super().__init__(endpoint_url(url, "source"), reconnect=reconnect, backoff=backoff)
        self.session = session
        self.token = token
        self.fps = float(fps)
        self.hello = SourceHello(session, self.fps, token)  # validates session/fps/token now
        self.counters = SourceCounters()
        self.welcome: Welcome | None = None
        self.status: Status | None = None
        self.last_error: ErrorMessage | None = None
        self._reader: asyncio.Task[None] | None = None
        self._number = 0

    @property
    def connected(self) -> bool:
        return self._link is not None

    async def connect(self) -> None:
        """Open the connection (one attempt; raises ConnectError / ServerRefused on failure)."""
        link, reply = await open_link(self.url, self.hello)
        if not isinstance(reply, Welcome):
            await link.close()
            raise ServerRefused(self.url, f"expected welcome, got {type(reply).__name__}")
        self.welcome = reply
        if reply.max_fps < self.fps:
            log.warning(
                "server accepts at most %.1f fps on %s, source announced %.1f",
                reply.max_fps,
                self.session,
                self.fps,
            )
        self._established(link)
        self._reader = asyncio.create_task(self._read(link), name=f"source-reader-{self.session}")

    async def _read(self, link: Link) -> None:
        """Drain server → source messages so the socket never backs up; keep the last status.

        Ends when the connection does (a protocol fault from the server closes it: the next
        :meth:`send` raises the refusal)."""
        with contextlib.suppress(ConnectionClosed, ServerRefused):
            while True:
                for msg in (await link.receive()).messages:
                    if isinstance(msg, Status):
                        self.status = msg
                    elif isinstance(msg, ErrorMessage):
                        self.last_error = msg
                        log.warning("%s: server error %d: %s", self.url, msg.code, msg.message)

    async def _stop_reader(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None

    async def _handle_loss(self, link: Link, exc: ConnectionClosed) -> None:
        await self._stop_reader()
        if not self.reconnect and link.loss(exc) is None:
            self._link = None
            raise closed_error(self.url, exc, "while streaming") from exc
        self._lost(link, exc)

    async def send(self, frame: FapFrame) -> bool:
        """Send one frame; returns False when it was dropped because the connection was lost.

        A frame without a Unix timestamp (None, or a stream-relative time below
        :data:`RELATIVE_TIME_LIMIT`) is stamped with ``time.time()``; a frame number of 0 is
        replaced by this client's running count (so plain ``FapFrame.from_mapping`` works).
        Reconnects (with back-off) before sending when the connection is down.
        """
        if self._closing:
            raise ConnectError(f"{self.url}: send() after close()")
        link = self._link
        if link is not None and self._reader is not None and self._reader.done():
            # The server already closed it (idle timeout, restart): the reader saw it end.
            # Handle the loss now, or this frame would go into a dead socket and be lost.
            await self._handle_loss(link, link.close_exc)
        if self._link is None:
            waited = time.monotonic()
            if not await self._reconnect():
                raise ConnectError(f"{self.url}: client is closed")
            if time.monotonic() - waited > STALE_FRAME_SECONDS:
                self.counters.dropped += 1  # the pose is as old as the outage: skip it
                return False
        link = self._link
        assert link is not None
        try:
            sent = await link.send(FapMessage(self._stamped(frame)))
        except ConnectionClosed as exc:
            self.counters.dropped += 1
            await self._handle_loss(link, exc)
            return False
        self.counters.sent += 1
        self.counters.bytes_sent += sent
        return True

    def _stamped(self, frame: FapFrame) -> FapFrame:
        """``frame`` with a Unix timestamp and this client's frame number when it has none."""
        relative = frame.timestamp is None or frame.timestamp < RELATIVE_TIME_LIMIT
        if relative or frame.number == 0:
            frame = frame.copy()
            if relative:
                frame.timestamp = time.time()
            if frame.number == 0:
                frame.number = self._number
        self._number = frame.number + 1
        return frame

    async def close(self, reason: str = "done") -> None:
        """Say bye and close (idempotent)."""
        await self._close_link(reason)
        await self._stop_reader()


def synthetic_frame(number: int, fps: float = 30.0) -> FapFrame:
    """A deterministic talking-jaw frame: FAP 3 (open_jaw) on a 1 Hz sine, 0..600 FAPU."""
    phase = 2.0 * math.pi * number / fps
    return FapFrame.from_mapping(
        {3: 300.0 * (1.0 - math.cos(phase)), 5: 60.0 * math.sin(phase)}, number=number
    )
