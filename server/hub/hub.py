"""The hub: sessions, their latest pose, and the fan-out to viewers (the server's hot path).

Flow of one accepted source frame::

    source handler --submit()--> processed right there when the session's processor is idle
                                  and nothing needs the executor; else the Session inbox (a few
                                  frames; when deformation falls behind, the oldest is skipped,
                                  so the backlog never grows) and the processor task
        --> per face that has viewers, deform once; per codec in use, encode once; per compact
            viewer group, one ``fap`` message (the source's own validated bytes when kept)
        --> the SAME bytes object goes to every viewer: written at once, broadcast-style,
            to each viewer whose sender is idle (``Mailbox.write_now``), else put into that
            viewer's one-frame Mailbox
        --> one sender task per viewer (in server/ws.py) awaits its mailbox and sends.

Nothing here awaits a viewer: a slow viewer's unsent frame is replaced by the newer one and
counted as a drop, so it never slows the source or the other viewers, and memory per viewer is
bounded by one frame. Large faces are deformed in a worker thread so the event loop never
stalls for long.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from protocol.codecs import DeltaEncoder, step_for
from protocol.fap_wire import encode_fap_f32
from protocol.frame import FapFrame
from protocol.messages import Codec, DeltaFrame, FapMessage, Status
from protocol.wire import encode
from server.errors import ServerError
from server.hub.backend import HubBackend, MemoryBackend, SessionSummary, SourceInfo
from server.hub.metrics import Metrics
from server.web.ws_frames import binary_frame

log = logging.getLogger(__name__)

INBOX_FRAMES = 8
"""Accepted frames a session holds while its processor is busy; older ones are skipped."""

REMOTE_HOLD = 1.0
"""Seconds after a frame from another node during which the local demo may not resume."""

FAP_KEY = "fap"
"""Output key of compact viewers: they receive FAP frames, not deltas."""

OutputKey = tuple[str, str]
"""(face id, codec value), or (face id, ``FAP_KEY``) for compact viewers."""


class DeformableFace(Protocol):
    """What the hub needs of a face (``server.core.face.Face`` provides it)."""

    @property
    def vertex_count(self) -> int: ...

    @property
    def bbox_diagonal(self) -> float: ...

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object: ...


class SessionBusyError(ServerError):
    """A session already has a (non-preemptible) source."""


class HubFullError(ServerError):
    """Too many sessions; no idle one can be evicted."""


class FaceLookup(Protocol):
    def ready_face(self, face_id: str) -> DeformableFace | None: ...


def compact_relay(frame: FapFrame, wire: bytes | None = None) -> bytes:
    """The ``fap`` message compact viewers get for ``frame``: the frame itself, unfolded.

    A compact viewer folds FAP 1/2 in and clamps unidirectional FAPs with the profiles and
    flags of its operator (PROTOCOL.md §7), so the server forwards the source's own validated
    bytes when :attr:`FapMessage.wire` kept them, and otherwise encodes the frame with float32
    values (exact for a frame's float32 values, and built vectorised).
    """
    return encode_fap_f32(frame) if wire is None else wire


# --- rates -----------------------------------------------------------------------------------
class RateMeter:
    """Events per second over the last completed one-second bucket (cheap enough per send)."""

    __slots__ = ("_bucket", "_count", "_last")

    def __init__(self) -> None:
        self._bucket = 0
        self._count = 0
        self._last = 0

    def tick(self, now: float, n: int = 1) -> None:
        bucket = int(now)
        if bucket != self._bucket:
            self._last = self._count if bucket == self._bucket + 1 else 0
            self._bucket = bucket
            self._count = 0
        self._count += n

    def rate(self, now: float) -> float:
        bucket = int(now)
        if bucket == self._bucket:
            return float(self._last)
        if bucket == self._bucket + 1:
            return float(self._count)
        return 0.0


# --- mailboxes -------------------------------------------------------------------------------
@dataclass(slots=True)
class Packet:
    """One frame message for viewers; ``data`` is shared by every viewer of its output."""

    data: bytes
    seq: int
    arrival: float
    """time.monotonic() when the source frame arrived (latency metric)."""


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
        self._idle = False
        self._event.set()
        return replaced

    def put_control(self, data: bytes) -> None:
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
        control message, then the frame; None once closed and drained."""
        while True:
            if self._pending is not None:
                pending, self._pending = self._pending, None
                return pending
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


# --- viewers and sources ---------------------------------------------------------------------
_ids = itertools.count(1)


@dataclass(eq=False, slots=True)
class Viewer:
    """One viewer connection as the hub sees it."""

    session: Session
    face_id: str
    codec: Codec
    compact: bool
    peer: str = ""
    id: int = field(default_factory=lambda: next(_ids))
    mailbox: Mailbox = field(default_factory=Mailbox)
    last_seq: int = 0
    sent: int = 0

    @property
    def key(self) -> OutputKey:
        return (self.face_id, FAP_KEY if self.compact else self.codec.value)


@dataclass(eq=False, slots=True)
class SourceLease:
    """The right to publish into one session, held by one source connection."""

    session: Session
    fps: float
    peer: str = ""
    preemptible: bool = False
    io: str = "asgi"
    """How the connection reads frames: "direct" (below ASGI) or "asgi"."""
    id: int = field(default_factory=lambda: next(_ids))
    ended: asyncio.Event = field(default_factory=asyncio.Event)
    end_code: int = 1000
    end_reason: str = ""

    @property
    def active(self) -> bool:
        return self.session.source is self

    def end(self, code: int, reason: str) -> None:
        """Ask the connection holding this lease to close (shutdown, preemption)."""
        self.end_code, self.end_reason = code, reason
        self.ended.set()


@dataclass(slots=True)
class Accepted:
    frame: FapFrame
    seq: int
    arrival: float
    wire: bytes | None = None


class _Renderer:
    """Per-session, per-face buffers and encoders; used by one processor task at a time."""

    __slots__ = ("buffer", "encoders", "face", "step")

    def __init__(self, face: DeformableFace) -> None:
        self.face = face
        self.buffer = np.zeros((face.vertex_count, 3), dtype=np.float32)
        self.step = step_for(face.bbox_diagonal)
        self.encoders: dict[str, DeltaEncoder] = {}

    def render(
        self, face_id: str, item: Accepted, codecs: Iterable[str], metrics: Metrics
    ) -> dict[OutputKey, bytes]:
        """Deform once, encode once per codec; returns the message bytes per output key."""
        t0 = time.perf_counter()
        self.face.deform_into(item.frame, self.buffer)
        t1 = time.perf_counter()
        metrics.deform_seconds.labels(face_id).observe(t1 - t0)
        out: dict[OutputKey, bytes] = {}
        server_time = time.time()
        for codec in codecs:
            encoder = self.encoders.get(codec)
            if encoder is None:
                encoder = self.encoders[codec] = DeltaEncoder(
                    codec, self.face.vertex_count, self.step
                )
            t2 = time.perf_counter()
            payload = encoder.encode(self.buffer)
            msg = DeltaFrame(
                item.frame.number, item.frame.timestamp, server_time, Codec(codec), payload
            )
            out[(face_id, codec)] = encode(msg)
            metrics.encode_seconds.labels(codec).observe(time.perf_counter() - t2)
        return out


# --- sessions --------------------------------------------------------------------------------
class Session:
    """One animation stream: at most one source, any number of viewers, the latest pose."""

    def __init__(self, name: str, hub: Hub) -> None:
        self.name = name
        self._hub = hub
        self.source: SourceLease | None = None
        self.remote_source: SourceInfo | None = None
        """The live source of this session when it is on another node (watched sessions)."""
        self.watching = False
        """True while this node receives the session's frames from other nodes."""
        self.remote_at = -math.inf
        self.latest: Accepted | None = None
        self._inbox: deque[Accepted] = deque()
        self._rerender = False
        self._wake = asyncio.Event()
        self._busy = False
        """The processor task is handling frames (or waiting on an off-loop render)."""
        self._seq = 0
        self.viewers: dict[int, Viewer] = {}
        self.groups: dict[OutputKey, dict[int, Viewer]] = {}
        self._outputs: dict[OutputKey, bytes] = {}
        self._outputs_seq = 0
        self._renderers: dict[str, _Renderer] = {}
        self.fps_in = RateMeter()
        self.fps_out = RateMeter()
        """Messages sent to viewers, all viewers together (``/api/sessions``, ``/metrics``)."""
        self.fps_per_viewer = RateMeter()
        """Frames fanned out to the viewers, each counted once: what a viewer that keeps up
        gets per second (``status.fps_out``)."""
        self._fanned_seq = -1
        self.frames_in = 0
        self.frames_out = 0
        self.frames_direct = 0
        """Of ``frames_out``, the messages written pre-framed straight to the transport."""
        self.rate_dropped = 0
        self.skipped = 0
        self.drops = 0
        self.last_activity = time.monotonic()
        m = hub.metrics
        # frames_in/out reach Prometheus at scrape time (flush_counters): a locked counter
        # increment per frame was a measurable share of a relayed frame's cost
        self._m_in = m.frames_in.labels(name)
        self._m_out = m.frames_out.labels(name)
        self._flushed_in = 0
        self._flushed_out = 0
        self._m_drops = m.viewer_drops.labels(name)
        self._m_skipped = m.frames_skipped.labels(name)
        self._m_latency = m.latency_seconds.labels(name)
        self._m_viewers = m.viewers.labels(name)
        self._m_sources = m.sources.labels(name)
        self._m_rate_dropped = m.frames_rate_dropped.labels(name)
        self._task = asyncio.get_running_loop().create_task(
            self._process_forever(), name=f"session-{name}"
        )

    # -- source side --------------------------------------------------------------------------
    def submit(self, frame: FapFrame, arrival: float, wire: bytes | None = None) -> None:
        """Accept one frame from this session's source; never blocks.

        ``wire``: the frame's validated ``fap`` message as the source sent it
        (:attr:`FapMessage.wire`), relayed to compact viewers as it is.
        """
        self._seq += 1
        self.frames_in += 1
        self.fps_in.tick(arrival)
        self.last_activity = arrival
        item = Accepted(frame, self._seq, arrival, wire)
        if not self._busy and not self._inbox and not self._rerender:
            # The processor is idle: handle the frame right here, in the caller's callback
            # (the source's read), when every output can be built on the loop. Waking the
            # processor task instead adds two task steps and a loop pass before the frame
            # goes out (p99 at 250 compact sessions: 35 ms that way, 2.5 ms this way).
            try:
                if self._process_inline(item):
                    return
            except Exception:  # a bad frame or a face bug must not reach the source's read
                log.exception("frame failed session=%s seq=%d", self.name, item.seq)
                return
        if len(self._inbox) >= INBOX_FRAMES:
            self._inbox.popleft()
            self.skipped += 1
            self._m_skipped.inc()
        self._inbox.append(item)
        self._wake.set()

    def flush_counters(self) -> None:
        """Bring the Prometheus frame counters up to ``frames_in`` / ``frames_out``."""
        if self.frames_in != self._flushed_in:
            self._m_in.inc(self.frames_in - self._flushed_in)
            self._flushed_in = self.frames_in
        if self.frames_out != self._flushed_out:
            self._m_out.inc(self.frames_out - self._flushed_out)
            self._flushed_out = self.frames_out

    def count_rate_dropped(self) -> None:
        self.rate_dropped += 1
        self._m_rate_dropped.inc()

    # -- viewer side --------------------------------------------------------------------------
    def sent(self, viewer: Viewer, packet: Packet) -> None:
        """Bookkeeping after a sender wrote ``packet`` to ``viewer`` (called by the adapter).

        Only frames that waited in a mailbox come here; the fan-out counts the frames it wrote
        directly in bulk (:meth:`_count_written`).
        """
        now = time.monotonic()
        viewer.sent += 1
        self.frames_out += 1
        self.fps_out.tick(now)
        self._m_latency.observe(now - packet.arrival)

    def _count_written(self, n: int, arrival: float) -> None:
        """Bookkeeping for ``n`` frames the fan-out wrote directly (per frame, not per viewer).

        ``frames_out`` still counts every message; the latency histogram gets one observation
        for the whole fan-out (arrival to its end, i.e. to the last of these writes), so its
        count is fan-outs plus mailbox sends, not messages.
        """
        now = time.monotonic()
        self.frames_out += n
        self.fps_out.tick(now, n)
        self._m_latency.observe(now - arrival)

    def status_bytes(self, message: str | None = None) -> bytes:
        """The ``status`` message, encoded once for every viewer: so its ``fps_out`` is the
        rate of frames fanned out to each viewer (PROTOCOL.md §3.7), not one viewer's own."""
        now = time.monotonic()
        return encode(
            Status(
                source_present=self.source_present,
                fps=self.fps_in.rate(now),
                fps_out=self.fps_per_viewer.rate(now),
                viewers=len(self.viewers),
                message=message,
            )
        )

    @property
    def source_present(self) -> bool:
        """A source publishes into this session, here or (watched) on another node."""
        return self.source is not None or self.remote_source is not None

    def broadcast_status(self, message: str | None = None) -> None:
        data = self.status_bytes(message)
        for viewer in self.viewers.values():
            viewer.mailbox.put_control(data)

    def _add_viewer(self, viewer: Viewer) -> None:
        self.viewers[viewer.id] = viewer
        self.groups.setdefault(viewer.key, {})[viewer.id] = viewer
        self._m_viewers.set(len(self.viewers))
        viewer.mailbox.put_control(self.status_bytes())
        latest = self.latest
        if latest is None:
            return
        data = self._outputs.get(viewer.key) if self._outputs_seq == latest.seq else None
        if data is not None:
            viewer.last_seq = latest.seq
            viewer.mailbox.put_frame(Packet(data, latest.seq, latest.arrival))
        elif not self._inbox:
            # Not rendered for this face/codec yet: the processor renders the latest pose again
            # for the outputs it lacks and delivers it to viewers that have not had it.
            self._rerender = True
            self._wake.set()

    def _remove_viewer(self, viewer: Viewer) -> None:
        if self.viewers.pop(viewer.id, None) is None:
            return
        group = self.groups.get(viewer.key)
        if group is not None:
            group.pop(viewer.id, None)
            if not group:
                del self.groups[viewer.key]
        self._m_viewers.set(len(self.viewers))
        self.drops += viewer.mailbox.drops
        self.last_activity = time.monotonic()

    # -- processing ---------------------------------------------------------------------------
    async def _process_forever(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            self._busy = True
            try:
                while self._inbox or self._rerender:
                    if self._inbox:
                        item: Accepted | None = self._inbox.popleft()
                        self._rerender = False  # a new frame renders for every viewer anyway
                    else:
                        item, self._rerender = self.latest, False
                    if item is None:
                        continue
                    try:
                        await self._process(item)
                    except Exception:  # a bad frame or a face bug must not kill the session
                        log.exception("frame failed session=%s seq=%d", self.name, item.seq)
                    # Let the viewer senders take this frame before the next one replaces it.
                    await asyncio.sleep(0)
            finally:
                self._busy = False

    def _process_inline(self, item: Accepted) -> bool:
        """Build and fan out ``item`` now if no output needs an off-loop render; else False
        (what was built stays in ``_outputs`` for the processor task)."""
        built = self._build_on_loop(item)
        if built is None:
            return True
        outputs, offloaded = built
        if offloaded:
            return False
        self.latest = item
        self._fan_out(item, outputs)
        return True

    def _build_on_loop(
        self, item: Accepted
    ) -> tuple[dict[OutputKey, bytes], dict[str, tuple[DeformableFace, list[str]]]] | None:
        """Every output of ``item`` that is cheap enough for the loop (compact relays, small
        faces' deltas), and the renders left for the executor (face id → face, codecs). None
        when ``item`` is older than the pose already rendered."""
        hub = self._hub
        if item.seq < self._outputs_seq:
            return None
        if self._outputs_seq != item.seq:
            self._outputs = {}
            self._outputs_seq = item.seq
        outputs = self._outputs
        offloaded: dict[str, tuple[DeformableFace, list[str]]] = {}
        wanted: dict[str, list[str]] = {}
        for key in self.groups:
            if key in outputs:
                continue
            face_id, codec = key
            if codec == FAP_KEY:
                outputs[key] = compact_relay(item.frame, item.wire)
            else:
                wanted.setdefault(face_id, []).append(codec)
        for face_id, codecs in wanted.items():
            face = hub.faces.ready_face(face_id)
            if face is None:
                continue
            if face.vertex_count > hub.offload_vertices:
                offloaded[face_id] = (face, codecs)
                continue
            outputs.update(self._renderer(face_id, face).render(face_id, item, codecs, hub.metrics))
        return outputs, offloaded

    def _renderer(self, face_id: str, face: DeformableFace) -> _Renderer:
        renderer = self._renderers.get(face_id)
        if renderer is None or renderer.face is not face:
            renderer = self._renderers[face_id] = _Renderer(face)
        return renderer

    async def _process(self, item: Accepted) -> None:
        hub = self._hub
        built = self._build_on_loop(item)
        if built is None:
            return  # an older pose than the one already rendered
        outputs, offloaded = built
        loop = asyncio.get_running_loop()
        for face_id, (face, codecs) in offloaded.items():
            renderer = self._renderer(face_id, face)
            outputs.update(
                await loop.run_in_executor(
                    hub.executor, renderer.render, face_id, item, codecs, hub.metrics
                )
            )
        self.latest = item
        self._fan_out(item, outputs)

    def _fan_out(self, item: Accepted, outputs: dict[OutputKey, bytes]) -> None:
        # Like a broadcast: a viewer whose sender is idle is written to right here, in one
        # tight loop; only a busy (slow) one gets the frame in its mailbox, replacing any
        # unsent one. Neither path waits, so no viewer can slow the others or the source.
        seq = item.seq
        drops = 0
        written = 0
        direct = 0
        reached = False
        for key, group in self.groups.items():
            data = outputs.get(key)
            if data is None:
                continue  # joined during an off-loop render: served by the re-render below
            packet: Packet | None = None  # only a busy viewer's mailbox needs one
            framed = binary_frame(data)  # once per output: every viewer gets the same frame
            for viewer in group.values():
                if viewer.last_seq >= seq:
                    continue
                viewer.last_seq = seq
                reached = True
                box = viewer.mailbox
                if box.write_framed(framed):
                    viewer.sent += 1
                    direct += 1
                elif box.write_now(data):
                    viewer.sent += 1
                    written += 1
                else:
                    if packet is None:
                        packet = Packet(data, seq, item.arrival)
                    drops += box.put_frame(packet)
        if direct:
            self.frames_direct += direct
            written += direct
        if reached and seq > self._fanned_seq:
            self._fanned_seq = seq  # a re-render for joiners is the same frame, not another
            self.fps_per_viewer.tick(time.monotonic())
        if written:
            self._count_written(written, item.arrival)
        if drops:
            self._m_drops.inc(drops)
        # Viewers who joined while a render ran off the loop lack this pose; render it for them
        # (only for faces that can be rendered, or this would spin).
        faces = self._hub.faces
        if (
            not self._inbox
            and not outputs.keys() >= self.groups.keys()
            and any(
                key not in outputs and faces.ready_face(key[0]) is not None for key in self.groups
            )
        ):
            self._rerender = True
            self._wake.set()

    def viewer_drops(self) -> int:
        return self.drops + sum(v.mailbox.drops for v in self.viewers.values())

    def snapshot(self) -> dict[str, object]:
        now = time.monotonic()
        source = self.source
        remote = self.remote_source
        described: dict[str, object] | None = None
        if source is not None:
            described = {
                "declared_fps": source.fps,
                "builtin": source.preemptible,
                "node": self._hub.node_id,
                "io": source.io,
            }
        elif remote is not None:
            described = {"declared_fps": remote.fps, "builtin": False, "node": remote.node}
        return {
            "id": self.name,
            "source_present": described is not None,
            "source": described,
            "fps_in": self.fps_in.rate(now),
            "fps_out": self.fps_out.rate(now),
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "frames_direct": self.frames_direct,
            "frames_rate_dropped": self.rate_dropped,
            "frames_skipped": self.skipped,
            "viewer_drops": self.viewer_drops(),
            "latest_frame": None if self.latest is None else self.latest.frame.number,
            "viewers": [
                {
                    "id": v.id,
                    "mesh": v.face_id,
                    "codec": v.codec.value,
                    "compact": v.compact,
                    "sent": v.sent,
                    "drops": v.mailbox.drops,
                }
                for v in self.viewers.values()
            ],
        }

    def discard(self) -> None:
        """Stop processing and drop this session's metric series (evicted when idle)."""
        self._task.cancel()
        # Nobody awaits an evicted session's task (close() does): the CancelledError it keeps
        # holds the processor's frame, hence this session, in a cycle that only a full GC
        # collection frees, and the server's raised GC thresholds make those rare: ~13 KB a
        # session name. Retrieving the error, as an await would, drops it and the cycle.
        self._task.add_done_callback(Session._retrieve_cancellation)
        m = self._hub.metrics
        for metric in (
            m.frames_in,
            m.frames_out,
            m.viewer_drops,
            m.frames_skipped,
            m.latency_seconds,
            m.viewers,
            m.sources,
            m.frames_rate_dropped,
            m.fps_in,
            m.fps_out,
            m.recorded,
        ):
            with contextlib.suppress(KeyError):
                metric.remove(self.name)

    @staticmethod
    def _retrieve_cancellation(task: asyncio.Task[None]) -> None:
        if task.cancelled():
            with contextlib.suppress(asyncio.CancelledError):
                task.result()
        elif task.exception() is not None:
            log.error("session processor failed", exc_info=task.exception())

    async def close(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


# --- the hub ---------------------------------------------------------------------------------
class Hub:
    """All sessions of one server; created and closed by the app lifespan."""

    def __init__(
        self,
        faces: FaceLookup,
        metrics: Metrics,
        *,
        offload_vertices: int = 5000,
        threads: int = 2,
        max_sessions: int = 256,
        backend: HubBackend | None = None,
    ) -> None:
        self.faces = faces
        self.metrics = metrics
        self.backend: HubBackend = backend if backend is not None else MemoryBackend()
        self.node_id = self.backend.node_id
        self._watch_tasks: set[asyncio.Task[None]] = set()
        self.offload_vertices = offload_vertices
        self.max_sessions = max_sessions
        self.executor = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="deform")
        self.sessions: dict[str, Session] = {}
        self._claiming: set[str] = set()
        """Sessions whose live source's claim is in flight (see :meth:`claim_source`)."""
        self.pinned: set[str] = set()
        """Sessions never evicted however idle (the built-in demo: between a live source
        leaving and the demo taking over again the session is idle for a tick, and a new
        session arriving then must not take its place)."""
        self.closing = False
        self.shutdown_started = asyncio.Event()
        """Set with :attr:`closing`: connections still in their handshake wait on it."""
        self.handshakes = 0
        """Connections accepted and not yet joined (waiting for their hello): drain waits
        for them too, so they are closed with 1001 and an ``error``, not cut off."""
        self._drained = asyncio.Event()

    def pin(self, name: str) -> None:
        """Never evict session ``name`` to make room (see :attr:`pinned`)."""
        self.pinned.add(name)

    async def start(self) -> None:
        """Connect the backend (other nodes); a single node needs nothing."""
        await self.backend.start(self)

    def session(self, name: str, *, create: bool = True) -> Session | None:
        session = self.sessions.get(name)
        if session is None and create:
            if len(self.sessions) >= self.max_sessions:
                self._evict()
            session = self.sessions[name] = Session(name, self)
        return session

    def _evict(self) -> None:
        idle = [
            s
            for s in self.sessions.values()
            if s.source is None and not s.viewers and s.name not in self.pinned
        ]
        if not idle:
            raise HubFullError(f"the server already runs {len(self.sessions)} sessions")
        victim = min(idle, key=lambda s: s.last_activity)
        del self.sessions[victim.name]
        victim.discard()
        self.backend.forget(victim.name)

    def attach_source(
        self, name: str, fps: float, *, peer: str = "", preemptible: bool = False
    ) -> SourceLease:
        """Make a source the publisher of session ``name``; raises :class:`SessionBusyError`."""
        session = self.session(name)
        assert session is not None
        current = session.source
        if preemptible and (
            session.remote_source is not None or time.monotonic() - session.remote_at < REMOTE_HOLD
        ):
            raise SessionBusyError(f"session {name!r} has a source on another node")
        if current is not None:
            if not current.preemptible or preemptible:
                raise SessionBusyError(f"session {name!r} already has a source")
            current.end(1000, "preempted by a live source")
        lease = SourceLease(session, fps, peer, preemptible)
        session.source = lease
        session._m_sources.set(1)
        if current is None or not preemptible:
            session.broadcast_status("source connected")
        log.info(
            "source attached session=%s peer=%s fps=%s builtin=%s", name, peer, fps, preemptible
        )
        return lease

    async def claim_source(self, name: str, fps: float, *, peer: str = "") -> SourceLease:
        """:meth:`attach_source` for a live source, made exclusive across nodes first.

        Raises :class:`SessionBusyError` when this node or another one has a live source for
        the session.
        """
        session = self.session(name)
        assert session is not None
        if name in self._claiming or (
            session.source is not None and not session.source.preemptible
        ):
            raise SessionBusyError(f"session {name!r} already has a source")
        # One claim per session at a time on this node: two hellos racing through the await
        # below would both find the shared claim "ours", and the loser's rollback would
        # delete the winner's claim, letting another node take a second live source.
        self._claiming.add(name)
        try:
            if self.backend.shared:
                info = SourceInfo(self.node_id, fps, peer)
                holder = await self.backend.claim_source(name, info)
                if holder is not None:
                    raise SessionBusyError(
                        f"session {name!r} already has a source (on node {holder.node})"
                    )
            try:
                return self.attach_source(name, fps, peer=peer)
            except (SessionBusyError, HubFullError):
                self.backend.release_source(name)
                raise
        finally:
            self._claiming.discard(name)

    def detach_source(self, lease: SourceLease, reason: str = "source gone") -> None:
        session = lease.session
        if session.source is not lease:
            return
        if not lease.preemptible:
            self.backend.release_source(session.name)
        session.source = None
        session._m_sources.set(0)
        session.last_activity = time.monotonic()
        # The pose holds: viewers keep the last frame and learn that the source left.
        session.broadcast_status(reason)
        log.info("source detached session=%s reason=%s", session.name, reason)
        self._check_drained()

    def publish(
        self, lease: SourceLease, frame: FapFrame, arrival: float, wire: bytes | None = None
    ) -> bool:
        """Submit a frame from ``lease`` (``wire``: see :meth:`Session.submit`); False if the
        lease is no longer the session's source."""
        session = lease.session
        if session.source is not lease:
            return False
        session.submit(frame, arrival, wire)
        if not lease.preemptible and self.backend.shared:
            self.backend.publish(session.name, encode(FapMessage(frame)) if wire is None else wire)
        return True

    def add_viewer(
        self, name: str, face_id: str, codec: Codec, compact: bool, peer: str = ""
    ) -> Viewer:
        session = self.session(name)
        assert session is not None
        viewer = Viewer(session, face_id, codec, compact, peer)
        session._add_viewer(viewer)
        if self.backend.shared and not session.watching:
            session.watching = True
            task = asyncio.get_running_loop().create_task(
                self._watch(session), name=f"watch-{name}"
            )
            self._watch_tasks.add(task)
            task.add_done_callback(self._watch_tasks.discard)
        log.info(
            "viewer joined session=%s viewer=%d mesh=%s codec=%s compact=%s peer=%s",
            name,
            viewer.id,
            face_id,
            codec.value,
            compact,
            peer,
        )
        return viewer

    def remove_viewer(self, viewer: Viewer) -> None:
        session = viewer.session
        session._remove_viewer(viewer)
        viewer.mailbox.close()
        if session.watching and not session.viewers:
            session.watching = False
            session.remote_source = None
            self.backend.unwatch(session.name)
        log.info(
            "viewer left session=%s viewer=%d sent=%d drops=%d",
            viewer.session.name,
            viewer.id,
            viewer.sent,
            viewer.mailbox.drops,
        )
        self._check_drained()

    def begin_shutdown(self, code: int = 1001, reason: str = "server shutting down") -> None:
        """Ask every connection to finish: viewers drain their mailbox, then close with ``code``."""
        self.closing = True
        self.shutdown_started.set()
        for session in self.sessions.values():
            if session.source is not None:
                if not session.source.preemptible:
                    # Free the claim before the source hears of the shutdown, so that it can
                    # reconnect to another node at once.
                    self.backend.release_source(session.name)
                session.source.end(code, reason)
            for viewer in session.viewers.values():
                viewer.mailbox.close(code, reason)

    def _check_drained(self) -> None:
        if self.closing and not self.connections():
            self._drained.set()

    def handshake_ended(self) -> None:
        """A connection left its handshake (joined, refused or gone)."""
        self.handshakes -= 1
        self._check_drained()

    async def drain(self, seconds: float) -> int:
        """After :meth:`begin_shutdown`: wait for every connection to leave; returns those left."""
        self._check_drained()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                await self._drained.wait()
        return self.connections()

    def connections(self) -> int:
        """Open viewer and source connections, joined or in their handshake (the built-in
        demo source is not one)."""
        return self.handshakes + sum(
            len(s.viewers) + (s.source is not None and not s.source.preemptible)
            for s in self.sessions.values()
        )

    async def close(self) -> None:
        self.begin_shutdown()
        for task in list(self._watch_tasks):
            task.cancel()
        for session in list(self.sessions.values()):
            await session.close()
        await self.backend.close()
        self.executor.shutdown(wait=True, cancel_futures=True)

    # -- other nodes (called by the backend) --------------------------------------------------
    async def _watch(self, session: Session) -> None:
        """Receive the session's frames from other nodes; late joiners get the current pose."""
        try:
            watch = await self.backend.watch(session.name)
        except Exception:  # the backend logs and degrades; viewers still get local frames
            log.exception("watch failed session=%s", session.name)
            return
        if not session.watching or self.sessions.get(session.name) is not session:
            return
        if watch.source is not None:
            self.remote_source(session.name, watch.source)
        if (
            watch.latest is not None
            and session.latest is None
            and session.source is None
            and not session._inbox
        ):
            session.submit(watch.latest, time.monotonic())

    def _yield_to_remote(self, session: Session) -> None:
        """The local demo steps aside for a live source on another node."""
        lease = session.source
        if lease is not None and lease.preemptible:
            lease.end(1000, "preempted by a source on another node")
            session.source = None
            session._m_sources.set(0)

    def remote_frame(self, session: str, frame: FapFrame) -> None:
        s = self.sessions.get(session)
        if s is None or not s.watching:
            return
        if s.source is not None:
            if not s.source.preemptible:
                return  # two live sources only while nodes were cut off: the local one wins
            self._yield_to_remote(s)
        now = time.monotonic()
        s.remote_at = now
        s.submit(frame, now)

    def remote_source(self, session: str, source: SourceInfo | None) -> None:
        s = self.sessions.get(session)
        if s is None or not s.watching or (source is not None and source.node == self.node_id):
            return
        previous, s.remote_source = s.remote_source, source
        if source is not None:
            self._yield_to_remote(s)
            if previous is None:
                s.broadcast_status(f"source connected on node {source.node}")
            log.info("remote source session=%s node=%s", session, source.node)
        elif previous is not None:
            s.last_activity = time.monotonic()
            if s.source is None:
                # As for a local source: the pose holds and viewers learn the source left.
                s.broadcast_status("source gone")
            log.info("remote source gone session=%s node=%s", session, previous.node)

    def backend_changed(self, up: bool) -> None:
        """Nothing to undo: sessions keep their pose and local sources while Redis is away."""

    def node_summary(self) -> dict[str, SessionSummary]:
        now = time.monotonic()
        out: dict[str, SessionSummary] = {}
        for s in self.sessions.values():
            lease = s.source
            live = lease is not None and not lease.preemptible
            if not s.viewers and not live:
                continue
            out[s.name] = {
                "viewers": len(s.viewers),
                "source_present": live,
                "builtin": lease is not None and lease.preemptible,
                "declared_fps": lease.fps if lease is not None else None,
                "fps_in": s.fps_in.rate(now),
                "fps_out": s.fps_out.rate(now),
                "frames_in": s.frames_in,
                "frames_out": s.frames_out,
                "latest_frame": None if s.latest is None else s.latest.frame.number,
            }
        return out

    def refresh_gauges(self) -> None:
        """Bring the per-session gauges and frame counters up to date (before a scrape)."""
        now = time.monotonic()
        for session in self.sessions.values():
            session.flush_counters()
            self.metrics.fps_in.labels(session.name).set(session.fps_in.rate(now))
            self.metrics.fps_out.labels(session.name).set(session.fps_out.rate(now))
