"""A session: at most one source, any number of viewers, the latest pose.

Flow of one accepted source frame::

    source handler --submit()--> the session's fan-out (:mod:`server.hub.fanout`), right there:
        --> per face that has viewers, deform once; per codec in use, encode once; per compact
            viewer group, one ``fap`` message (the source's own validated bytes when kept)
            (:mod:`server.hub.render`); large faces in the hub's threads, each on its own
        --> the SAME bytes object goes to every viewer: written at once, broadcast-style,
            to each viewer whose sender is idle (``Mailbox.write_now``), else put into that
            viewer's one-frame mailbox (:mod:`server.hub.mailbox`)
        --> one sender task per viewer (in the web layer) awaits its mailbox and sends.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from dataclasses import dataclass, field

from protocol.frame import FapFrame
from protocol.messages import Codec, Status
from protocol.wire import encode
from server.hub.backend import SourceInfo
from server.hub.fanout import Fanout
from server.hub.mailbox import Mailbox, Packet
from server.hub.rates import RateMeter
from server.hub.render import (
    FAP_KEY,
    Accepted,
    OutputKey,
    SessionHost,
)

log = logging.getLogger(__name__)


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
    status_changed: asyncio.Event = field(default_factory=asyncio.Event)
    """Set when the session's viewers change: the source is sent a ``status`` (coalesced)."""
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
        self.had_source = False
        """A source published here once: the session counts against ``max_sessions``."""
        self.remote_source: SourceInfo | None = None
        """The live source of this session when it is on another node (watched sessions)."""
        self.watching = False
        """True while this node receives the session's frames from other nodes."""
        self.remote_at = -math.inf
        self.latest: Accepted | None = None
        """The newest accepted frame: the pose held for viewers that join."""
        self._seq = 0
        self.viewers: dict[int, Viewer] = {}
        self.groups: dict[OutputKey, dict[int, Viewer]] = {}
        self.fanout = Fanout(self, hub)
        self.fps_in = RateMeter()
        self.fps_out = RateMeter()
        """Messages sent to viewers, all viewers together (``/api/sessions``, ``/metrics``)."""
        self.fps_per_viewer = RateMeter()
        """Frames fanned out to the viewers, each counted once: what a viewer that keeps up
        gets per second (``status.fps_out``)."""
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
        self.latest = item
        # Handled right here, in the caller's callback (the source's read): waking a task
        # instead adds two task steps and a loop pass before the frame goes out (p99 at 250
        # compact sessions: 35 ms that way, 2.5 ms this way). Large faces render in threads.
        self.fanout.frame(item)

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
        if lease is not None:
            self.had_source = True
        self._m_sources.set(0 if lease is None else 1)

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

    def count_fan_out(
        self, seq: int, reached: bool, written: int, direct: int, drops: int, arrival: float
    ) -> None:
        """Bookkeeping for one fan-out (per frame and output, not per viewer).

        ``written`` frames went straight to idle viewers, ``direct`` of them pre-framed;
        ``frames_out`` counts every message, and the latency histogram gets one observation
        for the whole fan-out (arrival to its end, i.e. to the last of these writes), so its
        count is fan-outs plus mailbox sends, not messages. ``drops``: unsent frames replaced
        in slow viewers' mailboxes.
        """
        now = time.monotonic()
        if reached and self.fanout.fanned(seq):
            self.fps_per_viewer.tick(now)
        written += direct
        self.frames_direct += direct
        if written:
            self.frames_out += written
            self.fps_out.tick(now, written)
            self._m_latency.observe(now - arrival)
        if drops:
            self._m_drops.inc(drops)

    def count_skipped(self) -> None:
        """A large face's pending frame was replaced by a newer one before it was rendered."""
        self.skipped += 1
        self._m_skipped.inc()

    def status(self, message: str | None = None) -> Status:
        """The session's ``status``: its ``fps_out`` is the rate of frames fanned out to each
        viewer (PROTOCOL.md §3.7), not one viewer's own."""
        now = time.monotonic()
        return Status(
            source_present=self.source_present,
            fps=self.fps_in.rate(now),
            fps_out=self.fps_per_viewer.rate(now),
            viewers=len(self.viewers),
            message=message,
        )

    def status_bytes(self, message: str | None = None) -> bytes:
        """:meth:`status`, encoded once for every viewer."""
        return encode(self.status(message))

    @property
    def source_present(self) -> bool:
        """A source publishes into this session, here or (watched) on another node."""
        return self.source is not None or self.remote_source is not None

    def broadcast_status(self, message: str | None = None) -> None:
        """Tell every viewer the source came or went. A viewer counts frame numbers afresh
        after it (a new source numbers its own frames: PROTOCOL.md §3.7), so no frame accepted
        before it reaches a viewer after it: one still rendering (a large face) is skipped
        for the viewers, and one waiting in a mailbox goes out first."""
        data = self.status_bytes(message)
        for viewer in self.viewers.values():
            viewer.last_seq = max(viewer.last_seq, self._seq)
            viewer.mailbox.put_control(data)

    def add_viewer(self, viewer: Viewer) -> None:
        """Join ``viewer``: it gets the status at once and the latest pose (rendered for its
        output first if no viewer had it)."""
        self.viewers[viewer.id] = viewer
        self.groups.setdefault(viewer.key, {})[viewer.id] = viewer
        self._m_viewers.set(len(self.viewers))
        viewer.mailbox.put_control(self.status_bytes())
        self.fanout.joined(viewer)
        if self.source is not None:
            self.source.status_changed.set()

    def remove_viewer(self, viewer: Viewer) -> None:
        if self.viewers.pop(viewer.id, None) is None:
            return
        group = self.groups.get(viewer.key)
        if group is not None:
            group.pop(viewer.id, None)
            if not group:
                del self.groups[viewer.key]
                self.fanout.unwatched(viewer.key)
        self._m_viewers.set(len(self.viewers))
        self.drops += viewer.mailbox.drops
        self.last_activity = time.monotonic()
        if self.source is not None:
            self.source.status_changed.set()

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
        """Stop rendering and drop this session's metric series (evicted when idle)."""
        self.fanout.close()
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

    async def close(self) -> None:
        self.fanout.close()
