"""WebSocket adapters for ``/ws/source`` and ``/ws/viewer``: protocol v1 over Starlette.

The protocol rules live in :class:`protocol.connection.ServerConnection` (sans-I/O); this
module moves bytes between it and the socket, checks credentials and rates, and hands frames to
the hub. The handshake and control messages go through the connection object; the per-frame
bytes a viewer receives are the hub's shared, pre-encoded messages, sent as they are.

Close codes: no ``facecast.v1`` subprotocol -> the handshake is refused (HTTP 403, the
pre-accept form of 1002); an upgrade while the server drains for shutdown -> HTTP 503 with
``Retry-After`` (a restart is coming: retry); protocol faults -> the code the connection
records (1002/1003/1007/
1009), a session id with a leading dot -> 1007; bad credentials and rate abuse -> 1008; busy
session, loading mesh, full server or too many connections from one address -> 1013; server
shutdown -> 1001 after the viewer's mailbox is drained.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from asyncio import FIRST_COMPLETED
from collections.abc import Awaitable, Callable, Coroutine, Generator
from types import CoroutineType
from typing import TYPE_CHECKING, Any

from starlette.responses import PlainTextResponse
from starlette.types import Message, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from protocol.codecs import step_for
from protocol.connection import ServerConnection
from protocol.errors import CloseCode, WireError
from protocol.limits import MAX_FPS, SUBPROTOCOL
from protocol.messages import (
    Bye,
    FapMessage,
    MeshInfo,
    Role,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)
from server.config import SESSION_NAME
from server.errors import AuthError
from server.hub.hub import Hub, HubFullError, SessionBusyError
from server.hub.mailbox import Packet
from server.hub.rates import RateLimiter
from server.hub.session import SourceLease, Viewer
from server.loading.registry import operator_bytes
from server.web.uvicorn_ws import DIRECT_WRITER, DirectWriter

if TYPE_CHECKING:
    from server.web.state import AppState

log = logging.getLogger(__name__)

_GONE = (WebSocketDisconnect, RuntimeError, OSError)
"""What Starlette/uvicorn raise when the peer is already gone."""

TRANSPORT_FAULTS = frozenset({1002, 1007, 1009})
"""Close codes with which the WebSocket layer itself ends a connection for a peer fault."""


DENIAL_EXTENSION = "websocket.http.response"
"""The ASGI extension that lets an app answer an upgrade with a plain HTTP response."""

SOURCE_STATUS_EVERY = 1.0
"""Seconds between two ``status`` messages to a source at most (viewers come in bursts)."""

DRAIN_RETRY_AFTER = 1
"""Seconds a refused upgrade is told to wait (``Retry-After``) while the server drains."""


class _Joining:
    """A connection between its accept and its joining a session (a viewer added, a source's
    lease granted): counted in :attr:`Hub.handshakes`, so the shutdown's drain waits for it
    to be refused or to join (and then be closed with the others) instead of losing it."""

    __slots__ = ("_hub", "_open")

    def __init__(self, hub: Hub) -> None:
        self._hub = hub
        self._open = True
        hub.handshakes += 1

    def done(self) -> None:
        if self._open:
            self._open = False
            self._hub.handshake_ended()


class Endpoints:
    """The two WebSocket endpoints, bound to one app's state."""

    def __init__(self, state: AppState) -> None:
        self.state = state

    # -- plumbing -----------------------------------------------------------------------------
    async def _accept(self, ws: WebSocket, role: str) -> bool:
        offered = ws.scope.get("subprotocols") or []
        if SUBPROTOCOL not in offered:
            log.info("refused role=%s peer=%s reason=no-subprotocol", role, _peer(ws))
            self.state.metrics.ws_closed.labels(role, "1002").inc()
            await ws.close(code=CloseCode.PROTOCOL_ERROR)  # before accept: HTTP 403
            return False
        if self.state.hub.closing:
            log.info("refused role=%s peer=%s reason=shutting-down", role, _peer(ws))
            self.state.metrics.ws_closed.labels(role, "503").inc()
            if DENIAL_EXTENSION in (ws.scope.get("extensions") or {}):
                # 503 + Retry-After says "come back", where the bare pre-accept close (403)
                # reads as "forbidden" to any client that does not know this server.
                await ws.send_denial_response(
                    PlainTextResponse(
                        "server shutting down: retry shortly\n",
                        status_code=503,
                        headers={"Retry-After": str(DRAIN_RETRY_AFTER)},
                    )
                )
            else:
                await ws.close(code=CloseCode.GOING_AWAY)
            return False
        await ws.accept(subprotocol=SUBPROTOCOL)
        return True

    async def _flush(self, ws: WebSocket, conn: ServerConnection) -> None:
        for data in conn.data_to_send():
            await ws.send_bytes(data)

    async def _close(
        self,
        ws: WebSocket,
        conn: ServerConnection,
        role: str,
        code: int | None = None,
        reason: str | None = None,
    ) -> None:
        code = code if code is not None else (conn.close_code or CloseCode.NORMAL)
        reason = reason if reason is not None else (conn.close_reason or "")
        try:
            await self._flush(ws, conn)
            await ws.close(code=code, reason=reason[:120])
        except _GONE:
            pass
        conn.connection_lost()
        self.state.metrics.ws_closed.labels(role, str(code)).inc()

    async def _receive(
        self, ws: WebSocket, conn: ServerConnection, limit: float | None, role: str
    ) -> bool:
        """Feed the next WebSocket message to ``conn``; False when the peer disconnected.

        Raises WireError (protocol fault) or TimeoutError.
        """
        if limit is None:  # the frame path: no timeout context (and no timer) per message
            message = await ws.receive()
        else:
            async with asyncio.timeout(limit):
                message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            conn.connection_lost()
            code = message.get("code")
            if code in TRANSPORT_FAULTS:
                # uvicorn/websockets closed it before the app saw the message (e.g. 1009 for a
                # message over ws_max_size): count and log it like the faults found here.
                log.info("protocol fault role=%s peer=%s code=%d", role, _peer(ws), code)
                self.state.metrics.ws_closed.labels(role, str(code)).inc()
            return False
        data = message.get("bytes")
        if data is not None:
            conn.receive_data(data)
        else:
            conn.receive_text(message.get("text") or "")
        return True

    async def _hello(
        self, ws: WebSocket, conn: ServerConnection, role: str
    ) -> SourceHello | ViewerHello | None:
        """The connection's hello, or None once it was refused and closed (no hello in time,
        a protocol fault, the server shutting down: 1001 and an ``error``)."""
        hub = self.state.hub
        hello = await self._wait_hello(ws, conn, role)
        if hello is not None and hub.closing:  # the hello crossed the shutdown
            conn.fail(CloseCode.GOING_AWAY, "server shutting down")
            await self._close(ws, conn, role)
            return None
        return hello

    async def _wait_hello(
        self, ws: WebSocket, conn: ServerConnection, role: str
    ) -> SourceHello | ViewerHello | None:
        hub = self.state.hub
        receive = asyncio.ensure_future(
            self._receive(ws, conn, self.state.config.hello_timeout, role)
        )
        closing = asyncio.ensure_future(hub.shutdown_started.wait())
        try:
            await asyncio.wait({receive, closing}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            closing.cancel()
            if not receive.done():
                receive.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await receive
        if receive.cancelled():
            conn.fail(CloseCode.GOING_AWAY, "server shutting down")
            await self._close(ws, conn, role)
            return None
        try:
            if not receive.result():
                return None
        except TimeoutError:
            conn.fail(CloseCode.POLICY_VIOLATION, "no hello within the hello timeout")
            await self._close(ws, conn, role)
            return None
        except WireError as exc:
            log.info(
                "protocol fault role=%s peer=%s code=%d error=%s",
                role,
                _peer(ws),
                exc.close_code,
                exc,
            )
            await self._close(ws, conn, role)
            return None
        for event in conn.events_received():
            if isinstance(event, SourceHello | ViewerHello):
                return event
        await self._close(ws, conn, role)
        return None

    async def _limited(self, ws: WebSocket, role: str) -> str | None:
        """Accept within the per-address limit; the address to release, or None if refused."""
        if not await self._accept(ws, role):
            return None
        host = _host(ws) or "?"
        if not self.state.limits.acquire(host):
            log.warning("refused role=%s peer=%s reason=too-many-connections", role, _peer(ws))
            conn = ServerConnection(Role(role))
            conn.fail(CloseCode.TRY_AGAIN_LATER, "too many connections from this address")
            await self._close(ws, conn, role)
            return None
        return host

    async def source(self, ws: WebSocket) -> None:
        host = await self._limited(ws, "source")
        if host is None:
            return
        joining = _Joining(self.state.hub)
        try:
            await self._source(ws, joining)
        finally:
            joining.done()
            self.state.limits.release(host)

    async def viewer(self, ws: WebSocket) -> None:
        host = await self._limited(ws, "viewer")
        if host is None:
            return
        joining = _Joining(self.state.hub)
        try:
            await self._viewer(ws, joining)
        finally:
            joining.done()
            self.state.limits.release(host)

    def _bad_id(self, conn: ServerConnection, session: str) -> bool:
        """Session ids are protocol ids that are also safe file names (no leading dot)."""
        if SESSION_NAME.fullmatch(session):
            return False
        conn.fail(
            CloseCode.INVALID_PAYLOAD,
            f"session: {session!r} may not start with '.' (it names files and URLs)",
        )
        return True

    # -- sources ------------------------------------------------------------------------------
    async def _source(self, ws: WebSocket, joining: _Joining) -> None:
        st = self.state
        conn = ServerConnection(Role.SOURCE, max_size=st.config.max_message_bytes)
        hello = await self._hello(ws, conn, "source")
        if not isinstance(hello, SourceHello):
            return
        if self._bad_id(conn, hello.session):
            await self._close(ws, conn, "source")
            return
        peer = _peer(ws)
        try:
            st.auth.check_source(hello.session, hello.token, _host(ws))
        except AuthError as exc:
            log.warning("source refused session=%s peer=%s reason=%s", hello.session, peer, exc)
            conn.fail(CloseCode.POLICY_VIOLATION, str(exc))
            await self._close(ws, conn, "source")
            return
        declared = min(hello.fps, st.config.max_source_fps)
        budget = min(declared * st.config.rate_slack, MAX_FPS)
        try:
            lease = await st.hub.claim_source(hello.session, declared, peer=peer)
        except (SessionBusyError, HubFullError) as exc:
            conn.fail(CloseCode.TRY_AGAIN_LATER, str(exc))
            await self._close(ws, conn, "source")
            return
        joining.done()  # the session counts it now
        if st.hub.closing:  # the shutdown began during the claim: it missed this lease
            lease.end(CloseCode.GOING_AWAY, "server shutting down")
        status: asyncio.Task[None] | None = None
        try:
            conn.send(Welcome(hello.session, budget))
            # If the source left right after its hello, what it sent before leaving is queued
            # and still read: its frames are published, then its disconnect.
            with contextlib.suppress(*_GONE):
                await self._flush(ws, conn)
            reader = asyncio.create_task(self._source_reader(ws, conn, lease, budget))
            status = asyncio.create_task(self._source_status(ws, conn, lease))
            ended = asyncio.create_task(lease.ended.wait())
            await asyncio.wait({reader, ended}, return_when=asyncio.FIRST_COMPLETED)
            if not reader.done():  # shutdown or preemption
                reader.cancel()
                if conn.is_open:
                    conn.send(Status(False, 0.0, message=lease.end_reason))
                    if lease.end_code != CloseCode.NORMAL:  # PROTOCOL.md §5: error, then close
                        conn.fail(lease.end_code, lease.end_reason)
                await self._close(ws, conn, "source", lease.end_code, lease.end_reason)
            else:
                ended.cancel()
                reason = reader.result()
                if conn.close_code is not None or reason != "disconnected":
                    await self._close(ws, conn, "source")
        except _GONE:
            pass
        finally:
            if status is not None:
                status.cancel()
            st.hub.detach_source(lease)
            if st.recorder is not None:
                st.recorder.finish(lease.id)

    async def _source_status(
        self, ws: WebSocket, conn: ServerConnection, lease: SourceLease
    ) -> None:
        """The session's ``status`` to its source: at once, then whenever its viewers change,
        at most one every :data:`SOURCE_STATUS_EVERY` seconds (PROTOCOL.md §3.7)."""
        with contextlib.suppress(*_GONE):
            while conn.is_open and lease.active:
                lease.status_changed.clear()
                conn.send(lease.session.status())
                await self._flush(ws, conn)
                await asyncio.sleep(SOURCE_STATUS_EVERY)
                await lease.status_changed.wait()

    async def _source_reader(
        self, ws: WebSocket, conn: ServerConnection, lease: SourceLease, budget: float
    ) -> str:
        direct = _direct_writer(ws) if self.state.config.direct_io else None
        if direct is not None:
            lease.io = "direct"
            return await self._source_direct(ws, conn, lease, budget, direct)
        idle = self.state.config.source_idle_timeout
        loop = asyncio.get_running_loop()
        # One deadline for the whole stream, pushed forward only when it comes within ``idle``
        # of now: the source is cut off idle..1.25 x idle after its last message, without a
        # timer armed and cancelled for every frame.
        try:
            async with asyncio.timeout_at(loop.time() + 1.25 * idle) as deadline:
                return await self._source_frames(ws, conn, lease, budget, deadline, idle)
        except TimeoutError:
            conn.fail(CloseCode.GOING_AWAY, f"no frame for {idle:g} s")
            return "idle"

    def _source_handler(
        self, conn: ServerConnection, lease: SourceLease, budget: float
    ) -> Callable[[bytes], str | None]:
        """What to do with one binary message of a source: None to go on, else why to stop.

        Shared by both read paths: decode and check it (``conn``), drop frames over the rate
        budget (closing a flooding source), publish, record.
        """
        st = self.state
        session = lease.session
        limiter = RateLimiter(budget, burst=max(5.0, budget))
        recorder = st.recorder
        hub = st.hub
        # A recording carries the rate the source announced, not the server's capped budget:
        # a 200 fps capture recorded "at 120" would replay 1.67 x too slow.
        hello = conn.hello
        source_fps = hello.fps if isinstance(hello, SourceHello) else lease.fps

        def handle(data: bytes) -> str | None:
            try:
                conn.receive_data(data)
            except WireError as exc:
                log.info(
                    "protocol fault role=source session=%s code=%d error=%s",
                    session.name,
                    exc.close_code,
                    exc,
                )
                return "protocol"
            for event in conn.events_received():
                if isinstance(event, FapMessage):
                    now = time.monotonic()
                    if not limiter.allow(now):
                        session.count_rate_dropped()
                        if limiter.abusive:
                            log.warning(
                                "source closed session=%s reason=rate budget=%.0f",
                                session.name,
                                budget,
                            )
                            conn.fail(
                                CloseCode.POLICY_VIOLATION,
                                f"frames far above the declared rate ({budget:g}/s)",
                            )
                            return "rate"
                        continue
                    if not hub.publish(lease, event.frame, now, event.wire):
                        return "superseded"
                    if recorder is not None:
                        recorder.record(
                            lease.id, session.name, source_fps, event.frame, time.time()
                        )
                elif isinstance(event, Bye):
                    return "bye"
            return None

        return handle

    async def _source_direct(
        self,
        ws: WebSocket,
        conn: ServerConnection,
        lease: SourceLease,
        budget: float,
        direct: DirectWriter,
    ) -> str:
        """The source read path below ASGI: frames are handled as the protocol parses them.

        Saves, per frame, the ASGI queue, a task wake-up and Starlette's receive. The ASGI
        ``receive`` is still read for what the direct path leaves to it (a text message, the
        disconnect). The idle timeout is a deadline checked when it could have passed, not a
        timer per frame.
        """
        loop = asyncio.get_running_loop()
        idle = self.state.config.source_idle_timeout
        handle = self._source_handler(conn, lease, budget)
        ended: asyncio.Future[str] = loop.create_future()
        last = loop.time()

        def on_message(data: bytes) -> None:
            nonlocal last
            if ended.done():
                return  # stopping: what still arrives is dropped, as the ASGI path would
            last = loop.time()
            try:
                reason = handle(data)
            except Exception:  # runs inside the protocol's data_received: never let it escape
                log.exception("source frame failed session=%s", lease.session.name)
                conn.fail(CloseCode.INTERNAL_ERROR, "internal error")
                reason = "error"
            if reason is not None:
                ended.set_result(reason)

        watch: asyncio.Future[Message] | None = None
        try:
            for message in direct.receive_directly(on_message):
                if ended.done():
                    break
                data = message.get("bytes")
                if message["type"] == "websocket.receive" and data is not None:
                    on_message(data)
                else:
                    ended.set_result(self._asgi_event(ws, conn, message))
            while not ended.done():
                if watch is None:
                    watch = asyncio.ensure_future(ws.receive())
                left = last + idle - loop.time()
                if left <= 0:
                    conn.fail(CloseCode.GOING_AWAY, f"no frame for {idle:g} s")
                    return "idle"
                waiting: set[asyncio.Future[Any]] = {ended, watch}
                await asyncio.wait(waiting, timeout=left, return_when=FIRST_COMPLETED)
                if watch.done() and not ended.done():
                    ended.set_result(self._asgi_event(ws, conn, watch.result()))
                    watch = None
            return ended.result()
        finally:
            direct.stop_receiving()
            if watch is not None and not watch.done():
                watch.cancel()

    def _asgi_event(self, ws: WebSocket, conn: ServerConnection, message: Message) -> str:
        """A source's ASGI event other than a binary message: why the reader stops."""
        if message["type"] == "websocket.disconnect":
            conn.connection_lost()
            code = message.get("code")
            if code in TRANSPORT_FAULTS:
                log.info("protocol fault role=source peer=%s code=%d", _peer(ws), code)
                self.state.metrics.ws_closed.labels("source", str(code)).inc()
            return "disconnected"
        try:
            conn.receive_text(message.get("text") or "")
        except WireError as exc:
            log.info("protocol fault role=source code=%d error=%s", exc.close_code, exc)
        return "protocol"

    async def _source_frames(
        self,
        ws: WebSocket,
        conn: ServerConnection,
        lease: SourceLease,
        budget: float,
        deadline: asyncio.Timeout,
        idle: float,
    ) -> str:
        """The ASGI read path (``direct_io`` off, or a server without the direct writer)."""
        handle = self._source_handler(conn, lease, budget)
        loop = asyncio.get_running_loop()
        while True:
            when = deadline.when()
            now = loop.time()
            if when is not None and when - now < idle:
                deadline.reschedule(now + 1.25 * idle)
            message = await ws.receive()
            data = message.get("bytes")
            if message["type"] != "websocket.receive" or data is None:
                return self._asgi_event(ws, conn, message)
            reason = handle(data)
            if reason is not None:
                return reason

    # -- viewers ------------------------------------------------------------------------------
    async def _viewer(self, ws: WebSocket, joining: _Joining) -> None:
        st = self.state
        conn = ServerConnection(Role.VIEWER, max_size=st.config.max_message_bytes)
        hello = await self._hello(ws, conn, "viewer")
        if not isinstance(hello, ViewerHello):
            return
        if self._bad_id(conn, hello.session):
            await self._close(ws, conn, "viewer")
            return
        try:
            st.auth.check_viewer(hello.session, hello.token, _host(ws))
        except AuthError as exc:
            log.warning(
                "viewer refused session=%s peer=%s reason=%s", hello.session, _peer(ws), exc
            )
            conn.fail(CloseCode.POLICY_VIOLATION, str(exc))
            await self._close(ws, conn, "viewer")
            return
        face_id = hello.mesh or st.faces.default_id or ""
        entry = st.faces.get(face_id)
        if entry is None or entry.state == "failed":
            conn.fail(CloseCode.POLICY_VIOLATION, st.faces.unknown(face_id))
            await self._close(ws, conn, "viewer")
            return
        face = entry.face
        if face is None or entry.state != "ready":
            conn.fail(CloseCode.TRY_AGAIN_LATER, f"mesh {face_id!r} is still loading")
            await self._close(ws, conn, "viewer")
            return
        try:
            conn.send(
                MeshInfo(
                    mesh=face_id,
                    vertices=face.vertex_count,
                    codec=hello.codec,
                    step=step_for(face.bbox_diagonal),
                    bbox_diagonal=face.bbox_diagonal,
                    compact=hello.compact,
                    faces=tuple(st.faces.ready_ids()),
                    semantics=face.semantics.name,
                )
            )
            await self._flush(ws, conn)
            if hello.compact:
                data, _ = await asyncio.to_thread(entry.cached, "operator", operator_bytes)
                await ws.send_bytes(data)
            viewer = st.hub.add_viewer(
                hello.session, face_id, hello.codec, hello.compact, _peer(ws)
            )
            joining.done()  # the session counts it now
            if st.hub.closing:  # the shutdown began while the operator was built
                viewer.mailbox.close(CloseCode.GOING_AWAY, "server shutting down")
        except HubFullError as exc:
            conn.fail(CloseCode.TRY_AGAIN_LATER, str(exc))
            await self._close(ws, conn, "viewer")
            return
        except _GONE:
            return
        try:
            await self._serve_viewer(ws, conn, viewer)
        finally:
            st.hub.remove_viewer(viewer)

    async def _serve_viewer(self, ws: WebSocket, conn: ServerConnection, viewer: Viewer) -> None:
        box = viewer.mailbox
        # Frames skip Starlette's WebSocket.send (state checks and an exception wrapper per
        # send) and go to the ASGI send it wraps; what that raises for a peer that is gone
        # (OSError, RuntimeError) is in _GONE like Starlette's own WebSocketDisconnect.
        send = ws._send
        direct = _direct_writer(ws)
        sender = asyncio.create_task(self._viewer_sender(send, viewer, direct))
        reader = asyncio.create_task(self._viewer_reader(ws, conn))
        box.writer = functools.partial(_write_now, send)
        if direct is not None and self.state.config.direct_io:
            box.direct = direct.write
        try:
            await asyncio.wait({sender, reader}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            # No direct writes once the sender is gone or the close begins.
            box.writer = None
            box.direct = None
            if not sender.done():
                sender.cancel()
            if not reader.done():
                reader.cancel()
        if sender.done() and not sender.cancelled() and sender.exception() is None:
            # The mailbox was closed (shutdown) and drained: close with its code.
            if box.close_code != CloseCode.NORMAL:  # PROTOCOL.md §5: error, then close
                conn.fail(box.close_code, box.close_reason)
            await self._close(ws, conn, "viewer", box.close_code, box.close_reason)
        elif reader.done() and not reader.cancelled() and reader.result():
            await self._close(ws, conn, "viewer")

    async def _viewer_sender(self, send: Send, viewer: Viewer, direct: DirectWriter | None) -> None:
        """Send what the mailbox holds while the fan-out cannot write directly (see Mailbox).

        A send that waits longer than ``viewer_stall_timeout`` for the socket to take bytes
        means the viewer stopped reading: with the direct writer the connection is aborted
        (``close`` would wait for that same buffer), and :class:`ViewerStalled` ends the task.
        Without it (another ASGI server) the send just waits, as ASGI allows nothing else.
        """
        box = viewer.mailbox
        session = viewer.session
        stall = self.state.config.viewer_stall_timeout if direct is not None else None
        shared = direct if self.state.config.direct_io else None
        while True:
            item = await box.get()
            if item is None:
                return
            try:
                async with asyncio.timeout(stall):
                    if isinstance(item, Packet):
                        if not await _write_shared(shared, item):
                            await send({"type": "websocket.send", "bytes": item.data})
                        session.sent(viewer, item)
                    elif isinstance(item, bytes):
                        await send({"type": "websocket.send", "bytes": item})
                    else:
                        await item  # a direct write that met back-pressure: finish it first
            except TimeoutError:
                assert direct is not None
                log.warning(
                    "viewer stalled session=%s peer=%s buffered=%d: aborting after %g s",
                    session.name,
                    viewer.peer,
                    direct.buffered,
                    stall,
                )
                self.state.metrics.ws_closed.labels("viewer", "stalled").inc()
                direct.abort()
                raise ViewerStalled(viewer.peer) from None

    async def _viewer_reader(self, ws: WebSocket, conn: ServerConnection) -> bool:
        """Read until the viewer leaves; True when the server should close (bye, fault)."""
        while True:
            try:
                if not await self._receive(ws, conn, None, "viewer"):
                    return False
            except WireError as exc:
                log.info(
                    "protocol fault role=viewer peer=%s code=%d error=%s",
                    _peer(ws),
                    exc.close_code,
                    exc,
                )
                return True
            for event in conn.events_received():
                if isinstance(event, Bye):
                    return True


async def _write_shared(direct: DirectWriter | None, packet: Packet) -> bool:
    """Write ``packet``'s pre-framed bytes once the transport takes writes; False when the
    ASGI send must do it (no direct writer, not framed, the connection closing).

    The framed bytes are one object shared by every viewer of the output: a slow viewer that
    writes them holds a reference in its transport's buffer, not a copy framed for it alone
    (12 stalled viewers of a 100 MB frame held 12 copies that way).
    """
    framed = packet.framed
    if direct is None or framed is None:
        return False
    await direct.writable()
    return direct.write(framed)


def _write_now(send: Send, data: bytes) -> Awaitable[None] | None:
    """Send ``data`` with the ASGI ``send`` right now, without a task switch.

    Runs the ``send`` coroutine up to its first suspension in the caller (the session's fan-out).
    With uvicorn's websockets-sansio protocol a ``websocket.send`` frames the bytes and writes
    them to the transport without suspending, unless the transport is paused (its write buffer
    over the high-water mark, a slow reader). Returns None when the coroutine ran to its end (the
    frame is written); otherwise it is suspended on what it waits for, and the returned awaitable
    finishes it in the task that awaits it (the viewer's sender), exactly as if that task had run
    it from the start. Raises what ``send`` raises (the peer is gone).
    """
    coro = send({"type": "websocket.send", "bytes": data})
    if not isinstance(coro, CoroutineType):  # exact type: no ABC check per send
        return coro  # not steppable by hand: the sender awaits it
    try:
        waiting = coro.send(None)
    except StopIteration:
        return None
    return _Resume(coro, waiting)


class _Resume:
    """The rest of a coroutine that was stepped by hand and suspended on ``waiting``.

    Awaiting it hands ``waiting`` (a future, or None for a bare yield) to the awaiting task,
    then drives the coroutine as that task would: values sent and exceptions thrown in
    (cancellation) are passed on, so the coroutine's own clean-up runs as usual. Never awaited
    (the sender was cancelled first), it is closed when collected, which runs that clean-up too.
    """

    __slots__ = ("_coro", "_waiting")

    def __init__(self, coro: Coroutine[Any, Any, None], waiting: Any) -> None:
        self._coro = coro
        self._waiting = waiting

    def __await__(self) -> Generator[Any, Any, None]:
        coro, waiting = self._coro, self._waiting
        while True:
            try:
                value = yield waiting
            except GeneratorExit:
                coro.close()
                raise
            except BaseException as exc:
                try:
                    waiting = coro.throw(exc)
                except StopIteration:
                    return
                continue
            try:
                waiting = coro.send(value)
            except StopIteration:
                return


class ViewerStalled(Exception):
    """The viewer's socket took nothing for ``viewer_stall_timeout``; it was aborted."""


def _direct_writer(ws: WebSocket) -> DirectWriter | None:
    extensions = ws.scope.get("extensions") or {}
    writer = extensions.get(DIRECT_WRITER)
    return writer if isinstance(writer, DirectWriter) else None


def _host(ws: WebSocket) -> str | None:
    return ws.client.host if ws.client is not None else None


def _peer(ws: WebSocket) -> str:
    client = ws.client
    return f"{client.host}:{client.port}" if client is not None else "?"
