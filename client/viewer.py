"""Asyncio viewer: connects to ``/ws/viewer``, receives ``mesh_info`` then vertex-delta frames.

Example::

    async with ViewerClient("ws://127.0.0.1:8765", "demo") as viewer:
        geometry = await viewer.geometry()          # neutral (V, 3) + triangles, over HTTP
        async for update in viewer:
            posed = geometry.vertices + update.deltas
            print(update.number, update.latency)

Each :class:`ViewerUpdate` carries the decoded (V, 3) float32 deltas (mesh units, from the
neutral face). ``latency`` is ``time.time()`` at receipt minus the frame's source timestamp
(Unix seconds stamped by the source), i.e. source → server → viewer; it is only meaningful when
source and viewer share a clock (the same machine, or NTP-synced hosts), and is None when the
source stamps frames with something other than Unix time (the built-in demo stamps animation
time). ``server_latency`` uses the server's stamp taken when it deformed the frame instead.

Counters: ``received`` frames, ``gaps`` (frame numbers skipped between consecutive frames: drops
the viewer saw, by the server's latest-frame policy or the network), ``reconnects`` and bytes.
A frame number going backwards (the source restarted or looped) resets the gap baseline rather
than counting a gap, and so does a reconnect (the outage shows in ``reconnects``).

On a lost connection the client reconnects with back-off and continues the iteration (a fresh
``mesh_info`` replaces :attr:`ViewerClient.mesh_info`); refused handshakes raise
:class:`~client.source.ServerRefused` and are never retried.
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

from protocol.codecs import decode_deltas
from protocol.errors import WireError
from protocol.messages import (
    Bye,
    Codec,
    DeltaFrame,
    ErrorMessage,
    MeshInfo,
    Status,
    ViewerHello,
    decode,
    encode,
    unpack,
)

from .backoff import Backoff, BackoffPolicy
from .errors import ConnectError
from .source import (
    FATAL_CLOSE_CODES,
    INITIAL_ATTEMPTS,
    ServerRefused,
    connect_with_retry,
    endpoint_url,
    http_base,
    open_websocket,
)

log = logging.getLogger(__name__)

GEOMETRY_TIMEOUT = 30.0
"""Seconds allowed for the geometry download."""

MAX_GEOMETRY_BYTES = 512 * 1024 * 1024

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
        latency: seconds from the source timestamp to receipt (None if the source sent none).
        server_latency: seconds from the server's send stamp to receipt.
        received_at: ``time.time()`` at receipt.
        nbytes: size of the WebSocket message.
    """

    number: int
    deltas: NDArray[np.float32] | None
    latency: float | None
    server_latency: float
    received_at: float
    nbytes: int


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


def fetch_geometry_sync(base: str, mesh: str, token: str | None = None) -> Geometry:
    """Blocking GET of a mesh's neutral geometry (run it in a thread from async code)."""
    url = f"{base}/api/meshes/{quote(mesh, safe='')}/geometry"
    request = urllib.request.Request(
        url, headers={"Accept": "application/msgpack, application/json"}
    )
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=GEOMETRY_TIMEOUT) as response:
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
        codec: requested delta codec (``f32``, ``q16``, ``q16z``).
        token: viewer token, when required.
        decode: decode payloads into (V, 3) arrays (False: only count them, for load tests).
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
        self.hello = ViewerHello(session, mesh, codec_, token)
        self.decode = decode
        self.reconnect = reconnect
        self.counters = ViewerCounters()
        self.mesh_info: MeshInfo | None = None
        self.status: Status | None = None
        self.last_error: ErrorMessage | None = None
        self._backoff = Backoff(backoff or BackoffPolicy())
        self._ws: ClientConnection | None = None
        self._last_number: int | None = None
        self._closing = False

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

    async def connect(self) -> MeshInfo:
        """Open the connection and wait for ``mesh_info`` (one attempt)."""
        ws, reply = await open_websocket(self.url, self.hello)
        if not isinstance(reply, MeshInfo):
            await ws.close()
            raise ServerRefused(self.url, f"expected mesh_info, got {type(reply).__name__}")
        self.mesh_info = reply
        self._ws = ws
        self._last_number = None
        return reply

    async def geometry(self) -> Geometry:
        """The neutral mesh of the current ``mesh_info`` (HTTP, in a worker thread)."""
        info = self.mesh_info
        if info is None:
            raise ConnectError(f"{self.url}: geometry() before connect()")
        geometry = await asyncio.to_thread(fetch_geometry_sync, self.http, info.mesh, self.token)
        if len(geometry.vertices) != info.vertices:
            raise ConnectError(
                f"geometry of {info.mesh!r} has {len(geometry.vertices)} vertices, "
                f"mesh_info announced {info.vertices}"
            )
        return geometry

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
                if frame is not None and frame.code in FATAL_CLOSE_CODES:
                    raise ServerRefused(
                        self.url, frame.reason or "no reason", close_code=frame.code
                    ) from exc
                if self._closing:
                    return
                log.info("%s: connection lost (%s)", self.url, exc)
                continue
            if isinstance(data, str):
                continue
            update = self._handle(data)
            if update is not None:
                yield update

    def _handle(self, data: bytes) -> ViewerUpdate | None:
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
                return self._delta(msg.number, msg.source_time, msg.server_time, msg, now, data)
            if isinstance(msg, MeshInfo):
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
        if obj.get("type") != "delta":
            return None
        number, t_src, t_srv = obj.get("n"), obj.get("t_src"), obj.get("t_srv")
        if not isinstance(number, int) or not isinstance(t_srv, int | float):
            self.counters.undecodable += 1
            return None
        source_time = float(t_src) if isinstance(t_src, int | float) else None
        return self._delta(number, source_time, float(t_srv), None, now, data)

    def _delta(
        self,
        number: int,
        source_time: float | None,
        server_time: float,
        msg: DeltaFrame | None,
        now: float,
        data: bytes,
    ) -> ViewerUpdate | None:
        deltas = None
        if msg is not None:
            info = self.mesh_info
            assert info is not None
            try:
                deltas = decode_deltas(msg.codec, msg.payload, info.vertices, info.step)
            except WireError as exc:
                self.counters.undecodable += 1
                log.warning("%s: frame %d does not decode: %s", self.url, number, exc)
                return None
        last = self._last_number
        if last is not None and number > last + 1:
            self.counters.gaps += number - last - 1
        self._last_number = number
        self.counters.received += 1
        latency = None
        if source_time is not None and abs(now - source_time) < PLAUSIBLE_CLOCK_SKEW:
            latency = now - source_time
            self.counters.add_latency(latency)
        return ViewerUpdate(
            number=number,
            deltas=deltas,
            latency=latency,
            server_latency=now - server_time,
            received_at=now,
            nbytes=len(data),
        )

    async def _reconnect(self) -> bool:
        while not self._closing:
            if self._backoff.exhausted:
                raise ConnectError(
                    f"{self.url}: gave up after {self._backoff.attempt} reconnect attempts"
                )
            await asyncio.sleep(self._backoff.next_delay())
            if self._closing:
                return False
            try:
                await self.connect()
            except ServerRefused:
                raise
            except ConnectError as exc:
                log.info("%s: reconnect failed: %s", self.url, exc)
                continue
            self.counters.reconnects += 1
            self._backoff.reset()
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
