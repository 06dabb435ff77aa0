"""The hub: every session of one server, their sources and viewers, capacity and shutdown.

Created and closed by the app's lifespan. A session (:mod:`server.hub.session`) does the
per-frame work; :class:`~server.hub.cluster.ClusterLink` joins the hub to other nodes through
its backend. Nothing here knows the web framework: the web layer hands in ``prepare_frame``,
which frames a message once for every viewer's transport.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from protocol.frame import FapFrame
from protocol.messages import Codec, FapMessage
from protocol.wire import encode
from server.errors import ServerError
from server.hub.backend import HubBackend, MemoryBackend, SourceInfo
from server.hub.cluster import ClusterLink
from server.hub.metrics import Metrics
from server.hub.render import FaceLookup
from server.hub.session import Session, SourceLease, Viewer

log = logging.getLogger(__name__)

VIEWER_SESSIONS_PER_SESSION = 4
"""Sessions that only ever had viewers may be this many times ``max_sessions``."""

REMOTE_HOLD = 1.0
"""Seconds after a frame from another node during which the local demo may not resume."""


class SessionBusyError(ServerError):
    """A session already has a (non-preemptible) source."""


class HubFullError(ServerError):
    """Too many sessions; no idle one can be evicted."""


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
        prepare_frame: Callable[[bytes], bytes] | None = None,
    ) -> None:
        self.faces = faces
        self.metrics = metrics
        self.prepare_frame = prepare_frame
        """Frames a message once for every viewer's transport (the web layer's framing);
        viewers whose mailbox offers a direct writer then get these bytes as they are.
        None: no direct writes (every frame goes through the viewer's ``writer``)."""
        self.backend: HubBackend = backend if backend is not None else MemoryBackend()
        self.node_id = self.backend.node_id
        self.cluster = ClusterLink(self)
        """This hub's side of the backend: sessions other nodes publish into."""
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
        await self.backend.start(self.cluster)

    def session(
        self, name: str, *, create: bool = True, for_source: bool = False
    ) -> Session | None:
        """Session ``name``; created when ``create``, making room by evicting idle sessions.

        ``max_sessions`` bounds the sessions that have or had a source (here or on another
        node) or are pinned; sessions that only ever had viewers are bounded separately, by
        :data:`VIEWER_SESSIONS_PER_SESSION` times as many, so viewers on made-up names (they
        need no credentials) can never take the places of sources. ``for_source``: the session
        is wanted by a source (it will count as one). Raises :class:`HubFullError`.
        """
        session = self.sessions.get(name)
        if session is None and create:
            self._make_room(for_source)
            session = self.sessions[name] = Session(name, self)
        elif session is not None and for_source and not self._with_source(session):
            self._make_room(True)  # a viewers-only session is about to count as a source's
        if session is not None and for_source:
            session.had_source = True
        return session

    def _with_source(self, session: Session) -> bool:
        return (
            session.had_source or session.remote_source is not None or session.name in self.pinned
        )

    def _make_room(self, for_source: bool) -> None:
        while True:
            sourced = sum(1 for s in self.sessions.values() if self._with_source(s))
            if for_source:
                full = sourced >= self.max_sessions
                what = f"{sourced} sessions with a source (max_sessions)"
            else:
                cap = VIEWER_SESSIONS_PER_SESSION * self.max_sessions
                full = len(self.sessions) - sourced >= cap
                what = f"{len(self.sessions) - sourced} sessions that only have viewers"
            if not full:
                return
            # Room for one kind is made from idle sessions of that kind: a viewers-only
            # session never costs an idle session its held pose, and vice versa.
            idle = [
                s
                for s in self.sessions.values()
                if s.source is None
                and not s.viewers
                and s.name not in self.pinned
                and self._with_source(s) == for_source
            ]
            if not idle:
                raise HubFullError(f"the server already runs {what}; try again later")
            self._evict(min(idle, key=lambda s: s.last_activity))

    def _evict(self, victim: Session) -> None:
        del self.sessions[victim.name]
        victim.discard()
        self.backend.forget(victim.name)

    def attach_source(
        self, name: str, fps: float, *, peer: str = "", preemptible: bool = False
    ) -> SourceLease:
        """Make a source the publisher of session ``name``; raises :class:`SessionBusyError`
        (or :class:`HubFullError`)."""
        session = self.session(name, for_source=True)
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
        session.set_source(lease)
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
        session = self.session(name, for_source=True)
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
        session.set_source(None)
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
        session.add_viewer(viewer)
        if self.backend.shared and not session.watching:
            self.cluster.watch(session)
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
        session.remove_viewer(viewer)
        viewer.mailbox.close()
        if session.watching and not session.viewers:
            self.cluster.unwatch(session)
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
        self.cluster.close()
        for session in list(self.sessions.values()):
            await session.close()
        await self.backend.close()
        self.executor.shutdown(wait=True, cancel_futures=True)

    def refresh_gauges(self) -> None:
        """Bring the per-session gauges and frame counters up to date (before a scrape)."""
        now = time.monotonic()
        for session in self.sessions.values():
            session.flush_counters()
            self.metrics.fps_in.labels(session.name).set(session.fps_in.rate(now))
            self.metrics.fps_out.labels(session.name).set(session.fps_out.rate(now))
