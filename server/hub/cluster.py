"""A hub's side of the backend: the sessions of this node that other nodes publish into.

The backend (:mod:`server.hub.backend`) calls :class:`ClusterLink` when a frame or a source
change arrives from another node, and asks it for this node's sessions for the cluster
registry. A session is *watched* while it has viewers here: its frames from other nodes are
fanned out locally, and a late joiner gets the pose the cluster last published.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Protocol

from protocol.frame import FapFrame
from server.hub.backend import HubBackend, SessionSummary, SourceInfo
from server.hub.session import Session

log = logging.getLogger(__name__)


class ClusteredHub(Protocol):
    """What the link needs of its hub (:class:`server.hub.hub.Hub`)."""

    @property
    def sessions(self) -> dict[str, Session]: ...
    @property
    def node_id(self) -> str: ...
    @property
    def backend(self) -> HubBackend: ...


class ClusterLink:
    """Implements :class:`server.hub.backend.BackendListener` for one hub."""

    def __init__(self, hub: ClusteredHub) -> None:
        self._hub = hub
        self._tasks: set[asyncio.Task[None]] = set()

    def watch(self, session: Session) -> None:
        """Start receiving ``session``'s frames from other nodes (its first viewer joined)."""
        session.watching = True
        task = asyncio.get_running_loop().create_task(
            self._follow(session), name=f"watch-{session.name}"
        )
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def unwatch(self, session: Session) -> None:
        """Stop receiving ``session``'s frames (its last viewer left)."""
        session.watching = False
        session.remote_source = None
        self._hub.backend.unwatch(session.name)

    def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()

    async def _follow(self, session: Session) -> None:
        """Receive the session's frames from other nodes; late joiners get the current pose."""
        try:
            watch = await self._hub.backend.watch(session.name)
        except Exception:  # the backend logs and degrades; viewers still get local frames
            log.exception("watch failed session=%s", session.name)
            return
        if not session.watching or self._hub.sessions.get(session.name) is not session:
            return
        if watch.source is not None:
            self.remote_source(session.name, watch.source)
        if (
            watch.latest is not None
            and session.latest is None
            and session.source is None
            and session.latest is None
        ):
            session.submit(watch.latest, time.monotonic())

    def _yield_to_remote(self, session: Session) -> None:
        """The local demo steps aside for a live source on another node."""
        lease = session.source
        if lease is not None and lease.preemptible:
            lease.end(1000, "preempted by a source on another node")
            session.set_source(None)

    def remote_frame(self, session: str, frame: FapFrame) -> None:
        s = self._hub.sessions.get(session)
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
        s = self._hub.sessions.get(session)
        if s is None or not s.watching or (source is not None and source.node == self._hub.node_id):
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

    def source_lost(self, session: str) -> None:
        s = self._hub.sessions.get(session)
        lease = None if s is None else s.source
        if lease is not None and not lease.preemptible:
            log.warning("source lost its claim session=%s: another node holds it", session)
            lease.end(1013, "another node holds this session's source now; try again later")

    def backend_changed(self, up: bool) -> None:
        """Nothing to undo: sessions keep their pose and local sources while Redis is away."""

    def node_summary(self) -> dict[str, SessionSummary]:
        now = time.monotonic()
        out: dict[str, SessionSummary] = {}
        for s in self._hub.sessions.values():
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
