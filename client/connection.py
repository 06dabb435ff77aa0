"""The Python clients' link to the server, and the one reconnect loop both clients run.

A :class:`Link` is one WebSocket (websockets' asyncio client) spoken through a sans-I/O
:class:`protocol.connection.ClientConnection`: every message sent goes through its state table,
every message received is decoded and checked by it (the order and size rules of PROTOCOL.md
§4, ``mesh_info`` answering the hello). A protocol fault the client finds is handled as
PROTOCOL.md §5 says, "whoever detects the fault closes": the link closes with the fault's close
code and raises :class:`~client.errors.ServerRefused`, which is never retried.

:class:`ReconnectingClient` is the base of :class:`~client.source.SourceClient` and
:class:`~client.viewer.ViewerClient` (the shape of the web client's ``ReconnectingSocket``,
``client/web/src/stream.js``). Its rules, in one place:

* Refusals retrying cannot fix (an HTTP refusal, a wrong subprotocol, an ``error`` or a close
  with a code of :func:`is_fatal`) raise :class:`ServerRefused` at once: retrying a bad token
  or a protocol bug only hammers the server. "Try again later" (1013) and a lost connection
  (server restart, network) are retried with :class:`~client.backoff.Backoff` (exponential,
  jittered), and so, while reconnecting, is an upgrade a draining server refuses
  (:data:`RETRYABLE_HTTP`), no sooner than its ``Retry-After`` asks (capped at
  :data:`RETRY_AFTER_CAP`).
* The delays start over only after a connection worked: it carried a frame (a viewer) or
  lasted :data:`STABLE_CONNECTION` seconds. A server that accepts and at once closes (full,
  restarting) sees the delays grow, not a retry every 0.1 s.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Final, NoReturn, Protocol, Self

from websockets.asyncio.client import ClientConnection as WebSocket
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus
from websockets.typing import Subprotocol

from client.backoff import Backoff, BackoffPolicy
from client.endpoints import unreachable
from client.errors import ConnectError, ServerRefused
from protocol.connection import ClientConnection
from protocol.errors import CloseCode, WireError
from protocol.limits import MAX_SERVER_MESSAGE, SUBPROTOCOL
from protocol.messages import ErrorMessage, Message, Role, SourceHello, Status, ViewerHello

log = logging.getLogger(__name__)

FATAL_CLOSE_CODES: Final[frozenset[int]] = frozenset(
    {
        CloseCode.PROTOCOL_ERROR,
        CloseCode.UNSUPPORTED_DATA,
        CloseCode.INVALID_PAYLOAD,
        CloseCode.POLICY_VIOLATION,
        CloseCode.MESSAGE_TOO_BIG,
    }
)
"""Close codes that mean "you did something wrong": reconnecting would fail the same way
(with the application range 4000-4999, see :func:`is_fatal`)."""

STABLE_CONNECTION: Final = 3.0
"""Seconds a connection must have lasted (or, for a viewer, carried a frame) before its loss
starts the back-off again from its first delay."""

RETRYABLE_HTTP: Final = frozenset({403, 429, 502, 503, 504})
"""Upgrade refusals worth retrying on a reconnect: a server draining for shutdown refuses new
upgrades (503 with ``Retry-After``; older facecast servers said 403), as do proxies in front
of a restarting server (502-504). These clients always offer the subprotocol and send their
credentials in ``hello``, not in the upgrade, so a 403 here cannot mean a bad token."""

RETRY_AFTER_CAP: Final = 30.0
"""The longest ``Retry-After`` honoured: a larger one is the cap (the back-off keeps retrying;
it never waits minutes on one header)."""

HANDSHAKE_TIMEOUT: Final = 10.0
"""Seconds allowed for TCP connect + WebSocket upgrade + the server's reply to ``hello``."""

CLOSE_TIMEOUT: Final = 2.0
"""Seconds a closing connection waits for the server's close frame before dropping the TCP
connection (websockets waits 10 s by default: a refusal would be reported that late)."""

INITIAL_ATTEMPTS: Final = 3
"""Connection attempts ``async with`` makes before giving up (a server still starting, a
transient reset); refusals (:class:`ServerRefused`) are never retried."""


def is_fatal(code: int | None) -> bool:
    """A close or ``error`` code after which retrying cannot help (PROTOCOL.md §5: the
    4000-4999 range is treated like 1008)."""
    return code is not None and (code in FATAL_CLOSE_CODES or 4000 <= code <= 4999)


def parse_retry_after(value: str | None) -> float | None:
    """``Retry-After`` in delay-seconds form, capped at :data:`RETRY_AFTER_CAP`; None when
    absent or in the HTTP-date form (the back-off's own delay then applies)."""
    if value is None or not value.strip().isdigit():
        return None
    return min(float(value.strip()), RETRY_AFTER_CAP)


def retryable_on_reconnect(exc: ServerRefused) -> bool:
    """A refusal met while reconnecting that is worth another attempt (see RETRYABLE_HTTP)."""
    return exc.http_status in RETRYABLE_HTTP


def refusal_error(url: str, reply: ErrorMessage) -> ConnectError:
    """The error for an ``error`` from the server: :class:`ServerRefused` when retrying cannot
    help, else a :class:`ConnectError` the back-off retries (1013 "try again later": the
    session has a source, the mesh is loading, the server is full)."""
    if is_fatal(reply.code):
        return ServerRefused(url, reply.message, close_code=reply.code)
    return ConnectError(f"{url}: server refused for now ({reply.code}): {reply.message}")


def closed_error(url: str, exc: ConnectionClosed, when: str) -> ConnectError:
    """The error for a connection the server closed ``when`` (e.g. "before the operator")."""
    frame = exc.rcvd
    if frame is None:
        return ConnectError(f"{url}: connection lost {when}")
    if is_fatal(frame.code):
        return ServerRefused(url, frame.reason or "no reason given", close_code=frame.code)
    return ConnectError(
        f"{url}: server closed the connection {when} ({frame.code}: {frame.reason})"
    )


@dataclass(frozen=True, slots=True)
class Received:
    """One WebSocket message from the server, decoded and checked.

    Attributes:
        messages: what it carried (none when the connection was already closing).
        nbytes: its size.
        received_at: ``time.time()`` when it arrived (before decoding: for latencies).
    """

    messages: list[Message]
    nbytes: int
    received_at: float


class Link:
    """One open WebSocket to the server, spoken through a :class:`ClientConnection`.

    Attributes:
        url: the WebSocket URL.
        ws: the websockets connection.
        conn: the protocol state of the session.
        fault: the :class:`ServerRefused` this side closed the link with when the server broke
            protocol v1, else None.
    """

    def __init__(self, url: str, ws: WebSocket, conn: ClientConnection) -> None:
        self.url = url
        self.ws = ws
        self.conn = conn
        self.fault: ServerRefused | None = None

    async def send(self, msg: Message) -> int:
        """Send ``msg``; returns the bytes sent. Raises ConnectionClosed when the link is gone
        or closing (a ``bye`` or ``error`` came in: nothing more may be sent)."""
        if not self.conn.is_open:
            await self.ws.close()
            raise self.ws.protocol.close_exc
        self.conn.send(msg)  # WireError(1011) here is a bug of this client, not the server's
        sent = 0
        for data in self.conn.data_to_send():
            await self.ws.send(data)
            sent += len(data)
        return sent

    async def receive(self) -> Received:
        """The next message, decoded and checked (raises ConnectionClosed, or ServerRefused
        when it breaks the protocol)."""
        data = await self.ws.recv()
        received_at = time.time()
        try:
            if isinstance(data, str):
                self.conn.receive_text(data)
            else:
                self.conn.receive_data(data)
        except WireError as exc:
            await self._close_for(exc)
        return Received(self.conn.events_received(), len(data), received_at)

    async def receive_bytes(self) -> bytes | str:
        """The next message as it came, for a reader that checks only its header fields."""
        return await self.ws.recv()

    def feed(self, data: bytes) -> list[Message]:
        """Hand the connection a message :meth:`receive_bytes` returned; its messages.

        Raises WireError when it breaks the protocol (the caller closes: :meth:`fail`)."""
        self.conn.receive_data(data)
        return self.conn.events_received()

    async def fail(self, exc: WireError) -> NoReturn:
        """Close for a protocol fault ``exc`` found in what the server sent, and raise it."""
        await self._close_for(exc)

    async def _close_for(self, exc: WireError) -> NoReturn:
        self.fault = ServerRefused(
            self.url, f"the server broke protocol v1: {exc}", close_code=exc.close_code
        )
        code = self.conn.close_code or int(exc.close_code)
        await self.ws.close(code, self.conn.close_reason or "")
        raise self.fault from exc

    def loss(self, exc: ConnectionClosed) -> ServerRefused | None:
        """The refusal a loss of this link means (a fault found here, or a fatal close code
        from the server), or None when reconnecting may help."""
        if self.fault is not None:
            return self.fault
        frame = exc.rcvd
        if frame is not None and is_fatal(frame.code):
            return ServerRefused(self.url, frame.reason or "no reason", close_code=frame.code)
        return None

    @property
    def close_exc(self) -> ConnectionClosed:
        """How the connection ended (only once it has)."""
        return self.ws.protocol.close_exc

    async def close(self, reason: str | None = None) -> None:
        """Say ``bye`` (unless the session is already closing) and close; idempotent."""
        self.conn.close(reason)
        with contextlib.suppress(ConnectionClosed):
            for data in self.conn.data_to_send():
                await self.ws.send(data)
        await self.ws.close()
        self.conn.connection_lost()


async def open_link(
    url: str, hello: SourceHello | ViewerHello, *, open_timeout: float = HANDSHAKE_TIMEOUT
) -> tuple[Link, Message]:
    """Connect with subprotocol facecast.v1, send ``hello``, return (link, server reply).

    The reply is the server's first message other than ``status`` (``welcome`` for a source,
    ``mesh_info`` for a viewer, already checked against the hello). Per-message deflate is off:
    the payloads are already compressed and deflate costs the server far more than it saves.

    Raises:
        ServerRefused: HTTP refusal, wrong subprotocol, ``error`` reply, a fatal close, or a
            reply that breaks the protocol.
        ConnectError: the server is unreachable, timed out or dropped the connection.
    """
    # One deadline for connect + hello + reply. Closing after a refusal runs outside it, so a
    # slow closing handshake cannot turn "refused: bad token" into "no reply to hello".
    deadline = asyncio.get_running_loop().time() + open_timeout
    ws = await _open_websocket(url, deadline, open_timeout)
    role = Role.SOURCE if isinstance(hello, SourceHello) else Role.VIEWER
    link = Link(url, ws, ClientConnection(role, max_size=MAX_SERVER_MESSAGE))
    try:
        async with asyncio.timeout_at(deadline):
            return link, await _reply_to_hello(link, hello)
    except TimeoutError as exc:
        await ws.close()
        raise ConnectError(f"{url}: no reply to hello within {open_timeout:g} s") from exc
    except BaseException:
        await ws.close()
        raise


async def _open_websocket(url: str, deadline: float, open_timeout: float) -> WebSocket:
    """The upgraded WebSocket (subprotocol not yet checked)."""
    try:
        async with asyncio.timeout_at(deadline):
            return await connect(
                url,
                subprotocols=[Subprotocol(SUBPROTOCOL)],
                compression=None,
                open_timeout=open_timeout,
                close_timeout=CLOSE_TIMEOUT,
                max_size=MAX_SERVER_MESSAGE,
                proxy=None,
            )
    except InvalidStatus as exc:
        status = exc.response.status_code
        body = exc.response.body.decode("utf-8", "replace")[:200] if exc.response.body else ""
        raise ServerRefused(
            url,
            body or "upgrade refused",
            http_status=status,
            retry_after=parse_retry_after(exc.response.headers.get("Retry-After")),
        ) from exc
    except InvalidHandshake as exc:
        raise ServerRefused(url, f"WebSocket handshake failed: {exc}") from exc
    except (OSError, TimeoutError) as exc:
        raise ConnectError(f"{url}: cannot connect: {unreachable(url, exc)}") from exc


async def _reply_to_hello(link: Link, hello: SourceHello | ViewerHello) -> Message:
    """Send ``hello`` and return the server's first message other than ``status``."""
    url, ws = link.url, link.ws
    if ws.subprotocol != SUBPROTOCOL:
        await ws.close(CloseCode.PROTOCOL_ERROR, "subprotocol not agreed")  # PROTOCOL.md §1
        raise ServerRefused(
            url,
            f"server did not accept subprotocol {SUBPROTOCOL!r} (it answered {ws.subprotocol!r})",
        )
    await link.send(hello)
    while True:
        try:
            received = await link.receive()
        except ConnectionClosed as exc:
            raise closed_error(url, exc, "before the server replied to hello") from exc
        for reply in received.messages:
            if isinstance(reply, ErrorMessage):
                raise refusal_error(url, reply)
            if not isinstance(reply, Status):
                return reply


async def connect_with_retry(
    connect_once: Callable[[], Awaitable[object]], backoff: Backoff, attempts: int
) -> None:
    """Call ``connect_once`` up to ``attempts`` times, sleeping ``backoff`` between failures."""
    for attempt in range(1, attempts + 1):
        try:
            await connect_once()
        except ServerRefused:
            raise
        except ConnectError as exc:
            if attempt == attempts:
                raise
            delay = backoff.next_delay()
            log.info("%s; retrying in %.2f s", exc, delay)
            await asyncio.sleep(delay)
        else:
            backoff.reset()
            return


class _Counters(Protocol):
    reconnects: int


class ReconnectingClient:
    """One :class:`Link` at a time to ``url``, reconnected with back-off when it is lost.

    A subclass says how one connection is opened (:meth:`connect`, which calls
    :meth:`_established` with its link), what it counts (``counters``, with a ``reconnects``
    field) and, for a viewer, when a connection carried a frame (:meth:`_carried_frame`).

    Args:
        url: the WebSocket URL.
        reconnect: retry lost connections (False: a loss ends the client's work).
        backoff: the back-off policy.
    """

    counters: _Counters

    def __init__(self, url: str, *, reconnect: bool, backoff: BackoffPolicy | None) -> None:
        self.url = url
        self.reconnect = reconnect
        self._backoff = Backoff(backoff or BackoffPolicy())
        self._link: Link | None = None
        self._closing = False
        self._connected_at = 0.0
        self._carried = False
        """The current connection has delivered a frame (a working link)."""

    async def __aenter__(self) -> Self:
        await connect_with_retry(self.connect, self._backoff, INITIAL_ATTEMPTS)
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def connect(self) -> object:
        """Open one connection (one attempt; raises ConnectError / ServerRefused)."""
        raise NotImplementedError

    async def close(self) -> None:
        """Close the connection (idempotent)."""
        raise NotImplementedError

    def _established(self, link: Link) -> None:
        """``link`` is the connection now (its handshake is done)."""
        self._link = link
        self._connected_at = time.monotonic()
        self._carried = False

    def _carried_frame(self) -> None:
        self._carried = True

    def _lost(self, link: Link, exc: ConnectionClosed) -> None:
        """``link`` is gone: raise when that is a refusal, else restart the delays if it was a
        working link (it carried a frame or lasted :data:`STABLE_CONNECTION` seconds)."""
        if self._link is link:
            self._link = None
        refusal = link.loss(exc)
        if refusal is not None:
            raise refusal
        if self._carried or time.monotonic() - self._connected_at >= STABLE_CONNECTION:
            self._backoff.reset()
        log.info("%s: connection lost (%s)", self.url, exc)

    async def _reconnect(self) -> bool:
        """Reconnect with back-off: True once connected, False when the client was closed
        meanwhile. Raises ServerRefused (not retryable) or ConnectError (gave up)."""
        asked = 0.0  # the server's Retry-After, when its last refusal gave one
        while not self._closing:
            if self._backoff.exhausted:
                raise ConnectError(
                    f"{self.url}: gave up after {self._backoff.attempt} reconnect attempts"
                )
            delay = max(self._backoff.next_delay(), asked)
            log.info("%s: reconnecting in %.2f s", self.url, delay)
            await asyncio.sleep(delay)
            if self._closing:
                return False
            try:
                await self.connect()
            except ServerRefused as exc:
                if not retryable_on_reconnect(exc):
                    raise
                asked = exc.retry_after or 0.0
                log.info("%s: reconnect refused for now: %s", self.url, exc)
                continue
            except ConnectError as exc:
                log.info("%s: reconnect failed: %s", self.url, exc)
                continue
            self.counters.reconnects += 1
            return True
        return False

    async def _close_link(self, reason: str) -> None:
        """Stop for good: say ``bye`` with ``reason`` on the current link and close it."""
        self._closing = True
        link, self._link = self._link, None
        if link is not None:
            await link.close(reason)
