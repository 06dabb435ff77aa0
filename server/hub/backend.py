"""Hub backends: what crosses from one server node to the others.

A node's :class:`~server.hub.hub.Hub` always serves its own sources and viewers itself; the backend
carries only what other nodes need, so that a source on node A reaches viewers on node B:

* **frames** — the encoded ``fap`` message (:class:`protocol.messages.FapMessage`, a few hundred
  bytes) of every frame a live source on this node had accepted, published on the session's
  channel. Nodes that have viewers of the session *watch* it, decode the frame and deform it
  locally, so each frame is deformed once per node and face and vertex deltas never travel
  between nodes.
* **source presence** — which node holds a session's (only) source, exclusive across nodes,
  with an expiry so that a crashed node's claim lapses by itself.
* **the latest frame** of each session, so that a viewer joining on a node that did not watch
  the session yet still gets the current pose.
* **a registry** of each node's sessions, so that any node answers ``/api/sessions`` for all.

Two implementations: :class:`MemoryBackend` (the default; in-process, and with a shared
:class:`MemoryBroker` several hubs in one process behave like a cluster — used by tests) and
:class:`server.hub.redis_backend.RedisBackend` (``facecast serve --redis URL``).

The built-in demo source is node-local: each node animates its own ``demo`` session, so a
preemptible lease is never claimed nor published.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from protocol.errors import ProtocolError
from protocol.frame import FapFrame
from protocol.messages import FapMessage
from protocol.wire import decode

log = logging.getLogger(__name__)

SessionSummary = dict[str, Any]
"""One node's view of one session (JSON-ready): viewers, source_present, builtin, fps_in, ..."""


def default_node_id() -> str:
    """``FACECAST_NODE_ID`` is read by the config; without it: host name and process id."""
    return f"{socket.gethostname()}-{os.getpid()}"


@dataclass(frozen=True, slots=True)
class SourceInfo:
    """The live source of a session as other nodes see it."""

    node: str
    fps: float
    peer: str = ""
    claim: str = ""
    """The claim this source holds the session by (a token per claim): frames carry it, and a
    node takes frames only of the claim it knows, so after a split two sources never mix."""

    def to_dict(self) -> dict[str, Any]:
        return {"node": self.node, "fps": self.fps, "peer": self.peer, "token": self.claim}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SourceInfo:
        return cls(
            str(data["node"]),
            float(data["fps"]),
            str(data.get("peer", "")),
            str(data.get("token", "")),
        )


@dataclass(frozen=True, slots=True)
class Watch:
    """What a node learns when it starts watching a session: its source and current pose."""

    source: SourceInfo | None
    latest: FapFrame | None


class BackendListener(Protocol):
    """The hub side of a backend (implemented by :class:`server.hub.hub.Hub`)."""

    def remote_frame(self, session: str, frame: FapFrame) -> None:
        """A frame published by another node for a session this node watches."""

    def remote_source(self, session: str, source: SourceInfo | None) -> None:
        """The source of a watched session appeared on, or left, another node."""

    def backend_changed(self, up: bool) -> None:
        """The shared backend became unreachable (False) or reachable again (True)."""

    def source_lost(self, session: str) -> None:
        """Another node holds the claim this node's live source of ``session`` had (after a
        split, when the backend came back): that source must stop."""

    def node_summary(self) -> dict[str, SessionSummary]:
        """This node's sessions for the cluster registry (session id -> summary)."""


def decode_fap(data: bytes) -> FapFrame | None:
    """The frame in an encoded ``fap`` message from another node; None (logged) if invalid."""
    try:
        message = decode(data)
    except ProtocolError as exc:
        log.warning("backend: undecodable frame from another node dropped: %s", exc)
        return None
    if not isinstance(message, FapMessage):
        log.warning("backend: %s message on a frame channel dropped", type(message).__name__)
        return None
    return message.frame


class HubBackend(ABC):
    """How a hub shares sessions with other nodes. Every method is safe before :meth:`start`.

    Methods the hub calls on its hot path (:meth:`publish`, :meth:`release_source`,
    :meth:`unwatch`) never block: they queue the work for the backend's own tasks.
    """

    kind: ClassVar[str]

    def __init__(self, node_id: str) -> None:
        self.node_id = node_id
        self.listener: BackendListener | None = None

    @property
    def shared(self) -> bool:
        """True when other nodes may exist (the hub skips the encode otherwise)."""
        return True

    @property
    def up(self) -> bool:
        return True

    async def start(self, listener: BackendListener) -> None:
        self.listener = listener

    async def close(self) -> None:
        self.listener = None

    @abstractmethod
    def publish(self, session: str, fap: bytes) -> None:
        """Send an accepted frame (encoded ``fap`` message) of a local live source to watchers."""

    @abstractmethod
    async def claim_source(self, session: str, source: SourceInfo) -> SourceInfo | None:
        """Claim the session's source for this node: None when granted, else the holder.

        When the backend is unreachable the claim is granted (this node keeps serving).
        """

    @abstractmethod
    def release_source(self, session: str) -> None:
        """Give up this node's claim (the source left); watchers learn the source is gone."""

    @abstractmethod
    async def watch(self, session: str) -> Watch:
        """Start receiving the session's frames from other nodes (this node has viewers)."""

    @abstractmethod
    def unwatch(self, session: str) -> None:
        """Stop receiving the session's frames (its last viewer here left)."""

    @abstractmethod
    def forget(self, session: str) -> None:
        """This node dropped the session (evicted: no source and no viewer here); never blocks.

        Frees what the backend keeps *for this node* about the session (watching it, a claim
        it might still hold), so that any number of session names costs bounded memory. State
        other nodes may still use is left alone: another node's source claim, and the latest
        pose a viewer joining elsewhere is sent (shared state expires by itself).
        """

    @abstractmethod
    async def cluster(self) -> dict[str, dict[str, SessionSummary]]:
        """Every *other* node's sessions: node id -> session id -> summary."""

    def health(self) -> dict[str, Any]:
        return {"backend": self.kind, "node": self.node_id}


class MemoryBroker:
    """What a set of :class:`MemoryBackend` nodes in one process share (one per "cluster")."""

    def __init__(self) -> None:
        self.nodes: dict[str, MemoryBackend] = {}
        self.sources: dict[str, SourceInfo] = {}
        self.latest: dict[str, bytes] = {}
        self.watchers: dict[str, set[str]] = {}


class MemoryBackend(HubBackend):
    """In-process backend. Alone (the default) it shares nothing and costs nothing.

    With one :class:`MemoryBroker` given to several hubs in one event loop they act as nodes
    of a cluster, with the same semantics as Redis (minus expiry: a node closes cleanly).
    Deliveries are scheduled with ``call_soon``, as a network hop would be asynchronous.
    """

    kind = "memory"

    def __init__(self, node_id: str | None = None, broker: MemoryBroker | None = None) -> None:
        super().__init__(node_id or default_node_id())
        self._shared = broker is not None
        self.broker = broker if broker is not None else MemoryBroker()
        if self.node_id in self.broker.nodes:
            raise ValueError(f"node id {self.node_id!r} is already in this broker")
        self.broker.nodes[self.node_id] = self

    @property
    def shared(self) -> bool:
        return self._shared

    async def close(self) -> None:
        broker = self.broker
        for session, source in list(broker.sources.items()):
            if source.node == self.node_id:
                self.release_source(session)
        for watchers in broker.watchers.values():
            watchers.discard(self.node_id)
        broker.nodes.pop(self.node_id, None)
        await super().close()

    def _others_watching(self, session: str) -> list[BackendListener]:
        broker = self.broker
        out = []
        for node in broker.watchers.get(session, ()):
            backend = broker.nodes.get(node)
            if node != self.node_id and backend is not None and backend.listener is not None:
                out.append(backend.listener)
        return out

    def publish(self, session: str, fap: bytes) -> None:
        self.broker.latest[session] = fap
        listeners = self._others_watching(session)
        if not listeners:
            return
        loop = asyncio.get_running_loop()
        for listener in listeners:
            frame = decode_fap(fap)  # each node decodes its own copy, as over a network
            if frame is not None:
                loop.call_soon(listener.remote_frame, session, frame)

    async def claim_source(self, session: str, source: SourceInfo) -> SourceInfo | None:
        holder = self.broker.sources.get(session)
        if holder is not None and holder.node != self.node_id:
            return holder
        self.broker.sources[session] = source
        self._announce(session, source)
        return None

    def release_source(self, session: str) -> None:
        holder = self.broker.sources.get(session)
        if holder is None or holder.node != self.node_id:
            return
        del self.broker.sources[session]
        self._announce(session, None)

    def _announce(self, session: str, source: SourceInfo | None) -> None:
        listeners = self._others_watching(session)
        if listeners:
            loop = asyncio.get_running_loop()
            for listener in listeners:
                loop.call_soon(listener.remote_source, session, source)

    async def watch(self, session: str) -> Watch:
        broker = self.broker
        broker.watchers.setdefault(session, set()).add(self.node_id)
        source = broker.sources.get(session)
        if source is not None and source.node == self.node_id:
            source = None
        latest = broker.latest.get(session)
        return Watch(source, None if latest is None else decode_fap(latest))

    def unwatch(self, session: str) -> None:
        watchers = self.broker.watchers.get(session)
        if watchers is not None:
            watchers.discard(self.node_id)
            if not watchers:
                del self.broker.watchers[session]

    def forget(self, session: str) -> None:
        """Unwatch and release; the latest pose goes when no node serves or watches the session.

        The broker has no expiry (Redis keeps ``latest:`` for ``LATEST_TTL``), so without this
        every session name a source ever published would stay in :attr:`MemoryBroker.latest`.
        A pose that no node has a source or a viewer for is stale: a viewer who names the
        session later starts from the neutral face, as after the Redis key expired.
        """
        self.unwatch(session)
        self.release_source(session)
        broker = self.broker
        if session not in broker.sources and session not in broker.watchers:
            broker.latest.pop(session, None)

    async def cluster(self) -> dict[str, dict[str, SessionSummary]]:
        out: dict[str, dict[str, SessionSummary]] = {}
        for node, backend in self.broker.nodes.items():
            if node != self.node_id and backend.listener is not None:
                out[node] = backend.listener.node_summary()
        return out


async def cancel_and_wait(tasks: list[asyncio.Task[Any]]) -> None:
    """Cancel ``tasks`` and wait for them to finish (shared by the backends' close)."""
    for task in tasks:
        task.cancel()
    for task in tasks:
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
