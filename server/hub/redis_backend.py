"""The Redis hub backend (``facecast serve --redis redis://HOST:PORT/DB``), on ``redis.asyncio``.

Keys and channels (``P`` is the prefix, ``facecast:`` by default)::

    P frames:<session>   pub/sub channel: msgpack {"k": "f", "n": node, "d": <fap message>}
                         and source changes {"k": "s", "n": node, "src": {node, fps, peer}|nil}
    P source:<session>   the node holding the session's source (msgpack, with a claim token);
                         SET NX EX, refreshed every heartbeat, so a dead node's claim expires
    P latest:<session>   the latest encoded fap message (late joiners on another node)
    P node:<id>          this node's session summaries (msgpack), EX, refreshed every heartbeat
    P nodes              set of node ids (members whose node key expired are pruned on read)

Three tasks per node: the *reader* owns the pub/sub connection (and reconnects it with
backoff, resubscribes and re-registers after a loss), the *publisher* sends queued frames in
pipelined batches (order kept: one connection, one task), the *heartbeat* refreshes the
registry and claims and notices remote sources that vanished without a word (their node died).

Redis unreachable: the node goes on serving its own sessions; frames are not queued for later
(a live stream has no use for stale frames) but counted as dropped; claims are granted locally;
``/healthz`` says ``"redis": "down"`` and the ``facecast_redis_up`` gauge is 0 until the reader
is connected again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections import deque
from dataclasses import replace
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

import msgpack
from redis.asyncio import Redis
from redis.asyncio.client import PubSub
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff
from redis.exceptions import RedisError

from server.hub.backend import (
    HubBackend,
    SessionSummary,
    SourceInfo,
    Watch,
    cancel_and_wait,
    decode_fap,
)
from server.hub.metrics import Metrics

log = logging.getLogger(__name__)

BACKOFF_FIRST = 0.1
BACKOFF_MAX = 1.0
"""Reconnect delays, seconds: doubling from the first to the max (recovery within ~1 s)."""
OUTBOX_FRAMES = 256
"""Frames waiting for the publisher; above it the oldest is dropped (Redis too slow)."""
BATCH_FRAMES = 64
LATEST_TTL = 3600
"""Seconds the latest pose of a session outlives its last frame."""
CLOSE_SECONDS = 2.0
RECONCILE_SECONDS = 0.5

_FAILURES = (RedisError, OSError)

_RELEASE = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""
_REFRESH = """
local v = redis.call('GET', KEYS[1])
if v == false or v == ARGV[1] then
  redis.call('SET', KEYS[1], ARGV[1], 'EX', ARGV[2])
  return 1
end
return 0
"""


_SECRET_QUERY_KEYS = frozenset({"password", "username", "user"})
"""Query parameters redis-py reads credentials from (the usual form for ``unix://``)."""


def redacted(url: str) -> str:
    """``url`` without its credentials (for logs and /healthz): the password of ``user:pass@``
    and any ``password=`` / ``username=`` query parameter are shown as ``***``."""
    parts = urlsplit(url)
    if parts.password is not None:
        host = parts.hostname or ""
        netloc = f"{parts.username or ''}:***@{host}" + (f":{parts.port}" if parts.port else "")
        parts = parts._replace(netloc=netloc)
    if parts.query:
        pairs = parse_qsl(parts.query, keep_blank_values=True)
        hidden = [(k, "***" if k.lower() in _SECRET_QUERY_KEYS else v) for k, v in pairs]
        parts = parts._replace(query=urlencode(hidden, safe="*"))
    shown = urlunsplit(parts)
    if not parts.netloc and url.startswith(f"{parts.scheme}://"):  # unix:///path keeps its //
        shown = f"{parts.scheme}://{shown[len(parts.scheme) + 1 :]}"
    return shown


def _bytes(value: bytes | str) -> bytes:
    """Replies are bytes (no ``decode_responses``); the client's types also allow str."""
    return value if isinstance(value, bytes) else value.encode()


def _unpack(data: bytes | str) -> Any:
    return msgpack.unpackb(_bytes(data), raw=False)


class RedisBackend(HubBackend):
    """Sessions shared through one Redis server (see the module docstring)."""

    kind = "redis"

    def __init__(
        self,
        url: str,
        node_id: str,
        *,
        metrics: Metrics | None = None,
        heartbeat: float = 1.0,
        prefix: str = "facecast:",
    ) -> None:
        super().__init__(node_id)
        self.url = url
        self.heartbeat = heartbeat
        self.ttl = max(3, round(3 * heartbeat + 0.5))
        """Seconds a claim or registry entry lives without a heartbeat."""
        self.prefix = prefix
        self._metrics = metrics
        # No client-side retries: a failure must surface at once so the node can degrade and
        # the reader's own backoff decides when to try again.
        self._redis: Redis = Redis.from_url(
            url,
            socket_connect_timeout=1.0,
            socket_timeout=2.0,
            retry=Retry(NoBackoff(), 0),
            health_check_interval=0,
        )
        self._release_script = self._redis.register_script(_RELEASE)
        self._refresh_script = self._redis.register_script(_REFRESH)
        self._pubsub: PubSub | None = None
        self._up = False
        self._reported = False
        self._down_since: float | None = time.monotonic()
        self._watched: set[str] = set()
        self._held: dict[str, bytes] = {}
        self._claims: dict[str, str] = {}
        """Session -> the claim token of the live source this node holds it by."""
        self._remote: dict[str, SourceInfo | None] = {}
        self._outbox: deque[tuple[str, bytes, bytes]] = deque()
        self._wake = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self._pending: set[asyncio.Task[None]] = set()
        self.published = 0
        self.received = 0
        self.dropped = 0
        self.fenced = 0
        """Frames from another node dropped: not of the claim this node knows holds their
        session."""
        self.reconnects = 0
        self._set_gauge()

    # -- names --------------------------------------------------------------------------------
    def channel(self, session: str) -> str:
        return f"{self.prefix}frames:{session}"

    def _source_key(self, session: str) -> str:
        return f"{self.prefix}source:{session}"

    def _latest_key(self, session: str) -> str:
        return f"{self.prefix}latest:{session}"

    def _node_key(self, node: str) -> str:
        return f"{self.prefix}node:{node}"

    @property
    def _nodes_key(self) -> str:
        return f"{self.prefix}nodes"

    # -- state --------------------------------------------------------------------------------
    @property
    def up(self) -> bool:
        return self._up

    def _set_gauge(self) -> None:
        if self._metrics is not None:
            self._metrics.redis_up.set(1 if self._up else 0)

    def _set_up(self, up: bool, why: object = None) -> None:
        # The node starts out "down" until Redis first answers: the first failure must still
        # be logged, or a node pointed at a dead Redis would look healthy in its log.
        if up == self._up and self._reported:
            return
        self._reported = True
        self._up = up
        self._set_gauge()
        if up:
            down = 0.0 if self._down_since is None else time.monotonic() - self._down_since
            self._down_since = None
            log.info("redis up url=%s node=%s after=%.2fs", redacted(self.url), self.node_id, down)
        else:
            self._down_since = time.monotonic()
            log.warning(
                "redis down url=%s node=%s error=%s; serving local sessions only",
                redacted(self.url),
                self.node_id,
                why,
            )
        if self.listener is not None:
            self.listener.backend_changed(up)

    def _count(self, direction: str, n: int = 1) -> None:
        if self._metrics is not None:
            self._metrics.backend_frames.labels(direction).inc(n)

    def health(self) -> dict[str, Any]:
        return {
            **super().health(),
            "redis": "up" if self._up else "down",
            "redis_url": redacted(self.url),
            "redis_down_seconds": None
            if self._down_since is None
            else round(time.monotonic() - self._down_since, 3),
            "frames_published": self.published,
            "frames_received": self.received,
            "frames_dropped": self.dropped,
            "frames_fenced": self.fenced,
            "reconnects": self.reconnects,
        }

    # -- life cycle ---------------------------------------------------------------------------
    async def start(self, listener: Any) -> None:
        await super().start(listener)
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._read_forever(), name="redis-reader"),
            loop.create_task(self._publish_forever(), name="redis-publisher"),
            loop.create_task(self._heartbeat_forever(), name="redis-heartbeat"),
        ]

    async def close(self) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(CLOSE_SECONDS):
                for session in list(self._held):
                    self.release_source(session)
                if self._pending:
                    await asyncio.gather(*self._pending, return_exceptions=True)
                if self._up:
                    with contextlib.suppress(*_FAILURES):
                        pipe = self._redis.pipeline(transaction=False)
                        pipe.delete(self._node_key(self.node_id))
                        pipe.srem(self._nodes_key, self.node_id)
                        await pipe.execute()
        await cancel_and_wait(self._tasks)
        await cancel_and_wait(list(self._pending))
        self._tasks = []
        with contextlib.suppress(*_FAILURES):
            await self._redis.aclose()
        await super().close()

    def _spawn(self, coro: Any) -> None:
        task: asyncio.Task[None] = asyncio.get_running_loop().create_task(coro)
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    # -- the reader: pub/sub connection, reconnects -------------------------------------------
    async def _read_forever(self) -> None:
        delay = BACKOFF_FIRST
        first = True
        while True:
            pubsub = self._redis.pubsub(ignore_subscribe_messages=True)
            try:
                # A channel of its own keeps the connection subscribed with no session watched.
                await pubsub.subscribe(self._node_channel)
                self._pubsub = pubsub
                await self._reconcile(pubsub)
                await self._beat()
                if not first:
                    self.reconnects += 1
                first = False
                self._set_up(True)
                delay = BACKOFF_FIRST
                checked = time.monotonic()
                while True:
                    message = await pubsub.get_message(timeout=RECONCILE_SECONDS)
                    if message is not None and message.get("type") == "message":
                        try:
                            self._on_message(message["channel"], message["data"])
                        except Exception:  # a bug must cost one message, not the reader
                            log.exception(
                                "redis: message on %r failed; dropped", message["channel"]
                            )
                    if time.monotonic() - checked >= RECONCILE_SECONDS:
                        checked = time.monotonic()
                        await self._reconcile(pubsub)
            except asyncio.CancelledError:
                raise
            except _FAILURES as exc:
                self._set_up(False, exc)
            finally:
                self._pubsub = None
                with contextlib.suppress(*_FAILURES, RuntimeError):
                    await pubsub.aclose()
            await asyncio.sleep(delay)
            delay = min(2 * delay, BACKOFF_MAX)

    async def _reconcile(self, pubsub: PubSub) -> None:
        """Subscribe to every watched session's channel and only those (a safety net: watch
        and unwatch do it at once, but may race with a reconnect)."""
        wanted = {self.channel(s).encode() for s in self._watched}
        have = {_bytes(c) for c in pubsub.channels}
        have.discard(self._node_channel.encode())
        if wanted - have:
            await pubsub.subscribe(*sorted(wanted - have))
        if have - wanted:
            await pubsub.unsubscribe(*sorted(have - wanted))

    @property
    def _node_channel(self) -> str:
        return f"{self.prefix}node-channel:{self.node_id}"

    def _on_message(self, channel: bytes, data: bytes) -> None:
        name = channel.decode("utf-8", "replace")
        head = f"{self.prefix}frames:"
        if not name.startswith(head) or self.listener is None:
            return
        session = name[len(head) :]
        try:
            # The whole envelope is checked here: anyone who can publish to the Redis server
            # (a buggy or newer node) may send anything, and the reader must outlive it.
            envelope = _unpack(data)
            kind, node = envelope["k"], envelope["n"]
            raw = envelope.get("src") if kind == "s" else None
            source = None if raw is None else SourceInfo.from_dict(raw)
        except (ValueError, TypeError, KeyError, AttributeError, msgpack.UnpackException) as exc:
            log.warning("redis: bad message on %s dropped: %r", name, exc)
            return
        if node == self.node_id or session not in self._watched:
            return  # our own frames come back on channels we watch
        if kind == "f":
            holder = self._remote.get(session)
            if holder is None or envelope.get("c", "") != holder.claim:
                # Not the claim this node knows holds the session: after a split, the other
                # side's source until it hears it lost. Its frames must not mix with these.
                self.fenced += 1
                self._count("fenced")
                return
            frame = decode_fap(envelope.get("d", b""))
            if frame is not None:
                self.received += 1
                self._count("received")
                self.listener.remote_frame(session, frame)
        elif kind == "s" and self._remote.get(session) != source:
            self._remote[session] = source
            self.listener.remote_source(session, source)

    # -- the publisher ------------------------------------------------------------------------
    def publish(self, session: str, fap: bytes) -> None:
        if not self._up:
            self.dropped += 1
            self._count("dropped")
            return
        if len(self._outbox) >= OUTBOX_FRAMES:
            self._outbox.popleft()
            self.dropped += 1
            self._count("dropped")
        envelope = msgpack.packb(
            {"k": "f", "n": self.node_id, "c": self._claims.get(session, ""), "d": fap}
        )
        self._outbox.append((session, envelope, fap))
        self._wake.set()

    async def _publish_forever(self) -> None:
        outbox = self._outbox
        while True:
            await self._wake.wait()
            self._wake.clear()
            while outbox:
                batch = [outbox.popleft() for _ in range(min(len(outbox), BATCH_FRAMES))]
                if not self._up:
                    self.dropped += len(batch)
                    self._count("dropped", len(batch))
                    continue
                pipe = self._redis.pipeline(transaction=False)
                latest: dict[str, bytes] = {}
                for session, envelope, fap in batch:
                    pipe.publish(self.channel(session), envelope)
                    latest[session] = fap
                for session, fap in latest.items():
                    pipe.set(self._latest_key(session), fap, ex=LATEST_TTL)
                try:
                    await pipe.execute()
                except _FAILURES as exc:
                    self.dropped += len(batch)
                    self._count("dropped", len(batch))
                    self._set_up(False, exc)
                else:
                    self.published += len(batch)
                    self._count("published", len(batch))

    # -- sources ------------------------------------------------------------------------------
    def _announce(self, pipe: Any, session: str, source: SourceInfo | None) -> None:
        src = None if source is None else source.to_dict()
        envelope = msgpack.packb({"k": "s", "n": self.node_id, "src": src})
        pipe.publish(self.channel(session), envelope)

    async def claim_source(self, session: str, source: SourceInfo) -> SourceInfo | None:
        source = replace(source, claim=uuid.uuid4().hex)
        value = msgpack.packb(source.to_dict())
        key = self._source_key(session)
        if self._up:
            try:
                if not await self._redis.set(key, value, nx=True, ex=self.ttl):
                    current = await self._redis.get(key)
                    if current is not None:
                        holder = SourceInfo.from_dict(_unpack(current))
                        if holder.node != self.node_id:
                            return holder
                    # Our own claim from an earlier lease (or it just expired): take it over.
                    await self._redis.set(key, value, ex=self.ttl)
                pipe = self._redis.pipeline(transaction=False)
                self._announce(pipe, session, source)
                await pipe.execute()
            except _FAILURES as exc:
                self._set_up(False, exc)
        # Unreachable: granted, so this node keeps serving; the heartbeat registers it later
        # (or, if another node claimed the session meanwhile, finds it lost: source_lost).
        self._held[session] = value
        self._claims[session] = source.claim
        return None

    def release_source(self, session: str) -> None:
        self._claims.pop(session, None)
        value = self._held.pop(session, None)
        if value is not None:
            self._spawn(self._release(session, value))

    async def _release(self, session: str, value: bytes) -> None:
        if not self._up:
            return  # the claim expires by itself
        try:
            released = await self._release_script(keys=[self._source_key(session)], args=[value])
            if released:
                pipe = self._redis.pipeline(transaction=False)
                self._announce(pipe, session, None)
                await pipe.execute()
        except _FAILURES as exc:
            self._set_up(False, exc)

    # -- watching -----------------------------------------------------------------------------
    async def watch(self, session: str) -> Watch:
        self._watched.add(session)
        pubsub = self._pubsub
        if pubsub is None:
            return Watch(None, None)  # the reader subscribes (and resyncs) once connected
        try:
            await pubsub.subscribe(self.channel(session))
            raw_source, raw_latest = await self._redis.mget(
                [self._source_key(session), self._latest_key(session)]
            )
        except _FAILURES as exc:
            self._set_up(False, exc)
            return Watch(None, None)
        source = self._parse_source(raw_source)
        self._remote[session] = source
        return Watch(source, None if raw_latest is None else decode_fap(_bytes(raw_latest)))

    def _parse_source(self, raw: bytes | str | None) -> SourceInfo | None:
        if raw is None:
            return None
        try:
            source = SourceInfo.from_dict(_unpack(raw))
        except (ValueError, TypeError, KeyError, msgpack.UnpackException):
            return None
        return None if source.node == self.node_id else source

    def unwatch(self, session: str) -> None:
        self._watched.discard(session)
        self._remote.pop(session, None)
        pubsub = self._pubsub
        if pubsub is not None:
            self._spawn(self._unsubscribe(pubsub, session))

    def forget(self, session: str) -> None:
        """Stop watching the session and give up a claim this node may still hold.

        ``latest:<session>`` and ``source:<session>`` are shared by the cluster and stay: the
        source key belongs to whichever node holds it (ours is released, compare-and-delete),
        and the latest pose is what a viewer joining on any node is sent; both expire by
        themselves (the claim after ``ttl`` without a heartbeat, the pose after
        ``LATEST_TTL``), so no node has to decide that the others are done with a session.
        """
        if session in self._watched:  # e.g. a watch that began after its viewer had left
            self.unwatch(session)
        self._remote.pop(session, None)
        self.release_source(session)

    async def _unsubscribe(self, pubsub: PubSub, session: str) -> None:
        if session in self._watched:
            return  # watched again meanwhile
        with contextlib.suppress(*_FAILURES, RuntimeError):
            await pubsub.unsubscribe(self.channel(session))

    # -- heartbeat: registry, claims, vanished sources ----------------------------------------
    async def _heartbeat_forever(self) -> None:
        while True:
            await asyncio.sleep(self.heartbeat)
            if self._pubsub is None:
                continue  # the reader is reconnecting; it beats once connected
            try:
                await self._beat()
            except _FAILURES as exc:
                self._set_up(False, exc)
            else:
                self._set_up(True)

    async def _beat(self) -> None:
        """Register this node and its claims; reconcile the sources of watched sessions."""
        summary = self.listener.node_summary() if self.listener is not None else {}
        pipe = self._redis.pipeline(transaction=False)
        pipe.set(self._node_key(self.node_id), msgpack.packb(summary), ex=self.ttl)
        pipe.sadd(self._nodes_key, self.node_id)
        await pipe.execute()
        for session, value in list(self._held.items()):
            ok = await self._refresh_script(
                keys=[self._source_key(session)], args=[value, self.ttl]
            )
            if not ok and self._held.get(session) == value:
                # Another node claimed the session while Redis was away from one of us: one
                # claim stands in Redis, and it is not ours. Our source stops (1013).
                log.warning(
                    "redis: another node claimed session=%s while this one held its source; "
                    "closing this node's source",
                    session,
                )
                self._held.pop(session, None)
                self._claims.pop(session, None)
                if self.listener is not None:
                    self.listener.source_lost(session)
        watched = sorted(self._watched)
        if not watched:
            return
        raws = await self._redis.mget([self._source_key(s) for s in watched])
        for session, raw in zip(watched, raws, strict=True):
            source = self._parse_source(raw)
            if session in self._watched and self._remote.get(session) != source:
                self._remote[session] = source
                if self.listener is not None:
                    self.listener.remote_source(session, source)

    async def cluster(self) -> dict[str, dict[str, SessionSummary]]:
        if not self._up:
            return {}
        try:
            members = await self._redis.smembers(self._nodes_key)
            nodes = sorted(n for n in (_bytes(m).decode() for m in members) if n != self.node_id)
            if not nodes:
                return {}
            raws = await self._redis.mget([self._node_key(n) for n in nodes])
        except _FAILURES as exc:
            self._set_up(False, exc)
            return {}
        out: dict[str, dict[str, SessionSummary]] = {}
        gone = []
        for node, raw in zip(nodes, raws, strict=True):
            if raw is None:
                gone.append(node)
                continue
            with contextlib.suppress(ValueError, TypeError, msgpack.UnpackException):
                out[node] = dict(_unpack(raw))
        if gone:
            with contextlib.suppress(*_FAILURES):
                await self._redis.srem(self._nodes_key, *gone)
        return out
