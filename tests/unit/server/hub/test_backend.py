"""The hub backend semantics, with two hubs sharing one in-memory broker (no network).

The same rules hold over Redis (tests/integration/test_redis_cluster.py): frames of a source on
one node reach the viewers of another in order, a late joiner elsewhere gets the current pose, a
session's source is exclusive across nodes, viewers learn when a remote source comes and goes,
and a node's built-in demo steps aside for a live source on another node.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest
from numpy.typing import NDArray

from protocol.frame import FapFrame
from protocol.messages import Codec, DeltaFrame, Status
from protocol.wire import decode
from server.config import load_config
from server.errors import ConfigError
from server.hub.backend import MemoryBackend, MemoryBroker, SourceInfo
from server.hub.hub import Hub, SessionBusyError
from server.hub.mailbox import Packet
from server.hub.metrics import Metrics
from server.hub.session import Viewer


class TinyFace:
    """Three vertices that all move by open_jaw (FAP 3) along x: the pose is readable."""

    vertex_count = 3
    bbox_diagonal = 1.0

    def __init__(self) -> None:
        self.deforms = 0

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object:
        self.deforms += 1
        out[:] = 0.0
        out[:, 0] = frame.values[2] * 1e-3
        return out


class Faces:
    def __init__(self) -> None:
        self.face = TinyFace()

    def ready_face(self, face_id: str) -> TinyFace | None:
        return self.face if face_id == "tiny" else None

    def face_failed(self, face_id: str, error: str) -> None:
        raise AssertionError(f"face {face_id} failed: {error}")

    def failure(self, face_id: str) -> str | None:
        return None


def fap(number: int) -> FapFrame:
    return FapFrame.from_mapping({3: float(number)}, number=number, timestamp=time.time())


@pytest.fixture
async def pair() -> AsyncIterator[tuple[Hub, Hub, Faces, Faces]]:
    broker = MemoryBroker()
    faces_a, faces_b = Faces(), Faces()
    a = Hub(faces_a, Metrics(), backend=MemoryBackend("a", broker))
    b = Hub(faces_b, Metrics(), backend=MemoryBackend("b", broker))
    await a.start()
    await b.start()
    yield a, b, faces_a, faces_b
    await a.close()
    await b.close()


async def next_message(viewer: Viewer, seconds: float = 2.0) -> DeltaFrame | Status:
    async with asyncio.timeout(seconds):
        item = await viewer.mailbox.get()
    assert item is not None
    data = item.data if isinstance(item, Packet) else item
    assert isinstance(data, bytes), "these tests have no paused transport: no half-run sends"
    message = decode(data)
    assert isinstance(message, DeltaFrame | Status)
    return message


async def next_delta(viewer: Viewer) -> DeltaFrame:
    while True:
        message = await next_message(viewer)
        if isinstance(message, DeltaFrame):
            return message


async def next_status(viewer: Viewer, present: bool) -> Status:
    while True:
        message = await next_message(viewer)
        if isinstance(message, Status) and message.source_present == present:
            return message


async def test_frames_of_a_source_on_a_reach_viewers_on_b_in_order(
    pair: tuple[Hub, Hub, Faces, Faces],
) -> None:
    a, b, faces_a, faces_b = pair
    watcher = b.add_viewer("s", "tiny", Codec.F32, False)
    await asyncio.sleep(0)
    lease = await a.claim_source("s", 30.0, peer="test")
    status = await next_status(watcher, True)
    assert status.message == "source connected on node a"
    for n in range(1, 21):
        assert a.publish(lease, fap(n), time.monotonic())
        delta = await next_delta(watcher)
        assert delta.number == n
        assert np.frombuffer(delta.payload, "<f4")[0] == pytest.approx(n * 1e-3)
    # Node A has no viewers: it deformed nothing; B deformed each frame once.
    assert faces_a.face.deforms == 0
    assert faces_b.face.deforms == 20
    snap = b.sessions["s"].snapshot()
    assert snap["source_present"]
    assert snap["source"] == {"declared_fps": 30.0, "builtin": False, "node": "a"}


async def test_a_late_viewer_on_b_gets_the_current_pose(
    pair: tuple[Hub, Hub, Faces, Faces],
) -> None:
    a, b, _, _ = pair
    lease = await a.claim_source("late", 30.0)
    for n in range(1, 6):
        a.publish(lease, fap(n), time.monotonic())
    late = b.add_viewer("late", "tiny", Codec.F32, False)
    assert (await next_status(late, True)).message == "source connected on node a"
    assert (await next_delta(late)).number == 5


async def test_the_source_is_exclusive_across_nodes_and_its_loss_is_announced(
    pair: tuple[Hub, Hub, Faces, Faces],
) -> None:
    a, b, _, _ = pair
    watcher = b.add_viewer("x", "tiny", Codec.F32, False)
    await asyncio.sleep(0)
    lease = await a.claim_source("x", 30.0)
    await next_status(watcher, True)
    with pytest.raises(SessionBusyError, match="on node a"):
        await b.claim_source("x", 30.0)
    a.detach_source(lease)
    gone = await next_status(watcher, False)
    assert gone.message == "source gone"
    # Now B may take the session's source.
    lease_b = await b.claim_source("x", 30.0)
    assert lease_b.active
    with pytest.raises(SessionBusyError):
        await a.claim_source("x", 30.0)


async def test_the_local_demo_steps_aside_for_a_remote_source(
    pair: tuple[Hub, Hub, Faces, Faces],
) -> None:
    a, b, _, _ = pair
    demo = b.attach_source("demo", 30.0, peer="builtin", preemptible=True)
    watcher = b.add_viewer("demo", "tiny", Codec.F32, False)
    await asyncio.sleep(0)
    b.publish(demo, fap(900), time.monotonic())
    assert (await next_delta(watcher)).number == 900
    live = await a.claim_source("demo", 30.0)  # the demo is not claimed cluster-wide
    await asyncio.sleep(0)
    assert not demo.active
    assert demo.ended.is_set()
    with pytest.raises(SessionBusyError, match="another node"):
        b.attach_source("demo", 30.0, peer="builtin", preemptible=True)
    a.publish(live, fap(1), time.monotonic())
    assert (await next_delta(watcher)).number == 1


async def test_registry_lists_every_nodes_sessions(pair: tuple[Hub, Hub, Faces, Faces]) -> None:
    a, b, _, _ = pair
    await a.claim_source("reg", 30.0)
    b.add_viewer("reg", "tiny", Codec.Q16, False)
    b.add_viewer("reg", "tiny", Codec.F32, False)
    cluster = await b.backend.cluster()
    assert set(cluster) == {"a"}
    assert cluster["a"]["reg"]["source_present"]
    assert b.cluster.node_summary()["reg"]["viewers"] == 2


async def test_watching_stops_with_the_last_viewer(pair: tuple[Hub, Hub, Faces, Faces]) -> None:
    a, b, _, faces_b = pair
    watcher = b.add_viewer("w", "tiny", Codec.F32, False)
    await asyncio.sleep(0)
    lease = await a.claim_source("w", 30.0)
    a.publish(lease, fap(1), time.monotonic())
    await next_delta(watcher)
    b.remove_viewer(watcher)
    assert not b.sessions["w"].watching
    before = faces_b.face.deforms
    a.publish(lease, fap(2), time.monotonic())
    await asyncio.sleep(0.01)
    assert faces_b.face.deforms == before


async def test_a_lone_hub_shares_nothing() -> None:
    hub = Hub(Faces(), Metrics())
    await hub.start()
    try:
        assert not hub.backend.shared
        viewer = hub.add_viewer("solo", "tiny", Codec.F32, False)
        assert not hub.sessions["solo"].watching
        lease = await hub.claim_source("solo", 30.0)
        hub.publish(lease, fap(1), time.monotonic())
        assert (await next_delta(viewer)).number == 1
        assert await hub.backend.cluster() == {}
    finally:
        await hub.close()


def test_redis_settings_from_the_environment() -> None:
    cfg = load_config(env={"FACECAST_REDIS": "redis://10.0.0.5:6379/2", "FACECAST_NODE_ID": "n1"})
    assert cfg.redis == "redis://10.0.0.5:6379/2"
    assert cfg.node_id == "n1"
    assert load_config(env={}).redis is None
    with pytest.raises(ConfigError, match="redis"):
        load_config(env={"FACECAST_REDIS": "http://localhost:6379"})
    with pytest.raises(ConfigError, match="node_id"):
        load_config(env={"FACECAST_NODE_ID": "../x"})


async def test_a_node_whose_redis_never_answers_says_so_at_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from server.hub.redis_backend import RedisBackend

    # Nothing listens on the discard port of loopback: every connection is refused at once.
    backend = RedisBackend("redis://127.0.0.1:9/0", "lonely", heartbeat=0.2)
    hub = Hub(Faces(), Metrics(), backend=backend)
    with caplog.at_level("WARNING", logger="server.hub.redis_backend"):
        await hub.start()
        try:
            for _ in range(100):  # the first attempt fails within the 1 s connect timeout
                if "redis down" in caplog.text:
                    break
                await asyncio.sleep(0.05)
            assert "redis down url=redis://127.0.0.1:9/0 node=lonely" in caplog.text
            assert "serving local sessions only" in caplog.text
            assert backend.health()["redis"] == "down"
            # and the node still serves its own sessions
            viewer = hub.add_viewer("solo", "tiny", Codec.F32, False)
            lease = await hub.claim_source("solo", 30.0)
            hub.publish(lease, fap(1), time.monotonic())
            assert (await next_delta(viewer)).number == 1
        finally:
            await hub.close()
    assert caplog.text.count("redis down") == 1  # said once, not on every retry


class SlowClaims(MemoryBackend):
    """A backend whose claim takes a network round trip, as Redis's does."""

    async def claim_source(self, session: str, source: SourceInfo) -> SourceInfo | None:
        await asyncio.sleep(0.01)
        return await super().claim_source(session, source)


async def test_two_sources_racing_for_a_session_leave_the_winner_its_claim() -> None:
    # Both hellos used to pass the "already has a source" check before the claim's await;
    # the loser's rollback then released the shared claim that the winner still needed, and
    # another node could take a second live source for the session.
    broker = MemoryBroker()
    a = Hub(Faces(), Metrics(), backend=SlowClaims("a", broker))
    b = Hub(Faces(), Metrics(), backend=MemoryBackend("b", broker))
    await a.start()
    await b.start()
    try:
        results = await asyncio.gather(
            a.claim_source("race", 30.0, peer="one"),
            a.claim_source("race", 30.0, peer="two"),
            return_exceptions=True,
        )
        (winner,) = [r for r in results if not isinstance(r, BaseException)]
        (loser,) = [r for r in results if isinstance(r, BaseException)]
        assert isinstance(loser, SessionBusyError)
        assert winner.active
        assert broker.sources["race"].node == "a"  # the claim is still the winner's
        with pytest.raises(SessionBusyError, match="on node a"):
            await b.claim_source("race", 30.0)
        a.detach_source(winner)  # and once it leaves, the session is free again
        assert (await a.claim_source("race", 30.0)).active
    finally:
        await a.close()
        await b.close()


class Listener:
    def __init__(self) -> None:
        self.sources: list[tuple[str, SourceInfo | None]] = []

    def remote_frame(self, session: str, frame: FapFrame) -> None:
        pass

    def remote_source(self, session: str, source: SourceInfo | None) -> None:
        self.sources.append((session, source))


@pytest.mark.parametrize(
    "envelope",
    [
        {"k": "s", "n": "x", "src": {"node": "x"}},  # fields missing
        {"k": "s", "n": "x", "src": "a string"},
        {"k": "s", "n": "x", "src": {"node": "x", "fps": "fast", "peer": ""}},
        {"k": "s"},
        [1, 2, 3],
    ],
)
def test_a_malformed_redis_message_is_dropped_not_fatal(
    envelope: object, caplog: pytest.LogCaptureFixture
) -> None:
    # A bad source announcement used to raise out of the pub/sub reader and end it for
    # good, while the node went on reporting Redis as up.
    import msgpack

    from server.hub.redis_backend import RedisBackend

    backend = RedisBackend("redis://127.0.0.1:9/0", "me")
    listener = Listener()
    backend.listener = listener  # type: ignore[assignment]
    backend._watched.add("s")
    channel = f"{backend.prefix}frames:s".encode()
    backend._on_message(channel, msgpack.packb(envelope))
    assert listener.sources == []
    assert "bad message" in caplog.text
    good = {"k": "s", "n": "x", "src": SourceInfo("x", 30.0, "p").to_dict()}
    backend._on_message(channel, msgpack.packb(good))
    assert listener.sources == [("s", SourceInfo("x", 30.0, "p"))]


async def test_status_fps_out_is_what_each_viewer_gets(monkeypatch: pytest.MonkeyPatch) -> None:
    # One status goes to every viewer, so fps_out is the session's per-viewer rate: 30 with
    # three viewers on a 30 fps source (it once said 90, then 10 to the third viewer joining).
    clock = [1000.0]
    monkeypatch.setattr("server.hub.hub.time.monotonic", lambda: clock[0])
    hub = Hub(Faces(), Metrics())
    try:
        viewers = [hub.add_viewer("rate", "tiny", Codec.F32, False) for _ in range(3)]
        lease = await hub.claim_source("rate", 30.0)
        for n in range(1, 61):  # two seconds at 30 fps
            clock[0] = 1000.0 + n / 30.0
            assert hub.publish(lease, fap(n), clock[0])
            await asyncio.sleep(0)
        for _ in range(20):
            await asyncio.sleep(0)  # let the session's processor fan the last frames out
        late = hub.add_viewer("rate", "tiny", Codec.F32, False)
        status = await next_status(late, True)
        assert status.fps_out == 30.0
        assert status.viewers == 4
        assert all(v.last_seq > 0 for v in viewers)  # the three got the frames
    finally:
        await hub.close()


@pytest.mark.parametrize(
    ("url", "shown"),
    [
        ("redis://127.0.0.1:6379/0", "redis://127.0.0.1:6379/0"),
        ("redis://u:pw@h:6379/0", "redis://u:***@h:6379/0"),
        ("redis://h:6379/0?password=s3cret", "redis://h:6379/0?password=***"),
        ("unix:///run/redis.sock?db=0&password=pw", "unix:///run/redis.sock?db=0&password=***"),
        ("rediss://h/1?username=bob&password=x", "rediss://h/1?username=***&password=***"),
    ],
)
def test_redis_credentials_never_show(url: str, shown: str) -> None:
    # /healthz (unauthenticated) and the log show the URL: redis-py also reads the password
    # from the query string, the usual form for unix sockets, which used to show as given.
    from server.hub.redis_backend import redacted

    assert redacted(url) == shown
