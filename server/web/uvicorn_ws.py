"""uvicorn's websockets-sansio protocol plus a direct frame writer for the fan-out.

Every viewer of one output receives the same message, and server-to-client WebSocket frames
are not masked (RFC 6455 §5.1), so the *framed* bytes are the same for every viewer too. The
fan-out therefore frames each message once (:mod:`server.web.ws_frames`) and writes the result to
each viewer's transport, like ``websockets``' ``broadcast()`` but without framing per
connection.
ASGI has no way to reach the transport, so this module subclasses uvicorn's protocol and
publishes a :class:`DirectWriter` in the connection's ASGI scope under
``scope["extensions"][DIRECT_WRITER]`` (ASGI reserves ``extensions`` for exactly this kind of
server-specific capability). The app uses it when present and falls back to the ASGI ``send``
otherwise (another ASGI server, tests with Starlette's test client).

The writer also gives the app what ASGI cannot: the transport's buffered byte count and
``abort()``, which is how a viewer that never reads is disconnected — ``close()`` would wait for
a write buffer that never drains.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
from websockets.frames import Frame
from websockets.protocol import State
from websockets.streams import StreamReader

try:  # the C version, as websockets itself uses it
    from websockets.speedups import apply_mask
except ImportError:  # pragma: no cover - websockets installed without its extension
    from websockets.utils import apply_mask

from server.web.ws_guards import ReadGuards

DIRECT_WRITER = "facecast.direct_writer"
"""Key of the :class:`DirectWriter` in ``scope["extensions"]``."""


class DirectWriter:
    """Writes pre-framed data frames straight to one connection's transport (and, for sources,
    takes parsed binary messages straight from it: :meth:`receive_directly`).

    Only whole frames are ever written, and only while the connection is open and its
    transport is not paused: a paused transport (the write buffer over its high-water mark: a
    slow reader) makes :meth:`write` return False, and the caller then takes the ordinary,
    awaiting ASGI path, which waits for the buffer to drain. Frames written here never
    interleave with the protocol's own writes, since both happen on the event loop thread in
    whole ``transport.write`` calls.
    """

    __slots__ = ("_protocol",)

    def __init__(self, protocol: FacecastWebSocketProtocol) -> None:
        self._protocol = protocol

    def write(self, frame: bytes) -> bool:
        """Write one whole frame now; False when it cannot be written without waiting."""
        p = self._protocol
        if p.close_sent or p.disconnected or not p.writable.is_set():
            return False
        transport = p.transport
        if transport.is_closing() or p.conn.state is not State.OPEN:
            return False
        transport.write(frame)
        return True

    async def writable(self) -> None:
        """Return once the transport takes writes again (its buffer under the high-water
        mark), or the connection is gone."""
        await self._protocol.writable.wait()

    @property
    def buffered(self) -> int:
        """Bytes waiting in the transport's write buffer (not yet taken by the kernel)."""
        transport = self._protocol.transport
        return 0 if transport is None else transport.get_write_buffer_size()

    @property
    def paused(self) -> bool:
        """True while the transport's buffer is over the high-water mark."""
        return not self._protocol.writable.is_set()

    def receive_directly(self, receiver: Callable[[bytes], None]) -> list[dict[str, Any]]:
        """Hand every binary message to ``receiver`` as it is parsed, instead of queueing it.

        ``receiver`` runs inside the protocol's ``data_received`` (no queue, no task switch) and
        must not raise. Text messages and the disconnect still reach the app through the ASGI
        ``receive``. Returns the ASGI events already queued (they arrived before the switch and
        come first), and resumes reading if the backlog had paused it.
        """
        p = self._protocol
        queued: list[dict[str, Any]] = []
        while not p.queue.empty():
            queued.append(dict(p.queue.get_nowait()))
        p.receiver = receiver
        if p.read_paused:
            p.read_paused = False
            p.transport.resume_reading()
        return queued

    def stop_receiving(self) -> None:
        """Binary messages go to the ASGI queue again (e.g. during the closing handshake)."""
        self._protocol.receiver = None

    def abort(self) -> None:
        """Drop the connection now, discarding buffered data (for a peer that stopped reading)."""
        # Also after close(): a closing transport still waits for a buffer nobody drains.
        transport = self._protocol.transport
        if transport is not None:
            transport.abort()


_AT_FRAME_BOUNDARY = StreamReader.at_eof.__code__
"""Where websockets' parser waits between frames (see ``_parser_idle``)."""

_FIN_BINARY = 0x82
"""First byte of an unfragmented binary frame with no extension bits (RFC 6455 §5.2)."""

READ_BACKLOG = 4
"""Messages a connection may have waiting for the app before its reading is paused."""


class FacecastWebSocketProtocol(ReadGuards, WebSocketsSansIOProtocol):
    """uvicorn's websockets-sansio protocol with a :class:`DirectWriter` in the ASGI scope.

    What one peer can make the loop do is bounded (:mod:`server.web.ws_guards`): bytes parsed
    per loop turn, pings and pongs per second, fragments per message.

    Also, reading is paused only once :data:`READ_BACKLOG` messages wait for the app, not after
    every message: uvicorn pauses after each one and resumes when the app takes it, which is
    two ``epoll_ctl`` calls per message — for a 30 fps source that is most of what receiving a
    frame costs besides parsing it. The backlog stays bounded (``ws_max_size`` per message),
    and a peer that outpaces the app is still throttled by TCP once reading pauses.
    """

    receiver: Callable[[bytes], None] | None = None
    """Set through :meth:`DirectWriter.receive_directly`: takes binary messages as parsed."""

    def data_received(self, data: bytes) -> None:
        self.parse_bounded(data)

    def parse_now(self, data: bytes) -> None:
        # A direct source's bytes are, nearly always, whole single-frame binary messages: those
        # are unmasked and handed over here, which costs a fraction of the general parser
        # (a generator per frame, events, dispatch). Anything else — a control or text frame,
        # a fragment, a frame split across reads, a frame over the size limit, a protocol
        # error — goes, from the first byte the fast path did not take, to the full parser.
        if self.receiver is None or not self._parser_idle():
            super().data_received(data)
            return
        size = len(data)
        limit = self.conn.max_message_size
        at = 0
        while at < size:
            if data[at] != _FIN_BINARY or at + 2 > size:
                break
            length = data[at + 1] ^ 0x80  # the mask bit must be set (client frames)
            head = 6
            if length == 126:
                if at + 4 > size:
                    break
                length = int.from_bytes(data[at + 2 : at + 4], "big")
                head = 8
            elif length > 126:  # unmasked (>= 128 after the xor), or a 64-bit length
                break
            end = at + head + length
            if end > size or (limit is not None and length > limit):
                break
            payload = apply_mask(data[at + head : end], data[at + head - 4 : at + head])
            at = end
            self.receiver(payload)
            if self.receiver is None or self.close_sent:  # the handler stopped reading
                break
        if at < size:
            super().data_received(data[at:] if at else data)

    def _parser_idle(self) -> bool:
        """The general parser sits at a frame boundary of an open connection with nothing
        buffered and no fragmented message in progress (so skipping it loses no state).

        An empty buffer alone does not say so: the parser consumes a frame's head and mask as
        soon as they arrive, and then waits, mid-frame, on an empty buffer for the payload.
        At a boundary its generator is suspended in the reader's ``at_eof()`` (websockets'
        ``Protocol.parse`` checks for the end of the stream before each frame); anything else,
        including a websockets version that parses differently, keeps the general path.
        """
        conn = self.conn
        waiting = conn.parser  # the server's parse() delegates to Protocol.parse(): innermost
        for _ in range(4):
            inner = getattr(waiting, "gi_yieldfrom", None)
            if inner is None:
                break
            waiting = inner
        return (
            getattr(waiting, "gi_code", None) is _AT_FRAME_BOUNDARY
            and conn.state is State.OPEN
            and not self.close_sent
            and not conn.reader.buffer
            and conn.current_size is None
            and not conn.extensions
            and conn.parser_exc is None
            and not self.frames
        )

    def handle_ping(self) -> None:
        if self.control_frame():
            super().handle_ping()

    def handle_pong(self, event: Frame) -> None:
        if self.control_frame():
            super().handle_pong(event)

    def handle_text(self, event: Frame) -> None:
        if self.fragment(first=True, fin=event.fin):
            super().handle_text(event)

    def handle_bytes(self, event: Frame) -> None:
        if self.fragment(first=True, fin=event.fin):
            super().handle_bytes(event)

    def handle_cont(self, event: Frame) -> None:
        if self.fragment(first=False, fin=event.fin):
            super().handle_cont(event)

    def handle_connect(self, event: object) -> None:
        super().handle_connect(event)  # type: ignore[arg-type]
        scope = getattr(self, "scope", None)
        if scope is not None:  # absent when the handshake was refused
            scope["extensions"][DIRECT_WRITER] = DirectWriter(self)

    def send_receive_event_to_app(self) -> None:
        receiver = self.receiver
        if receiver is not None and self.curr_msg_data_type == "bytes" and not self.close_sent:
            frames = self.frames
            self.frames = []
            receiver(frames[0] if len(frames) == 1 else b"".join(frames))
            return
        if self.read_paused or self.queue.qsize() + 1 >= READ_BACKLOG:
            super().send_receive_event_to_app()  # queues the message and pauses reading
            return
        # The base class pauses reading unless it believes it already has: let it believe so
        # for this one message. ``receive`` resumes only when read_paused is set, so nothing
        # else sees the difference.
        self.read_paused = True
        try:
            super().send_receive_event_to_app()
        finally:
            self.read_paused = False
