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
  it), so :meth:`ViewerClient.geometry` then costs nothing.

Every message goes through :class:`protocol.connection.ClientConnection`
(:mod:`client.connection`): ``mesh_info`` must answer the hello (the compact flag, and the
codec a delta viewer asked for), the operator comes before any ``fap``, payload sizes match V.
A server that breaks those rules is refused (:class:`~client.errors.ServerRefused`, with the
close code the viewer closed with). With ``decode=False`` (load testing) the frames are counted
from their header fields only; everything else still goes through the connection.

``latency`` is ``time.time()`` at receipt minus the frame's source timestamp
(Unix seconds stamped by the source), i.e. source → server → viewer; it is only meaningful when
source and viewer share a clock (the same machine, or NTP-synced hosts), and is None when the
source stamps frames with something other than Unix time (a file's or an animation's own frame
time). ``server_latency`` uses the server's stamp taken when it deformed the frame instead
(None in compact mode: the server relays FAP frames without a stamp of its own).

Counters: ``received`` frames, ``gaps`` (frame numbers skipped between consecutive frames: drops
the viewer saw, by the server's latest-frame policy or the network), ``reconnects`` and bytes.
A frame number going backwards (the source restarted or looped) resets the gap baseline rather
than counting a gap, and so do a ``status`` (the session's source came or went: the next source
numbers its frames its own way, PROTOCOL.md §3.7) and a reconnect (the outage shows in
``reconnects``).

On a lost connection the client reconnects with back-off and continues the iteration (a fresh
``mesh_info`` replaces :attr:`ViewerClient.mesh_info`; a compact client asks for, and waits for,
a fresh ``operator``), by the rules of :class:`~client.connection.ReconnectingClient`. The first
frame of a connection (the session's held pose) gives no latency sample, and is not yielded
again when it is the frame last seen before a reconnect.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from websockets.exceptions import ConnectionClosed

from client.backoff import BackoffPolicy
from client.compact import CompactDeformer
from client.connection import (
    Link,
    Received,
    ReconnectingClient,
    closed_error,
    open_link,
    refusal_error,
)
from client.endpoints import endpoint_url, http_base
from client.errors import ConnectError, ServerRefused
from client.geometry import Geometry, fetch_geometry_sync
from protocol.codecs import decode_deltas
from protocol.compact_operator import CompactOperator
from protocol.errors import WireError
from protocol.messages import (
    Bye,
    Codec,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    Message,
    Status,
    ViewerHello,
)
from protocol.wire import unpack

log = logging.getLogger(__name__)

OPERATOR_TIMEOUT = 60.0
"""Seconds a compact client waits for the ``operator`` after ``mesh_info`` (the server builds it
once per face, in a worker thread)."""

OFFLOAD_VERTICES = 20_000
"""Compact frames of meshes with at least this many vertices deform in a worker thread (about a
millisecond and up per frame), keeping the event loop free."""

PLAUSIBLE_CLOCK_SKEW = 86_400.0
"""A source timestamp further than this from ``time.time()`` is not a Unix time (a file's or an
animation's own frame time): no source latency is computed from it."""

FRAME_TYPES = frozenset({"delta", "fap", "operator"})
"""Message types a ``decode=False`` viewer reads by their header only (the rest it decodes)."""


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


class ViewerClient(ReconnectingClient):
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

    counters: ViewerCounters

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
        super().__init__(endpoint_url(url, "viewer"), reconnect=reconnect, backoff=backoff)
        self.http = http_base(url)
        self.session = session
        self.token = token
        try:
            codec_ = Codec(codec)
        except ValueError:
            raise ConnectError(f"{codec!r} is not a codec (f32, q16, q16z)") from None
        self.hello = ViewerHello(session, mesh, codec_, token, compact)
        self.decode = decode
        self.counters = ViewerCounters()
        self.mesh_info: MeshInfo | None = None
        self.status: Status | None = None
        self.last_error: ErrorMessage | None = None
        self._last_number: int | None = None
        self._before_reconnect: int | None = None
        """The last frame number of the previous connection (its held pose comes again)."""
        self._held_pose_next = False
        """The next frame is the session's held pose, sent on join: an old frame."""
        self._geometry: Geometry | None = None
        self._deformer: CompactDeformer | None = None

    @property
    def compact(self) -> bool:
        """True when the current connection is in compact mode (the server agreed to it)."""
        return self.mesh_info is not None and self.mesh_info.compact

    async def connect(self) -> MeshInfo:
        """Open the connection and wait for ``mesh_info`` (one attempt).

        In compact mode (with ``decode``) it also waits for the ``operator`` and has the
        neutral geometry, so the first ``fap`` frame can be deformed.
        """
        link, reply = await open_link(self.url, self.hello)
        if not isinstance(reply, MeshInfo):
            await link.close()
            raise ServerRefused(self.url, f"expected mesh_info, got {type(reply).__name__}")
        deformer = None
        if reply.compact and self.decode:
            try:
                deformer = await self._compact_setup(link, reply)
            except BaseException:
                await link.ws.close()
                raise
        self._deformer = deformer
        self.mesh_info = reply
        self._established(link)
        if self._last_number is not None:
            self._before_reconnect = self._last_number
        self._last_number = None
        self._held_pose_next = True
        return reply

    async def _compact_setup(self, link: Link, info: MeshInfo) -> CompactDeformer:
        """The deformer for this connection: its ``operator`` plus the neutral geometry."""
        # The geometry download overlaps the operator transfer (both can be large).
        download = asyncio.create_task(self._geometry_of(info))
        try:
            operator = await self._await_operator(link)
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

    async def _await_operator(self, link: Link) -> CompactOperator:
        """Read until the ``operator`` (statuses on the way are kept; the connection refuses
        a frame before it, or an operator for another vertex count)."""
        try:
            async with asyncio.timeout(OPERATOR_TIMEOUT):
                while True:
                    try:
                        received = await link.receive()
                    except ConnectionClosed as exc:
                        raise closed_error(
                            self.url, exc, "before sending the compact operator"
                        ) from exc
                    self.counters.bytes_received += received.nbytes
                    for msg in received.messages:
                        if isinstance(msg, CompactOperator):
                            return msg
                        self._note(msg)
        except TimeoutError:
            raise ConnectError(
                f"{self.url}: no compact operator within {OPERATOR_TIMEOUT:g} s of mesh_info"
            ) from None

    def _note(self, msg: Message) -> None:
        """Keep a ``status``; raise for an ``error`` or ``bye`` before the operator."""
        if isinstance(msg, Status):
            self.status = msg
        elif isinstance(msg, ErrorMessage):
            self.last_error = msg
            raise refusal_error(self.url, msg)
        elif isinstance(msg, Bye):
            raise ConnectError(f"{self.url}: server said bye ({msg.reason})")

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
            if self._link is None and (not self.reconnect or not await self._reconnect()):
                return
            link = self._link
            assert link is not None
            try:
                if self.decode:
                    update = await self._handle(await link.receive())
                else:
                    update = await self._count(link, await link.receive_bytes())
            except ConnectionClosed as exc:
                if self._closing:
                    return
                self._lost(link, exc)  # raises when the loss is a refusal
                continue
            except ServerRefused:
                self._link = None
                raise
            if update is not None:
                yield update

    async def _handle(self, received: Received) -> ViewerUpdate | None:
        """The update a decoded message makes, if it is a frame."""
        self.counters.bytes_received += received.nbytes
        now, nbytes = received.received_at, received.nbytes
        for msg in received.messages:
            if isinstance(msg, DeltaFrame):
                deltas = self._decode_delta(msg)
                if deltas is None:
                    return None
                return self._update(
                    msg.number, msg.source_time, msg.server_time, deltas, now, nbytes
                )
            if isinstance(msg, FapMessage):
                deltas = await self._deform(msg)
                if deltas is None:
                    return None
                frame = msg.frame
                return self._update(frame.number, frame.timestamp, None, deltas, now, nbytes)
            if isinstance(msg, ErrorMessage):
                self.last_error = msg
                log.warning("%s: server error %d: %s", self.url, msg.code, msg.message)
            elif isinstance(msg, Status):
                self.status = msg
                self._last_number = None  # a new source's numbering starts: not a gap
            elif isinstance(msg, Bye):
                log.info("%s: server said bye (%s)", self.url, msg.reason)
        return None

    async def _count(self, link: Link, data: bytes | str) -> ViewerUpdate | None:
        """The update of a frame read by its header fields only (``decode=False``).

        Full validation costs more than the server's own per-viewer send and would make a
        load-test client the bottleneck, so frames skip it; any other message goes through
        the connection as usual."""
        now = time.time()
        if isinstance(data, str):
            return None
        self.counters.bytes_received += len(data)
        try:
            obj = unpack(data)
        except WireError:
            self.counters.undecodable += 1
            return None
        kind = obj.get("type")
        if kind not in FRAME_TYPES:
            try:
                messages = link.feed(data)
            except WireError as exc:
                await link.fail(exc)
            return await self._handle(Received(messages, 0, now))
        if kind == "delta":
            number, t_src, t_srv = obj.get("n"), obj.get("t_src"), obj.get("t_srv")
            if not isinstance(t_srv, int | float):
                self.counters.undecodable += 1
                return None
            server_time: float | None = float(t_srv)
        elif kind == "fap":
            number, t_src, server_time = obj.get("n"), obj.get("t"), None
        else:  # the operator: a decoding client's business
            return None
        if not isinstance(number, int) or isinstance(number, bool):
            self.counters.undecodable += 1
            return None
        source_time = float(t_src) if isinstance(t_src, int | float) else None
        return self._update(number, source_time, server_time, None, now, len(data))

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
            # A compact connection always has one (the operator comes first): a frame for a
            # connection whose setup failed means nothing.
            self.counters.undecodable += 1
            log.warning("%s: fap frame %d without a compact operator", self.url, msg.frame.number)
            return None
        if deformer.vertex_count >= OFFLOAD_VERTICES:
            return await asyncio.to_thread(deformer.deform, msg.frame)
        return deformer.deform(msg.frame)

    def _update(
        self,
        number: int,
        source_time: float | None,
        server_time: float | None,
        deltas: NDArray[np.float32] | None,
        now: float,
        nbytes: int,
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
        self._carried_frame()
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
            nbytes=nbytes,
            mesh=self.mesh_info.mesh if self.mesh_info is not None else "",
            received_mono=time.monotonic(),
        )

    async def close(self) -> None:
        """Close the connection (idempotent); a running iteration ends."""
        await self._close_link("viewer closed")
