"""An evicted session leaves nothing behind, in the hub or its backend; a pinned one is never
evicted."""

from __future__ import annotations

import asyncio
import gc
import time
import weakref
from collections.abc import Iterator

import pytest

from protocol.frame import FapFrame
from protocol.messages import Codec, FapMessage
from protocol.wire import encode
from server.hub.backend import MemoryBackend, MemoryBroker, SourceInfo
from server.hub.hub import Hub, HubFullError
from server.hub.metrics import Metrics
from server.hub.redis_backend import RedisBackend


class _NoFaces:
    def ready_face(self, face_id: str) -> None:
        return None

    def face_failed(self, face_id: str, error: str) -> None:
        raise AssertionError(f"face {face_id} failed: {error}")

    def failure(self, face_id: str) -> str | None:
        return None


@pytest.fixture
def no_cyclic_gc() -> Iterator[None]:
    """What the server's raised GC thresholds amount to between two full collections."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


@pytest.mark.usefixtures("no_cyclic_gc")
async def test_an_evicted_session_is_freed_without_the_cyclic_collector() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=4)
    try:
        refs = [weakref.ref(hub.session(f"s{i}", for_source=True)) for i in range(40)]  # 36 evicted
        await asyncio.sleep(0)  # the cancelled processors run their cancellation
        await asyncio.sleep(0)  # and the done callbacks run
        alive = [i for i, ref in enumerate(refs) if ref() is not None]
        assert alive == [36, 37, 38, 39]
    finally:
        await hub.close()


async def test_eviction_tells_the_backend_to_forget_the_session() -> None:
    forgotten: list[str] = []

    class Spy(MemoryBackend):
        def forget(self, session: str) -> None:
            forgotten.append(session)
            super().forget(session)

    hub = Hub(_NoFaces(), Metrics(), max_sessions=2, backend=Spy("spy"))
    try:
        for name in ("a", "b", "c", "d"):
            hub.session(name, for_source=True)
        assert forgotten == ["a", "b"]
        assert sorted(hub.sessions) == ["c", "d"]
    finally:
        await hub.close()


def _fap_bytes(number: int) -> bytes:
    frame = FapFrame.from_mapping({3: float(number)}, number=number, timestamp=time.time())
    return encode(FapMessage(frame))


async def test_memory_backend_forget_keeps_what_other_nodes_still_use() -> None:
    broker = MemoryBroker()
    a, b = MemoryBackend("a", broker), MemoryBackend("b", broker)
    a.publish("watched", _fap_bytes(1))
    await b.watch("watched")
    a.publish("sourced", _fap_bytes(2))
    assert await b.claim_source("sourced", SourceInfo("b", 30.0)) is None
    a.publish("idle", _fap_bytes(3))
    await a.watch("idle")
    for session in ("watched", "sourced", "idle"):
        a.forget(session)
    assert "watched" in broker.latest  # b's viewers watch it
    assert broker.sources["sourced"].node == "b"  # b's claim is b's
    assert "sourced" in broker.latest
    assert "idle" not in broker.latest
    assert "idle" not in broker.watchers
    b.forget("watched")
    b.forget("sourced")
    assert broker.latest == {}
    assert broker.watchers == {}
    assert broker.sources == {}


async def test_redis_backend_forget_drops_this_nodes_state_only() -> None:
    backend = RedisBackend("redis://127.0.0.1:1/0", "n1")  # never started: no connection made
    try:
        backend._watched.add("s")
        backend._remote["s"] = SourceInfo("n2", 30.0)
        backend._held["s"] = b"claim"
        backend.forget("s")
        backend.forget("never-seen")
        assert backend._watched == set()
        assert backend._remote == {}
        assert backend._held == {}
        await asyncio.gather(*backend._pending)  # the release is a no-op while Redis is down
    finally:
        await backend.close()


async def test_a_pinned_session_is_never_evicted() -> None:
    # The demo session is idle for a tick whenever a live source leaves it: a session
    # arriving then used to evict it, and the demo could never come back into a full hub.
    hub = Hub(_NoFaces(), Metrics(), max_sessions=2)
    try:
        hub.pin("demo")
        hub.session("demo")
        for name in ("a", "b", "c"):
            hub.session(name, for_source=True)
        assert sorted(hub.sessions) == ["c", "demo"]
    finally:
        await hub.close()


async def test_viewers_on_made_up_sessions_never_lock_out_a_source() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=4)
    try:
        squatters = [hub.add_viewer(f"made-up-{i}", "demo", Codec.Q16Z, False) for i in range(15)]
        lease = hub.attach_source("live", 30.0)  # squatted full: a source still gets its session
        assert lease.session.name == "live"
        for i in range(3):
            hub.attach_source(f"live-{i}", 30.0)
        with pytest.raises(HubFullError, match="4 sessions with a source"):
            hub.attach_source("one-too-many", 30.0)  # the cap on sources' sessions still holds
        assert all(not v.mailbox.closed for v in squatters)  # nobody was thrown out for it
    finally:
        await hub.close()


async def test_sessions_with_only_viewers_are_bounded_too() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=2)
    try:
        for i in range(8):  # 4 x max_sessions
            hub.add_viewer(f"v{i}", "demo", Codec.Q16Z, False)
        with pytest.raises(HubFullError, match="8 sessions that only have viewers"):
            hub.add_viewer("v8", "demo", Codec.Q16Z, False)
        hub.attach_source("s", 30.0)  # and they still leave room for sources
    finally:
        await hub.close()


async def test_a_viewers_only_session_counts_once_a_source_joins_it() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=1)
    try:
        hub.attach_source("first", 30.0)
        hub.add_viewer("watched", "demo", Codec.Q16Z, False)
        with pytest.raises(HubFullError, match="1 sessions with a source"):
            hub.attach_source("watched", 30.0)
    finally:
        await hub.close()


async def test_viewers_only_sessions_never_evict_a_sessions_held_pose() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=1)
    try:
        lease = hub.attach_source("sourced", 30.0)
        hub.detach_source(lease)  # idle now, its pose held for the next viewer
        for i in range(12):  # 3 x the 4 viewer-only places: each wave evicts the idle ones
            viewer = hub.add_viewer(f"made-up-{i}", "demo", Codec.Q16Z, False)
            hub.remove_viewer(viewer)
        assert "sourced" in hub.sessions
    finally:
        await hub.close()
