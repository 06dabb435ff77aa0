"""A session: at most one source, any number of viewers, the latest pose, and the fan-out.

Flow of one accepted source frame::

    source handler --submit()--> processed right there when the session's processor is idle
                                  and nothing needs the executor; else the session inbox (a few
                                  frames; when deformation falls behind, the oldest is skipped,
                                  so the backlog never grows) and the processor task
        --> per face that has viewers, deform once; per codec in use, encode once; per compact
            viewer group, one ``fap`` message (the source's own validated bytes when kept)
            (:mod:`server.hub.render`)
        --> the SAME bytes object goes to every viewer: written at once, broadcast-style,
            to each viewer whose sender is idle (``Mailbox.write_now``), else put into that
            viewer's one-frame mailbox (:mod:`server.hub.mailbox`)
        --> one sender task per viewer (in the web layer) awaits its mailbox and sends.

Large faces are deformed in the hub's worker threads so the event loop never stalls for long.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Protocol

from protocol.frame import FapFrame
from protocol.messages import Codec, Status
from protocol.wire import encode
from server.hub.backend import SourceInfo
from server.hub.mailbox import Mailbox, Packet
from server.hub.metrics import Metrics
from server.hub.rates import RateMeter
from server.hub.render import (
    FAP_KEY,
    Accepted,
    DeformableFace,
    FaceLookup,
    OutputKey,
    Renderer,
    compact_relay,
)

log = logging.getLogger(__name__)

INBOX_FRAMES = 8
"""Accepted frames a session holds while its processor is busy; older ones are skipped."""


class SessionHost(Protocol):
    """What a session needs of the hub that owns it (:class:`server.hub.hub.Hub`)."""

    @property
    def metrics(self) -> Metrics: ...
    @property
    def faces(self) -> FaceLookup: ...
    @property
    def offload_vertices(self) -> int:
        """Faces with more vertices are deformed in ``executor``, off the event loop."""

    @property
    def executor(self) -> Executor: ...
    @property
    def prepare_frame(self) -> Callable[[bytes], bytes] | None: ...
    @property
    def node_id(self) -> str: ...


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


# --- sessions --------------------------------------------------------------------------------
class Session:
    """One animation stream: at most one source, any number of viewers, the latest pose."""

    def __init__(self, name: str, hub: SessionHost) -> None:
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
        self._renderers: dict[str, Renderer] = {}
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

    def set_source(self, lease: SourceLease | None) -> None:
        """Make ``lease`` this session's source (None: no source here)."""
        self.source = lease
        self._m_sources.set(0 if lease is None else 1)

    @property
    def backlogged(self) -> bool:
        """Accepted frames wait for the processor."""
        return bool(self._inbox)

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

    def add_viewer(self, viewer: Viewer) -> None:
        """Join ``viewer``: it gets the status at once and the latest pose (rendered for its
        output first if no viewer had it)."""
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

    def remove_viewer(self, viewer: Viewer) -> None:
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

    def _renderer(self, face_id: str, face: DeformableFace) -> Renderer:
        renderer = self._renderers.get(face_id)
        if renderer is None or renderer.face is not face:
            renderer = self._renderers[face_id] = Renderer(face)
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
        prepare = self._hub.prepare_frame
        drops = 0
        written = 0
        direct = 0
        reached = False
        for key, group in self.groups.items():
            data = outputs.get(key)
            if data is None:
                continue  # joined during an off-loop render: served by the re-render below
            packet: Packet | None = None  # only a busy viewer's mailbox needs one
            # Framed once per output: every viewer gets the same transport bytes.
            framed = prepare(data) if prepare is not None else None
            for viewer in group.values():
                if viewer.last_seq >= seq:
                    continue
                viewer.last_seq = seq
                reached = True
                box = viewer.mailbox
                if framed is not None and box.write_framed(framed):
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
