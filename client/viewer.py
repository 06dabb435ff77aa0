"""Asyncio viewer: connects to ``/ws/viewer``, receives ``mesh_info`` then per-frame vertex deltas.

Example::

    async with ViewerClient("ws://127.0.0.1:8765", "demo") as viewer:  # compact=True: §7
        geometry = await viewer.geometry()          # neutral (V, 3) + triangles, over HTTP
        async for update in viewer:
            posed = geometry.vertices + update.deltas
            print(update.number, update.latency)

Each :class:`ViewerUpdate` carries the decoded (V, 3) float32 deltas (mesh units, from the
neutral face), whichever way they travelled:

* delta mode (default): the server deforms and streams ``delta`` frames in ``codec``;
* compact mode (``ViewerClient(..., compact=True)``, PROTOCOL.md §7): the server sends the sparse
  deformation ``operator`` once, then relays the source's ``fap`` frames (a few hundred bytes at
  any vertex count), and :class:`~client.compact.CompactDeformer` deforms each one here. The
  client downloads the neutral geometry while connecting (the rigid head/eye rotations need
  it), so :meth:`ViewerClient.geometry` then costs nothing. A server that answers a compact
  hello with ``mesh_info.compact = false`` streams deltas, and the client takes those.

``latency`` is ``time.time()`` at receipt minus the frame's source timestamp
(Unix seconds stamped by the source), i.e. source → server → viewer; it is only meaningful when
source and viewer share a clock (the same machine, or NTP-synced hosts), and is None when the
source stamps frames with something other than Unix time (a file's or an animation's own frame
time). ``server_latency`` uses the server's stamp taken when it deformed the frame instead
(None in compact mode: the server relays FAP frames without a stamp of its own).

Counters: ``received`` frames, ``gaps`` (frame numbers skipped between consecutive frames: drops
the viewer saw, by the server's latest-frame policy or the network), ``reconnects`` and bytes.
A frame number going backwards (the source restarted or looped) resets the gap baseline rather
than counting a gap, and so does a reconnect (the outage shows in ``reconnects``).

On a lost connection the client reconnects with back-off and continues the iteration (a fresh
``mesh_info`` replaces :attr:`ViewerClient.mesh_info`; a compact client asks for, and waits for,
a fresh ``operator``); handshakes refused for a reason retrying cannot fix raise
:class:`~client.source.ServerRefused` and are never retried (see
:func:`~client.source.is_fatal`); "try again later" (1013) is retried. The delays start over
only once a connection has carried a frame or lasted :data:`~client.source.STABLE_CONNECTION`
seconds. The first frame of a connection (the session's held pose) gives no latency sample,
and is not yielded again when it is the frame last seen before a reconnect.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
import urllib.error
import urllib.request
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self
from urllib.parse import quote

import msgpack
import numpy as np
from numpy.typing import NDArray
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from client.backoff import Backoff, BackoffPolicy
from client.compact import CompactDeformer
from client.errors import ConnectError
from client.source import (
    INITIAL_ATTEMPTS,
    STABLE_CONNECTION,
    ServerRefused,
    connect_with_retry,
    endpoint_url,
    http_base,
    is_fatal,
    open_websocket,
    refusal_error,
    retryable_on_reconnect,
)
from protocol.codecs import decode_deltas
from protocol.compact_operator import CompactOperator
from protocol.errors import CloseCode, WireError
from protocol.messages import (
    Bye,
    Codec,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    Status,
    ViewerHello,
)
from protocol.wire import decode, encode, unpack

log = logging.getLogger(__name__)

GEOMETRY_TIMEOUT = 30.0
"""Seconds allowed for the geometry download."""

MAX_GEOMETRY_BYTES = 512 * 1024 * 1024

OPERATOR_TIMEOUT = 60.0
"""Seconds a compact client waits for the ``operator`` after ``mesh_info`` (the server builds it
once per face, in a worker thread)."""

MAX_SERVER_MESSAGE_BYTES = 256 * 1024 * 1024
"""Largest message a compact client accepts (PROTOCOL.md §1: the operator of a large mesh)."""

OFFLOAD_VERTICES = 20_000
"""Compact frames of meshes with at least this many vertices deform in a worker thread (about a
millisecond and up per frame), keeping the event loop free."""

PLAUSIBLE_CLOCK_SKEW = 86_400.0
"""A source timestamp further than this from ``time.time()`` is not a Unix time (a file's or an
animation's own frame time): no source latency is computed from it."""


@dataclass(frozen=True, slots=True)
class ViewerUpdate:
    """One received frame.

    Attributes:
        number: the source's frame number.
        deltas: (V, 3) float32 displacements from the neutral face, mesh units; None only when
            the client was created with ``decode=False`` (load testing).
        latency: seconds from the source timestamp to receipt (None if the source sent none,
            and for the first frame of each connection: the session's held pose, as old
            as the source's last frame).
        server_latency: seconds from the server's deform stamp to receipt (None for compact
            frames, which carry the source's stamp only).
        received_at: ``time.time()`` at receipt (wall clock: for latencies).
        nbytes: size of the WebSocket message.
        mesh: id of the face the deltas are for (``mesh_info.mesh`` of the connection that
            carried the frame): after a reconnect it may be another face, with another V, so
            a caller holding neutral geometry must check it (and fetch the new one).
        received_mono: ``time.monotonic()`` at receipt (for rates and stalls: a wall-clock
            step must not change them).
    """

    number: int
    deltas: NDArray[np.float32] | None
    latency: float | None
    server_latency: float | None
    received_at: float
    nbytes: int
    mesh: str = ""
    received_mono: float = 0.0


@dataclass(frozen=True, slots=True)
class Geometry:
    """The neutral mesh a session's deltas apply to.

    Attributes:
        mesh: mesh id.
        vertices: (V, 3) float32 neutral positions, mesh units.
        triangles: (F, 3) int32 vertex indices.
    """

    mesh: str
    vertices: NDArray[np.float32]
    triangles: NDArray[np.int32]


@dataclass(slots=True)
class ViewerCounters:
    """Counters of one :class:`ViewerClient` (monotonic over its life)."""

    received: int = 0
    gaps: int = 0
    reconnects: int = 0
    bytes_received: int = 0
    undecodable: int = 0
    latency_last: float | None = None
    latency_max: float = 0.0
    latency_sum: float = 0.0
    latency_count: int = 0

    @property
    def latency_mean(self) -> float | None:
        """Mean source → viewer latency in seconds over frames that carried a Unix stamp."""
        return self.latency_sum / self.latency_count if self.latency_count else None

    def add_latency(self, seconds: float) -> None:
        self.latency_last = seconds
        self.latency_max = max(self.latency_max, seconds)
        self.latency_sum += seconds
        self.latency_count += 1


def _array(value: Any, dtype: str, width: int, what: str) -> NDArray[Any]:
    """A (N, width) array from little-endian binary, a nested list or a flat list."""
    try:
        if isinstance(value, bytes | bytearray | memoryview):
            if len(value) % (np.dtype(dtype).itemsize * width):
                raise ValueError(f"{len(value)} bytes is not a whole number of rows")
            array = np.frombuffer(value, dtype=dtype)
        else:
            array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ConnectError(f"geometry {what} is not numeric: {exc}") from exc
    if array.ndim == 1 and array.size % width == 0:
        array = array.reshape(-1, width)
    if array.ndim != 2 or array.shape[1] != width:
        raise ConnectError(f"geometry {what} must be (N, {width}), got {array.shape}")
    return np.ascontiguousarray(array)


def parse_geometry(mesh: str, document: Any) -> Geometry:
    """A :class:`Geometry` from the decoded ``GET /api/meshes/{id}/geometry`` document.

    The server sends one msgpack map with ``positions`` (V×3 little-endian float32 bytes) and
    ``indices`` (F×3 little-endian uint32 bytes); nested or flat lists (JSON) are accepted too,
    as are the key names ``vertices`` and ``triangles``/``faces``.
    """
    if not isinstance(document, dict):
        raise ConnectError(f"geometry of {mesh!r} is not a map")
    verts = next((document[k] for k in ("positions", "vertices") if k in document), None)
    tris = next((document[k] for k in ("indices", "triangles", "faces") if k in document), None)
    if verts is None or tris is None:
        keys = sorted(map(str, document))
        raise ConnectError(f"geometry of {mesh!r} lacks positions/indices (keys: {keys})")
    vertices = _array(verts, "<f4", 3, "positions").astype(np.float32)
    triangles = _array(tris, "<u4" if isinstance(tris, bytes) else "<i8", 3, "indices")
    if not np.isfinite(vertices).all():
        raise ConnectError(f"geometry of {mesh!r} has non-finite vertices")
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise ConnectError(f"geometry of {mesh!r} has triangle indices outside 0..V-1")
    return Geometry(mesh, vertices, triangles.astype(np.int32))


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Refuses redirects: the request carries the viewer token, which must go to the server
    it was given for and nowhere a redirect points."""

    def redirect_request(
        self, req: Any, fp: Any, code: int, msg: str, headers: Any, newurl: str
    ) -> None:
        raise urllib.error.HTTPError(
            req.full_url, code, f"redirected to {newurl}; not followed", headers, fp
        )


LOOPBACK_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}), _NoRedirect())
"""HTTP as the WebSocket side does it (``proxy=None``): straight to the server, whatever
``http_proxy`` says, and no redirects."""


def fetch_geometry_sync(base: str, mesh: str, token: str | None = None) -> Geometry:
    """Blocking GET of a mesh's neutral geometry (run it in a thread from async code)."""
    url = f"{base}/api/meshes/{quote(mesh, safe='')}/geometry"
    request = urllib.request.Request(
        url, headers={"Accept": "application/msgpack, application/json"}
    )
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with LOOPBACK_OPENER.open(request, timeout=GEOMETRY_TIMEOUT) as response:
            body = response.read(MAX_GEOMETRY_BYTES + 1)
            content_type = response.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        raise ConnectError(f"GET {url}: HTTP {exc.code} {exc.reason}") from exc
    except (urllib.error.URLError, OSError) as exc:
        raise ConnectError(f"GET {url}: {exc}") from exc
    if len(body) > MAX_GEOMETRY_BYTES:
        raise ConnectError(f"GET {url}: geometry larger than {MAX_GEOMETRY_BYTES} bytes")
    try:
        if "json" in content_type:
            document = json.loads(body)
        else:
            document = msgpack.unpackb(body, raw=False, strict_map_key=False)
    except ValueError as exc:
        raise ConnectError(f"GET {url}: unreadable {content_type or 'body'} ({exc})") from exc
    return parse_geometry(mesh, document)


class ViewerClient:
    """A viewer of one session. Use as ``async with ViewerClient(...) as viewer``.

    Args:
        url: server base (``ws://127.0.0.1:8765``) or the ``/ws/viewer`` endpoint.
        session: session id to watch.
        mesh: mesh id among the session's faces (None = the session's default).
        codec: requested delta codec (``f32``, ``q16``, ``q16z``); unused in compact mode.
        token: viewer token, when required.
        compact: ask for compact mode (operator once, then FAP frames deformed locally).
        decode: decode payloads into (V, 3) arrays (False: only count them, for load tests;
            a compact client then neither downloads the geometry nor decodes the operator).
        reconnect: reconnect on loss with back-off (False: end the iteration on loss).
        backoff: the back-off policy.
    """

    def __init__(
        self,
        url: str,
        session: str,
        mesh: str | None = None,
        codec: str = "q16z",
        token: str | None = None,
        *,
        compact: bool = False,
        decode: bool = True,
        reconnect: bool = True,
        backoff: BackoffPolicy | None = None,
    ) -> None:
        self.url = endpoint_url(url, "viewer")
        self.http = http_base(url)
        self.session = session
        self.token = token
        try:
            codec_ = Codec(codec)
        except ValueError:
            raise ConnectError(f"{codec!r} is not a codec (f32, q16, q16z)") from None
        self.hello = ViewerHello(session, mesh, codec_, token, compact)
        self.decode = decode
        self.reconnect = reconnect
        self.counters = ViewerCounters()
        self.mesh_info: MeshInfo | None = None
        self.status: Status | None = None
        self.last_error: ErrorMessage | None = None
        self._backoff = Backoff(backoff or BackoffPolicy())
        self._ws: ClientConnection | None = None
        self._last_number: int | None = None
        self._before_reconnect: int | None = None
        """The last frame number of the previous connection (its held pose comes again)."""
        self._held_pose_next = False
        """The next frame is the session's held pose, sent on join: an old frame."""
        self._connected_at = 0.0
        self._carried = False
        """The current connection has delivered a frame (a working link)."""
        self._closing = False
        self._geometry: Geometry | None = None
        self._deformer: CompactDeformer | None = None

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

    @property
    def compact(self) -> bool:
        """True when the current connection is in compact mode (the server agreed to it)."""
        return self.mesh_info is not None and self.mesh_info.compact

    async def connect(self) -> MeshInfo:
        """Open the connection and wait for ``mesh_info`` (one attempt).

        In compact mode (with ``decode``) it also waits for the ``operator`` and has the
        neutral geometry, so the first ``fap`` frame can be deformed.
        """
        max_size = MAX_SERVER_MESSAGE_BYTES if self.hello.compact else None
        ws, reply = await open_websocket(self.url, self.hello, max_size=max_size)
        if not isinstance(reply, MeshInfo):
            await ws.close()
            raise ServerRefused(self.url, f"expected mesh_info, got {type(reply).__name__}")
        self._deformer = None
        if reply.compact and not self.hello.compact:
            await ws.close(CloseCode.PROTOCOL_ERROR, "compact mode was not asked for")
            raise ServerRefused(
                self.url,
                "server answered compact mode to a delta hello",
                close_code=CloseCode.PROTOCOL_ERROR,
            )
        if self.hello.compact and not reply.compact:
            await ws.close(CloseCode.PROTOCOL_ERROR, "compact mode was asked for")
            raise ServerRefused(
                self.url,
                "server answered delta mode to a compact hello (mesh_info must answer the "
                "hello, PROTOCOL.md §4)",
                close_code=CloseCode.PROTOCOL_ERROR,
            )
        if not reply.compact and reply.codec != self.hello.codec:
            await ws.close(CloseCode.INVALID_PAYLOAD, "codec not the one asked for")
            raise ServerRefused(
                self.url,
                f"server answered codec {reply.codec.value} to a {self.hello.codec.value} hello",
                close_code=CloseCode.INVALID_PAYLOAD,
            )
        if reply.compact and self.decode:
            try:
                self._deformer = await self._compact_setup(ws, reply)
            except BaseException:
                await ws.close()
                raise
        self.mesh_info = reply
        self._ws = ws
        if self._last_number is not None:
            self._before_reconnect = self._last_number
        self._last_number = None
        self._held_pose_next = True
        self._connected_at = time.monotonic()
        self._carried = False
        return reply

    async def _compact_setup(self, ws: ClientConnection, info: MeshInfo) -> CompactDeformer:
        """The deformer for this connection: its ``operator`` plus the neutral geometry."""
        # The geometry download overlaps the operator transfer (both can be large).
        download = asyncio.create_task(self._geometry_of(info))
        try:
            operator = await self._await_operator(ws, info)
        except BaseException:
            download.cancel()
            with contextlib.suppress(BaseException):  # retrieved; the operator error wins
                await download
            raise
        geometry = await download
        try:
            return CompactDeformer(operator, geometry.vertices)
        except ConnectError as exc:
            raise ServerRefused(self.url, str(exc)) from exc

    async def _await_operator(self, ws: ClientConnection, info: MeshInfo) -> CompactOperator:
        """Read until the ``operator`` (statuses on the way are kept)."""
        try:
            async with asyncio.timeout(OPERATOR_TIMEOUT):
                while True:
                    try:
                        data = await ws.recv()
                    except ConnectionClosed as exc:
                        raise self._closed(exc, "before sending the compact operator") from exc
                    if isinstance(data, str):
                        raise ServerRefused(self.url, "server sent a text frame; v1 is binary")
                    self.counters.bytes_received += len(data)
                    try:
                        msg = decode(data)
                    except WireError as exc:
                        await ws.close(exc.close_code, "unreadable compact operator")
                        raise ServerRefused(
                            self.url,
                            f"unreadable compact operator: {exc}",
                            close_code=exc.close_code,
                        ) from exc
                    if isinstance(msg, CompactOperator):
                        if msg.vertices != info.vertices:
                            raise ServerRefused(
                                self.url,
                                f"the operator is for {msg.vertices} vertices, mesh_info "
                                f"announced {info.vertices}",
                            )
                        return msg
                    if isinstance(msg, Status):
                        self.status = msg
                    elif isinstance(msg, ErrorMessage):
                        self.last_error = msg
                        raise refusal_error(self.url, msg)
                    elif isinstance(msg, Bye):
                        raise ConnectError(f"{self.url}: server said bye ({msg.reason})")
                    else:
                        await ws.close(CloseCode.PROTOCOL_ERROR, "expected the operator")
                        raise ServerRefused(
                            self.url,
                            f"expected the compact operator after mesh_info, got "
                            f"{type(msg).__name__}",
                            close_code=CloseCode.PROTOCOL_ERROR,
                        )
        except TimeoutError:
            raise ConnectError(
                f"{self.url}: no compact operator within {OPERATOR_TIMEOUT:g} s of mesh_info"
            ) from None

    def _closed(self, exc: ConnectionClosed, when: str) -> ConnectError:
        frame = exc.rcvd
        if frame is not None and is_fatal(frame.code):
            return ServerRefused(self.url, frame.reason or "no reason", close_code=frame.code)
        detail = f"{frame.code}: {frame.reason}" if frame is not None else "no close frame"
        return ConnectError(f"{self.url}: connection closed {when} ({detail})")

    async def _geometry_of(self, info: MeshInfo) -> Geometry:
        cached = self._geometry
        # The same mesh id and size on a reconnect: the neutral face is the one already held.
        if (
            cached is not None
            and cached.mesh == info.mesh
            and len(cached.vertices) == info.vertices
        ):
            return cached
        geometry = await asyncio.to_thread(fetch_geometry_sync, self.http, info.mesh, self.token)
        if len(geometry.vertices) != info.vertices:
            raise ConnectError(
                f"geometry of {info.mesh!r} has {len(geometry.vertices)} vertices, "
                f"mesh_info announced {info.vertices}"
            )
        self._geometry = geometry
        return geometry

    async def geometry(self) -> Geometry:
        """The neutral mesh of the current ``mesh_info`` (HTTP in a worker thread, or the copy
        a compact connection already downloaded)."""
        info = self.mesh_info
        if info is None:
            raise ConnectError(f"{self.url}: geometry() before connect()")
        return await self._geometry_of(info)

    def __aiter__(self) -> AsyncIterator[ViewerUpdate]:
        return self.updates()

    async def updates(self) -> AsyncIterator[ViewerUpdate]:
        """Received frames, across reconnects, until :meth:`close` (or loss without reconnect)."""
        while not self._closing:
            if self._ws is None and (not self.reconnect or not await self._reconnect()):
                return
            ws = self._ws
            assert ws is not None
            try:
                data = await ws.recv()
            except ConnectionClosed as exc:
                self._ws = None
                frame = exc.rcvd
                if frame is not None and is_fatal(frame.code):
                    raise ServerRefused(
                        self.url, frame.reason or "no reason", close_code=frame.code
                    ) from exc
                if self._closing:
                    return
                if self._carried or time.monotonic() - self._connected_at >= STABLE_CONNECTION:
                    self._backoff.reset()  # it was a working link: start the delays over
                log.info("%s: connection lost (%s)", self.url, exc)
                continue
            if isinstance(data, str):
                continue
            update = await self._handle(data)
            if update is not None:
                yield update

    async def _handle(self, data: bytes) -> ViewerUpdate | None:
        now = time.time()
        self.counters.bytes_received += len(data)
        if self.decode:
            try:
                msg = decode(data)
            except WireError as exc:
                self.counters.undecodable += 1
                log.warning("%s: unreadable message: %s", self.url, exc)
                return None
            if isinstance(msg, DeltaFrame):
                deltas = self._decode_delta(msg)
                if deltas is None:
                    return None
                return self._update(msg.number, msg.source_time, msg.server_time, deltas, now, data)
            if isinstance(msg, FapMessage):
                deltas = await self._deform(msg)
                if deltas is None:
                    return None
                frame = msg.frame
                return self._update(frame.number, frame.timestamp, None, deltas, now, data)
            if isinstance(msg, CompactOperator):
                self._replace_operator(msg)
            elif isinstance(msg, MeshInfo):
                self.mesh_info = msg
            elif isinstance(msg, Status):
                self.status = msg
            elif isinstance(msg, ErrorMessage):
                self.last_error = msg
                log.warning("%s: server error %d: %s", self.url, msg.code, msg.message)
            elif isinstance(msg, Bye):
                log.info("%s: server said bye (%s)", self.url, msg.reason)
            return None
        # Load-test path: read only the header fields; full validation costs more than the
        # server's own per-viewer send and would make the client the bottleneck.
        try:
            obj = unpack(data)
        except WireError:
            self.counters.undecodable += 1
            return None
        kind = obj.get("type")
        if kind == "delta":
            number, t_src, t_srv = obj.get("n"), obj.get("t_src"), obj.get("t_srv")
            if not isinstance(t_srv, int | float):
                self.counters.undecodable += 1
                return None
            server_time: float | None = float(t_srv)
        elif kind == "fap":
            number, t_src, server_time = obj.get("n"), obj.get("t"), None
        else:
            return None
        if not isinstance(number, int) or isinstance(number, bool):
            self.counters.undecodable += 1
            return None
        source_time = float(t_src) if isinstance(t_src, int | float) else None
        return self._update(number, source_time, server_time, None, now, data)

    def _decode_delta(self, msg: DeltaFrame) -> NDArray[np.float32] | None:
        info = self.mesh_info
        assert info is not None
        try:
            return decode_deltas(msg.codec, msg.payload, info.vertices, info.step)
        except WireError as exc:
            self.counters.undecodable += 1
            log.warning("%s: frame %d does not decode: %s", self.url, msg.number, exc)
            return None

    async def _deform(self, msg: FapMessage) -> NDArray[np.float32] | None:
        deformer = self._deformer
        if deformer is None:
            # Not a compact connection (or the operator never came): the frame means nothing.
            self.counters.undecodable += 1
            log.warning("%s: fap frame %d without a compact operator", self.url, msg.frame.number)
            return None
        if deformer.vertex_count >= OFFLOAD_VERTICES:
            return await asyncio.to_thread(deformer.deform, msg.frame)
        return deformer.deform(msg.frame)

    def _replace_operator(self, operator: CompactOperator) -> None:
        """A further ``operator`` on the same connection (v1 sends one): use it if it fits."""
        geometry = self._geometry
        if not self.compact or geometry is None or operator.vertices != len(geometry.vertices):
            self.counters.undecodable += 1
            log.warning("%s: unexpected compact operator ignored", self.url)
            return
        self._deformer = CompactDeformer(operator, geometry.vertices)

    def _update(
        self,
        number: int,
        source_time: float | None,
        server_time: float | None,
        deltas: NDArray[np.float32] | None,
        now: float,
        data: bytes,
    ) -> ViewerUpdate | None:
        held_pose, self._held_pose_next = self._held_pose_next, False
        if held_pose and number == self._before_reconnect:
            self._last_number = number
            return None  # the frame this viewer showed last, again: not a new frame
        last = self._last_number
        if last is not None and number > last + 1:
            self.counters.gaps += number - last - 1
        self._last_number = number
        self.counters.received += 1
        self._carried = True
        latency = None
        # The held pose is as old as the source's last frame: its age is not a latency.
        if (
            not held_pose
            and source_time is not None
            and abs(now - source_time) < PLAUSIBLE_CLOCK_SKEW
        ):
            latency = now - source_time
            self.counters.add_latency(latency)
        return ViewerUpdate(
            number=number,
            deltas=deltas,
            latency=latency,
            server_latency=None if server_time is None else now - server_time,
            received_at=now,
            nbytes=len(data),
            mesh=self.mesh_info.mesh if self.mesh_info is not None else "",
            received_mono=time.monotonic(),
        )

    async def _reconnect(self) -> bool:
        asked = 0.0  # the server's Retry-After, when its last refusal gave one
        while not self._closing:
            if self._backoff.exhausted:
                raise ConnectError(
                    f"{self.url}: gave up after {self._backoff.attempt} reconnect attempts"
                )
            await asyncio.sleep(max(self._backoff.next_delay(), asked))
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

    async def close(self) -> None:
        """Close the connection (idempotent); a running iteration ends."""
        self._closing = True
        ws, self._ws = self._ws, None
        if ws is not None:
            with contextlib.suppress(ConnectionClosed):
                await ws.send(encode(Bye("viewer closed")))
            await ws.close()
