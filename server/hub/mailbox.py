"""A viewer's mailbox: one frame slot, one control slot, and the fan-out's direct-write path.

Nothing here awaits a viewer: a slow viewer's unsent frame is replaced by the newer one and
counted as a drop, so it never slows the source or the other viewers, and its memory is
bounded by one frame.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass


@dataclass(slots=True)
class Packet:
    """One frame message for viewers; ``data`` is shared by every viewer of its output."""

    data: bytes
    seq: int
    arrival: float
    """time.monotonic() when the source frame arrived (latency metric)."""
    framed: bytes | None = None
    """``data`` framed once for every viewer's transport (the hub's ``prepare_frame``), shared
    by every slow viewer that writes it later instead of each framing its own copy."""


class Mailbox:
    """A viewer's one-frame slot plus one slot for the latest control message (status).

    ``put_frame`` never blocks and never queues: an unsent frame is replaced (a drop).
    ``close`` lets the sender drain what is in the slots, then ``get`` returns None.

    Direct writes (the fan-out's fast path): while the viewer's sender task waits on an empty
    mailbox, :meth:`write_now` hands a frame to the connection's ``writer`` at once instead of
    storing it and waking the sender (a wake-up and a task switch per viewer and frame is what
    most of the fan-out's own cost was). ``writer`` is set by the connection adapter: it writes
    the bytes synchronously and returns None, or, when the transport cannot take them without
    waiting (back-pressure), returns an awaitable that finishes the write; the sender awaits it
    before anything else, so order is kept and the viewer is busy (mailbox path) meanwhile.
    """

    __slots__ = (
        "_closed",
        "_control",
        "_event",
        "_frame",
        "_frame_first",
        "_idle",
        "_pending",
        "close_code",
        "close_reason",
        "direct",
        "drops",
        "writer",
    )

    def __init__(self) -> None:
        self._frame: Packet | None = None
        self._frame_first = False
        """The stored frame was stored before the stored control message: it goes first, so
        a frame of a session's previous source never follows the status announcing the
        change (PROTOCOL.md §3.7)."""
        self._control: bytes | None = None
        self._pending: Awaitable[None] | None = None
        self._event = asyncio.Event()
        self._closed = False
        self._idle = False
        """The sender waits in :meth:`get` and nothing was given to it since it checked."""
        self.writer: Callable[[bytes], Awaitable[None] | None] | None = None
        self.direct: Callable[[bytes], bool] | None = None
        """Writes a whole pre-framed WebSocket frame to the transport, or returns False
        (transport paused or closing); set by the adapter when the server offers it."""
        self.drops = 0
        self.close_code = 1000
        self.close_reason = ""

    def write_now(self, data: bytes) -> bool:
        """Write ``data`` through ``writer`` if the sender is idle; True when it was taken.

        False (the caller stores the frame with :meth:`put_frame`) when the sender is busy,
        anything is queued, the mailbox is closed, or the writer raised: a peer that is gone
        fails the same way in the sender, which then ends as it would have without this path.
        """
        writer = self.writer
        if not self._idle or writer is None:
            return False
        try:
            rest = writer(data)
        except Exception:
            return False
        if rest is not None:
            self._pending = rest
            self._idle = False
            self._event.set()
        return True

    def write_framed(self, framed: bytes) -> bool:
        """Like :meth:`write_now` for bytes already framed as one WebSocket message (the same
        for every viewer): True when ``direct`` took them; False when the sender is busy or
        the transport cannot take them without waiting."""
        direct = self.direct
        if not self._idle or direct is None:
            return False
        try:
            return direct(framed)
        except Exception:
            return False

    def put_frame(self, packet: Packet) -> bool:
        """Store ``packet``; True when it replaced an unsent frame (counted in ``drops``)."""
        replaced = self._frame is not None
        if replaced:
            self.drops += 1
        self._frame = packet
        self._frame_first = False
        self._idle = False
        self._event.set()
        return replaced

    def put_control(self, data: bytes) -> None:
        self._frame_first = self._frame is not None
        self._control = data
        self._idle = False
        self._event.set()

    def close(self, code: int = 1000, reason: str = "") -> None:
        if not self._closed:
            self._closed = True
            self.close_code = code
            self.close_reason = reason
        self._idle = False
        self._event.set()

    @property
    def closed(self) -> bool:
        return self._closed

    async def get(self) -> Packet | bytes | Awaitable[None] | None:
        """The next thing to send: the rest of a direct write that had to wait first, then a
        control message, then the frame (the frame first when it was stored before the
        control message); None once closed and drained."""
        while True:
            if self._pending is not None:
                pending, self._pending = self._pending, None
                return pending
            if self._frame_first and self._frame is not None:
                packet, self._frame = self._frame, None
                self._frame_first = False
                return packet
            if self._control is not None:
                data, self._control = self._control, None
                return data
            if self._frame is not None:
                packet, self._frame = self._frame, None
                return packet
            if self._closed:
                return None
            self._event.clear()
            self._idle = True
            try:
                await self._event.wait()
            finally:
                # Also when the sender is cancelled: a writer must not be used without it.
                self._idle = False
