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

Failures: a server that refuses the handshake for a reason retrying cannot fix (HTTP status,
wrong subprotocol, an ``error`` or close with a fatal code: see :func:`is_fatal`) raises
:class:`ServerRefused` at once and is never retried, because retrying a bad token or a
protocol bug only hammers the server. "Try again later" (1013) and a lost connection (server
restart, network) are retried with :class:`~client.backoff.Backoff`, and so, while
reconnecting, is an upgrade a draining server refuses (:data:`RETRYABLE_HTTP`). A frame that
finds the connection dead is dropped (counted in ``dropped``), since a live stream has no use
for stale frames; when the server had already closed the connection (idle timeout) and the
reconnect is quick (:data:`STALE_FRAME_SECONDS`), the frame goes out on the new one.

This module also holds :func:`open_websocket`, the handshake both clients share.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Self
from urllib.parse import SplitResult, urlsplit, urlunsplit

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus
from websockets.typing import Subprotocol

from client.backoff import Backoff, BackoffPolicy
from client.errors import ConnectError
from protocol.errors import CloseCode, WireError
from protocol.frame import FapFrame
from protocol.limits import SUBPROTOCOL
from protocol.messages import Bye, ErrorMessage, FapMessage, Message, SourceHello, Status, Welcome
from protocol.wire import decode, encode

log = logging.getLogger(__name__)

FATAL_CLOSE_CODES: frozenset[int] = frozenset(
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

STABLE_CONNECTION = 3.0
"""Seconds a connection must have lasted (or, for a viewer, carried a frame) before its loss
starts the back-off again from its first delay: a server that accepts and at once closes
(full, restarting) must see the delays grow, not a retry every 0.1 s."""


def is_fatal(code: int | None) -> bool:
    """A close or ``error`` code after which retrying cannot help (PROTOCOL.md §5: the
    4000-4999 range is treated like 1008)."""
    return code is not None and (code in FATAL_CLOSE_CODES or 4000 <= code <= 4999)


STALE_FRAME_SECONDS = 0.5
"""A frame whose send had to wait longer than this for a reconnect is stale: dropped."""

RETRYABLE_HTTP = frozenset({403, 429, 502, 503, 504})
"""Upgrade refusals worth retrying on a reconnect: a server draining for shutdown refuses new
upgrades (503 with ``Retry-After``; older facecast servers said 403), as do proxies in front
of a restarting server (502-504). This client always
offers the subprotocol and sends its credentials in ``hello``, not in the upgrade, so a 403
here cannot mean a bad token."""

RELATIVE_TIME_LIMIT = 1e9
"""Timestamps below this (before September 2001 as Unix time) are stream-relative (a ``.fap``
file's ``index / fps``): the client replaces them with the send time so viewers can measure
latency."""

HANDSHAKE_TIMEOUT = 10.0
"""Seconds allowed for TCP connect + WebSocket upgrade + the server's reply to ``hello``."""

CLOSE_TIMEOUT = 2.0
"""Seconds a closing connection waits for the server's close frame before dropping the TCP
connection (websockets waits 10 s by default: a refusal would be reported that late)."""


class ServerRefused(ConnectError):
    """The server refused this client: bad token, wrong subprotocol, or a protocol violation.

    Attributes:
        url: the WebSocket URL.
        close_code: WebSocket close code (1008 = auth/policy, 1002 = protocol ...), or None.
        reason: the close reason or the server's ``error`` message.
        http_status: the HTTP status when the upgrade itself was refused, else None.
        retry_after: seconds the refusal's ``Retry-After`` asked the client to wait (capped at
            :data:`RETRY_AFTER_CAP`), else None.
    """

    def __init__(
        self,
        url: str,
        reason: str,
        *,
        close_code: int | None = None,
        http_status: int | None = None,
        retry_after: float | None = None,
    ) -> None:
        self.url = url
        self.close_code = close_code
        self.reason = reason
        self.http_status = http_status
        self.retry_after = retry_after
        what = (
            f"HTTP {http_status}"
            if http_status is not None
            else f"close code {close_code}"
            if close_code is not None
            else "refused"
        )
        # 1008 also means "no such mesh" or "too fast": the token hint only where a credential
        # is what failed (the server's auth refusals all name the token).
        hint = ""
        if http_status in (401, 403) or (
            close_code == CloseCode.POLICY_VIOLATION and "token" in reason.lower()
        ):
            hint = " (check --token / the server's auth settings)"
        super().__init__(f"{url}: server refused the connection ({what}): {reason}{hint}")


URL_SCHEMES = frozenset({"ws", "wss", "http", "https"})


def check_url(url: str) -> SplitResult:
    """``url`` split, once it is known to be a ws(s)/http(s) URL with a host and a valid port.

    Checked here rather than left to the connect, because ``urllib`` only rejects a bad port
    when ``.port`` is first read (deep inside the handshake) and then with a bare ValueError.

    Raises:
        ConnectError: another scheme, no host, or a port that is not a number in 1..65535.
    """
    parts = urlsplit(url)
    if parts.scheme not in URL_SCHEMES or not parts.hostname:
        raise ConnectError(f"{url!r} is not a ws:// or http:// URL with a host")
    try:
        port = parts.port
    except ValueError:
        port = 0
    if port == 0:
        shown = parts.netloc.rpartition(":")[2]
        raise ConnectError(f"{url}: port must be 1..65535, got {shown!r}")
    return parts


def endpoint_url(url: str, role: str) -> str:
    """``url`` as a ws(s) URL ending in ``/ws/{role}``.

    Accepts a server base (``ws://host:port``, ``http://host:port/``) or the full endpoint.
    """
    parts = check_url(url)
    scheme = {"http": "ws", "https": "wss", "ws": "ws", "wss": "wss"}[parts.scheme]
    path = parts.path.rstrip("/")
    if not path.endswith(f"/ws/{role}"):
        path = f"{path}/ws/{role}"
    return urlunsplit((scheme, parts.netloc, path, parts.query, ""))


def http_base(url: str) -> str:
    """The ``http(s)://host:port`` base of a ws or http URL (for the REST endpoints)."""
    parts = check_url(url)
    scheme = {"ws": "http", "wss": "https", "http": "http", "https": "https"}[parts.scheme]
    return urlunsplit((scheme, parts.netloc, "", "", ""))


def _closed_error(url: str, exc: ConnectionClosed) -> ConnectError:
    frame = exc.rcvd
    if frame is None:
        return ConnectError(f"{url}: connection lost before the server replied to hello")
    if is_fatal(frame.code):
        return ServerRefused(url, frame.reason or "no reason given", close_code=frame.code)
    return ConnectError(f"{url}: server closed the connection ({frame.code}: {frame.reason})")


def refusal_error(url: str, reply: ErrorMessage) -> ConnectError:
    """The error for an ``error`` reply: :class:`ServerRefused` when retrying cannot help,
    else a :class:`ConnectError` the back-off retries (1013 "try again later": the session
    has a source, the mesh is loading, the server is full)."""
    if is_fatal(reply.code):
        return ServerRefused(url, reply.message, close_code=reply.code)
    return ConnectError(f"{url}: server refused for now ({reply.code}): {reply.message}")


RETRY_AFTER_CAP = 30.0
"""The longest ``Retry-After`` this client honours: a larger one is the cap (the back-off
keeps retrying; it never waits minutes on one header)."""


def parse_retry_after(value: str | None) -> float | None:
    """``Retry-After`` in delay-seconds form, capped at :data:`RETRY_AFTER_CAP`; None when
    absent or in the HTTP-date form (the back-off's own delay then applies)."""
    if value is None or not value.strip().isdigit():
        return None
    return min(float(value.strip()), RETRY_AFTER_CAP)


def retryable_on_reconnect(exc: ServerRefused) -> bool:
    """A refusal met while reconnecting that is worth another attempt (see RETRYABLE_HTTP)."""
    return exc.http_status in RETRYABLE_HTTP


async def open_websocket(
    url: str,
    hello: Message,
    *,
    open_timeout: float = HANDSHAKE_TIMEOUT,
    max_size: int | None = None,
) -> tuple[ClientConnection, Message]:
    """Connect with subprotocol facecast.v1, send ``hello``, return (connection, server reply).

    The reply is the server's first message other than ``status`` (``welcome`` for a source,
    ``mesh_info`` for a viewer). Per-message deflate is off: the payloads are already compressed
    and deflate costs the server far more than it saves (see the performance notes).

    Raises:
        ServerRefused: HTTP refusal, wrong subprotocol, ``error`` reply or policy/protocol close.
        ConnectError: the server is unreachable, timed out or dropped the connection.
    """

    # One deadline for connect + hello + reply. Closing after a refusal runs outside it, so a
    # slow closing handshake cannot turn "refused: bad token" into "no reply to hello".
    deadline = asyncio.get_running_loop().time() + open_timeout
    try:
        async with asyncio.timeout_at(deadline):
            ws = await connect(
                url,
                subprotocols=[Subprotocol(SUBPROTOCOL)],
                compression=None,
                open_timeout=open_timeout,
                close_timeout=CLOSE_TIMEOUT,
                max_size=max_size if max_size is not None else 64 * 1024 * 1024,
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
        raise ConnectError(f"{url}: cannot connect ({exc})") from exc
    try:
        async with asyncio.timeout_at(deadline):
            return ws, await _reply_to_hello(url, ws, hello)
    except TimeoutError as exc:
        await ws.close()
        raise ConnectError(f"{url}: no reply to hello within {open_timeout:g} s") from exc
    except BaseException:
        await ws.close()
        raise


async def _reply_to_hello(url: str, ws: ClientConnection, hello: Message) -> Message:
    """Send ``hello`` and return the server's first message other than ``status``."""
    if ws.subprotocol != SUBPROTOCOL:
        raise ServerRefused(
            url,
            f"server did not accept subprotocol {SUBPROTOCOL!r} (it answered {ws.subprotocol!r})",
        )
    await ws.send(encode(hello))
    while True:
        try:
            data = await ws.recv()
        except ConnectionClosed as exc:
            raise _closed_error(url, exc) from exc
        if isinstance(data, str):
            raise ServerRefused(url, "server sent a text frame; protocol v1 is binary")
        try:
            reply = decode(data)
        except WireError as exc:
            raise ServerRefused(
                url, f"unreadable reply to hello: {exc}", close_code=exc.close_code
            ) from exc
        if isinstance(reply, ErrorMessage):
            raise refusal_error(url, reply)
        if not isinstance(reply, Status):
            return reply


INITIAL_ATTEMPTS = 3
"""Connection attempts ``async with`` makes before giving up (a server still starting, a
transient reset); refusals (:class:`ServerRefused`) are never retried."""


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


@dataclass(slots=True)
class SourceCounters:
    """Counters of one :class:`SourceClient` (monotonic over its life)."""

    sent: int = 0
    dropped: int = 0
    reconnects: int = 0
    bytes_sent: int = 0


class SourceClient:
    """A FAP source for one session. Use as ``async with SourceClient(...) as source``.

    Args:
        url: server base (``ws://127.0.0.1:8765``) or the ``/ws/source`` endpoint.
        session: session id to animate.
        token: source token, when the server requires one (loopback needs none in dev mode).
        fps: the rate announced in ``hello`` (the server may rate-limit above it).
        reconnect: retry lost connections with back-off (False: raise ConnectError on loss).
        backoff: the back-off policy for reconnects.
    """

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
        self.url = endpoint_url(url, "source")
        self.session = session
        self.token = token
        self.fps = float(fps)
        self.hello = SourceHello(session, self.fps, token)  # validates session/fps/token now
        self.reconnect = reconnect
        self.counters = SourceCounters()
        self.welcome: Welcome | None = None
        self.status: Status | None = None
        self.last_error: ErrorMessage | None = None
        self._backoff = Backoff(backoff or BackoffPolicy())
        self._ws: ClientConnection | None = None
        self._reader: asyncio.Task[None] | None = None
        self._closing = False
        self._number = 0
        self._connected_at = 0.0

    @property
    def connected(self) -> bool:
        return self._ws is not None

    async def __aenter__(self) -> Self:
        await connect_with_retry(self.connect, self._backoff, INITIAL_ATTEMPTS)
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def connect(self) -> None:
        """Open the connection (one attempt; raises ConnectError / ServerRefused on failure)."""
        ws, reply = await open_websocket(self.url, self.hello)
        if not isinstance(reply, Welcome):
            await ws.close()
            raise ServerRefused(self.url, f"expected welcome, got {type(reply).__name__}")
        self.welcome = reply
        if reply.max_fps < self.fps:
            log.warning(
                "server accepts at most %.1f fps on %s, source announced %.1f",
                reply.max_fps,
                self.session,
                self.fps,
            )
        self._ws = ws
        self._connected_at = time.monotonic()
        self._reader = asyncio.create_task(self._read(ws), name=f"source-reader-{self.session}")

    async def _read(self, ws: ClientConnection) -> None:
        """Drain server → source messages so the socket never backs up; keep the last status."""
        with contextlib.suppress(ConnectionClosed):
            async for data in ws:
                if isinstance(data, str):
                    continue
                try:
                    msg = decode(data)
                except WireError as exc:
                    log.warning("%s: unreadable message from server: %s", self.url, exc)
                    continue
                if isinstance(msg, Status):
                    self.status = msg
                elif isinstance(msg, ErrorMessage):
                    self.last_error = msg
                    log.warning("%s: server error %d: %s", self.url, msg.code, msg.message)

    async def _reconnect(self) -> None:
        asked = 0.0  # the server's Retry-After, when its last refusal gave one
        while not self._closing:
            if self._backoff.exhausted:
                raise ConnectError(
                    f"{self.url}: gave up after {self._backoff.attempt} reconnect attempts"
                )
            delay = max(self._backoff.next_delay(), asked)
            log.info("%s: reconnecting in %.2f s", self.url, delay)
            await asyncio.sleep(delay)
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
            return
        raise ConnectError(f"{self.url}: client is closed")

    async def _lost(self, ws: ClientConnection, exc: ConnectionClosed) -> None:
        self._ws = None
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        frame = exc.rcvd
        if frame is not None and is_fatal(frame.code):
            raise ServerRefused(self.url, frame.reason or "no reason", close_code=frame.code)
        if not self.reconnect:
            raise _closed_error(self.url, exc) from exc
        if time.monotonic() - self._connected_at >= STABLE_CONNECTION:
            self._backoff.reset()  # it was a working link: start the delays over
        log.warning("%s: connection lost (%s)", self.url, exc)

    async def send(self, frame: FapFrame) -> bool:
        """Send one frame; returns False when it was dropped because the connection was lost.

        A frame without a Unix timestamp (None, or a stream-relative time below
        :data:`RELATIVE_TIME_LIMIT`) is stamped with ``time.time()``; a frame number of 0 is
        replaced by this client's running count (so plain ``FapFrame.from_mapping`` works).
        Reconnects (with back-off) before sending when the connection is down.
        """
        if self._closing:
            raise ConnectError(f"{self.url}: send() after close()")
        ws = self._ws
        if ws is not None and self._reader is not None and self._reader.done():
            # The server already closed it (idle timeout, restart): the reader saw it end.
            # Handle the loss now, or this frame would go into a dead socket and be lost.
            await self._lost(ws, ws.protocol.close_exc)
        if self._ws is None:
            waited = time.monotonic()
            await self._reconnect()
            if time.monotonic() - waited > STALE_FRAME_SECONDS:
                self.counters.dropped += 1  # the pose is as old as the outage: skip it
                return False
        ws = self._ws
        assert ws is not None
        relative = frame.timestamp is None or frame.timestamp < RELATIVE_TIME_LIMIT
        if relative or frame.number == 0:
            frame = frame.copy()
            if relative:
                frame.timestamp = time.time()
            if frame.number == 0:
                frame.number = self._number
        self._number = frame.number + 1
        data = encode(FapMessage(frame))
        try:
            await ws.send(data)
        except ConnectionClosed as exc:
            self.counters.dropped += 1
            await self._lost(ws, exc)
            return False
        self.counters.sent += 1
        self.counters.bytes_sent += len(data)
        return True

    async def close(self, reason: str = "done") -> None:
        """Say bye and close (idempotent)."""
        self._closing = True
        ws, self._ws = self._ws, None
        if ws is not None:
            with contextlib.suppress(ConnectionClosed):
                await ws.send(encode(Bye(reason)))
            await ws.close()
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None


def synthetic_frame(number: int, fps: float = 30.0) -> FapFrame:
    """A deterministic talking-jaw frame: FAP 3 (open_jaw) on a 1 Hz sine, 0..600 FAPU."""
    phase = 2.0 * math.pi * number / fps
    return FapFrame.from_mapping(
        {3: 300.0 * (1.0 - math.cos(phase)), 5: 60.0 * math.sin(phase)}, number=number
    )
