"""Two (or three) real ``facecast serve --redis`` nodes sharing sessions through a real Redis.

Redis is Debian's ``redis-server`` on 127.0.0.1 at a free port, without persistence, in a tmp
dir; the tests skip when it is not installed. Shown here: a source on node A reaches viewers on
node B with every frame in order; a viewer joining B late gets the current pose; a stopped node's
source reconnects to another node and the session goes on; a Redis restart is survived by both
nodes within 5 s without restarting them; a two-node load test (smoke size).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from protocol.messages import Codec, DeltaFrame, FapMessage, SourceHello, Status, Welcome
from protocol.wire import encode
from tests.support.live_server import (
    ServerProcess,
    close_code,
    collect_deltas,
    frame,
    recv_message,
    recv_until,
    send_frames,
    source,
    viewer,
    ws_connect,
)

REDIS_SERVER = shutil.which("redis-server") or "/usr/bin/redis-server"
pytestmark = pytest.mark.skipif(
    not Path(REDIS_SERVER).is_file(),
    reason="redis-server is not installed (Debian package redis-server; make system-packages)",
)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass
class RedisProcess:
    """``redis-server`` on 127.0.0.1:``port``, no persistence, working dir ``folder``."""

    port: int
    folder: Path
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> RedisProcess:
        self.proc = subprocess.Popen(
            [
                REDIS_SERVER,
                "--bind",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                str(self.folder),
                "--protected-mode",
                "yes",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2) as sock,
            ):
                sock.sendall(b"PING\r\n")
                if sock.recv(16).startswith(b"+PONG"):
                    return self
            threading.Event().wait(0.05)
        self.kill()
        raise RuntimeError(f"redis-server did not answer on port {self.port}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


@pytest.fixture(scope="module")
def redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisProcess]:
    server = RedisProcess(free_port(), tmp_path_factory.mktemp("redis")).start()
    yield server
    server.kill()


def node(weights_cache: Path, redis: RedisProcess, name: str) -> ServerProcess:
    return ServerProcess(
        ["--cache-dir", str(weights_cache), "--redis", redis.url, "--node-id", name],
        env={
            "FACECAST_REDIS_HEARTBEAT": "0.5",
            "FACECAST_SOURCE_IDLE_TIMEOUT": "20",
            "FACECAST_MAX_CONNECTIONS_PER_HOST": "0",
        },
    ).start()


@pytest.fixture(scope="module")
def cluster(weights_cache: Path, redis: RedisProcess) -> Iterator[tuple[ServerProcess, ...]]:
    a = node(weights_cache, redis, "node-a")
    b = node(weights_cache, redis, "node-b")
    yield a, b
    a.stop()
    b.stop()


async def health(server: ServerProcess) -> dict[str, object]:
    async with httpx.AsyncClient(base_url=server.base, timeout=3.0) as http:
        data: dict[str, object] = (await http.get("/healthz")).json()
        return data


async def wait_for(predicate: object, seconds: float) -> float:
    """Poll the async ``predicate`` until it is true; returns the seconds it took."""
    start = time.monotonic()
    while True:
        if await predicate():  # type: ignore[operator]
            return time.monotonic() - start
        if time.monotonic() - start > seconds:
            raise AssertionError(f"condition not met within {seconds} s")
        await asyncio.sleep(0.05)


async def test_source_on_a_reaches_viewers_on_b_every_frame_in_order(
    cluster: tuple[ServerProcess, ...],
) -> None:
    a, b = cluster
    session = "redis-order"
    async with (
        viewer(b, session, Codec.F32) as (v1, info),
        viewer(b, session, Codec.Q16Z) as (v2, _),
    ):
        await asyncio.sleep(0.3)  # B subscribes to the session's channel
        async with source(a, session) as src:
            # The source on A is announced to the viewers on B.
            status = await recv_until(v1, Status)
            while not status.source_present:
                status = await recv_until(v1, Status)
            assert status.message is not None
            assert "node-a" in status.message
            numbers = range(1, 61)
            sender = asyncio.create_task(send_frames(src, numbers, fps=30.0))
            got1, _ = await collect_deltas(v1, numbers[-1])
            got2, _ = await collect_deltas(v2, numbers[-1])
            await sender
            # Every frame, in order, to each viewer of the other node.
            assert [d.number for d in got1] == list(numbers)
            assert [d.number for d in got2] == list(numbers)
            assert info.vertices > 0
            async with httpx.AsyncClient(base_url=b.base, timeout=3.0) as http:
                snap = (await http.get(f"/api/sessions/{session}")).json()
                listed = {s["id"]: s for s in (await http.get("/api/sessions")).json()}
                metrics = (await http.get("/metrics")).text
            # B answers for the cluster: the source is on A, the viewers on B.
            assert snap["source_present"]
            nodes = {n["node"]: n for n in snap["nodes"]}
            assert nodes["node-a"]["source_present"]
            assert nodes["node-b"]["viewers"] == 2
            assert listed[session]["viewers"] == 2
            # Each frame was deformed on B, once, from the FAP frame that came through Redis.
            assert "facecast_redis_up 1.0" in metrics
            received = [line for line in metrics.splitlines() if 'direction="received"' in line]
            assert received
            assert float(received[0].split()[-1]) >= 60


async def test_late_viewer_on_b_gets_the_current_pose(cluster: tuple[ServerProcess, ...]) -> None:
    a, b = cluster
    session = "redis-late"
    async with source(a, session) as src:
        await send_frames(src, range(1, 11), fps=30.0)
        # B has never seen the session, yet lists it (from A's registry entry).
        async with httpx.AsyncClient(base_url=b.base, timeout=3.0) as http:

            async def listed_on_b() -> bool:
                reply = await http.get(f"/api/sessions/{session}")
                # Entries are as fresh as A's last heartbeat (0.5 s here).
                return reply.status_code == 200 and reply.json()["latest_frame"] == 10

            await wait_for(listed_on_b, 3.0)
            snap = (await http.get(f"/api/sessions/{session}")).json()
            assert snap["source"]["node"] == "node-a"
            assert snap["source_present"]
            assert session in {s["id"] for s in (await http.get("/api/sessions")).json()}
        # Nobody on B watched this session before: the pose comes from the latest-frame key.
        async with viewer(b, session, Codec.F32) as (v, _):
            delta = await recv_until(v, DeltaFrame, seconds=5.0)
            assert delta.number == 10
            # And the live stream follows.
            await send_frames(src, range(11, 14), fps=30.0)
            got, _ = await collect_deltas(v, 13)
            assert [d.number for d in got] == [11, 12, 13]


async def test_second_source_on_another_node_is_refused(
    cluster: tuple[ServerProcess, ...],
) -> None:
    a, b = cluster
    session = "redis-exclusive"
    async with source(a, session), ws_connect(f"{b.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, 30.0, None)))
        assert await close_code(ws) == 1013


async def test_redis_restart_both_nodes_recover_within_5_s(
    cluster: tuple[ServerProcess, ...], redis: RedisProcess
) -> None:
    a, b = cluster
    session = "redis-restart"
    async with viewer(b, session, Codec.F32) as (v, _), source(a, session) as src:
        await asyncio.sleep(0.3)
        await send_frames(src, range(1, 6), fps=30.0)
        got, _ = await collect_deltas(v, 5)
        assert got[-1].number == 5

        redis.kill()

        async def both_down() -> bool:
            states = [(await health(n)).get("redis") for n in (a, b)]
            return states == ["down", "down"]

        await wait_for(both_down, 5.0)
        assert (await health(a))["status"] == "degraded"
        # A keeps serving its own viewers while Redis is away.
        async with viewer(a, session, Codec.F32) as (local, _):
            await send_frames(src, range(6, 9), fps=30.0)
            got, _ = await collect_deltas(local, 8)
            assert got[-1].number == 8

        redis.start()  # same port, empty: no keys survive
        restarted = time.monotonic()

        async def both_up() -> bool:
            states = [(await health(n)).get("redis") for n in (a, b)]
            return states == ["up", "up"]

        await wait_for(both_up, 5.0)
        # Frames flow A -> B again, with no restart of either node.
        number = 100
        deadline = restarted + 5.0
        while True:
            await src.send(encode(FapMessage(frame(number))))
            number += 1
            with contextlib.suppress(TimeoutError):
                msg = await recv_message(v, 0.1)
                if isinstance(msg, DeltaFrame) and msg.number >= 100:
                    break
            assert time.monotonic() < deadline, "no frame from A on B within 5 s of the restart"
        recovered = time.monotonic() - restarted
        print(f"redis restarted: frames A -> B again after {recovered:.2f} s")
        assert recovered < 5.0
        for n in (a, b):
            assert n.proc is not None
            assert n.proc.poll() is None  # neither node restarted
            assert n.logged("redis down")
            assert n.logged("redis up")


async def test_node_stopped_source_reconnects_to_b_and_session_goes_on(
    cluster: tuple[ServerProcess, ...], redis: RedisProcess, weights_cache: Path
) -> None:
    _, b = cluster
    c = node(weights_cache, redis, "node-c")
    session = "redis-failover"
    try:
        async with viewer(b, session, Codec.F32) as (v, _):
            await asyncio.sleep(0.3)
            async with ws_connect(f"{c.ws}/ws/source") as src:
                await src.send(encode(SourceHello(session, 30.0, None)))
                await recv_until(src, Welcome)
                await send_frames(src, range(1, 11), fps=30.0)
                got, _ = await collect_deltas(v, 10)
                assert [d.number for d in got] == list(range(1, 11))
                stopping = asyncio.create_task(asyncio.to_thread(c.stop))
                with contextlib.suppress(Exception):
                    while True:  # until node C closes the source (1001)
                        await recv_message(src, 10.0)
                await stopping
            statuses: list[Status] = []
            with contextlib.suppress(TimeoutError):
                while True:
                    msg = await recv_message(v, 1.0)
                    if isinstance(msg, Status):
                        statuses.append(msg)
                        if not msg.source_present:
                            break
            assert statuses  # viewers learn of the loss
            assert not statuses[-1].source_present
            # The source reconnects to B (its claim was released when C stopped).
            attempts = 0
            for _attempt in range(20):
                attempts += 1
                async with ws_connect(f"{b.ws}/ws/source") as src:
                    await src.send(encode(SourceHello(session, 30.0, None)))
                    reply = await recv_message(src)
                    if not isinstance(reply, Welcome):
                        await asyncio.sleep(0.25)
                        continue
                    await send_frames(src, range(11, 21), fps=30.0)
                    got, _ = await collect_deltas(v, 20)
                    assert [d.number for d in got] == list(range(11, 21))
                    break
            else:
                raise AssertionError("node B never accepted the source after node C stopped")
            print(f"failover: node B accepted the source at attempt {attempts}")
    finally:
        c.stop()


def test_two_node_loadtest_smoke(cluster: tuple[ServerProcess, ...]) -> None:
    """Viewers on both nodes at once, the source on the first: frames cross through Redis."""
    from client.load.config import LoadtestConfig
    from client.load.runner import run_loadtest

    a, b = cluster
    cfg = LoadtestConfig(
        url=a.ws,
        extra_urls=(b.ws,),
        session="redis-load",
        steps=(20,),
        seconds=2.0,
        processes=2,
        warmup=0.5,
    )
    lines: list[str] = []
    report = asyncio.run(run_loadtest(cfg, lines.append))
    (step,) = report["steps"]
    assert report["config"]["urls"] == [a.ws, b.ws]
    assert step["connected"] == 20, step["errors"]
    assert 20.0 < step["fps_median"] < 32.0
    assert [s["url"] for s in step["servers"]] == [a.ws, b.ws]
    assert lines


async def test_crashed_node_claim_expires_and_viewers_learn_the_source_left(
    cluster: tuple[ServerProcess, ...], redis: RedisProcess, weights_cache: Path
) -> None:
    _, b = cluster
    d = node(weights_cache, redis, "node-d")
    session = "redis-crash"
    try:
        async with viewer(b, session, Codec.F32) as (v, _):
            await asyncio.sleep(0.3)
            async with ws_connect(f"{d.ws}/ws/source") as src:
                await src.send(encode(SourceHello(session, 30.0, None)))
                await recv_until(src, Welcome)
                await send_frames(src, range(1, 4), fps=30.0)
                await collect_deltas(v, 3)
                assert d.proc is not None
                d.proc.kill()  # no goodbye: its claim must lapse by itself
                killed = time.monotonic()
                status = await recv_until(v, Status, seconds=10.0)
                while status.source_present:
                    status = await recv_until(v, Status, seconds=10.0)
                # Within the claim's expiry (3 heartbeats of 0.5 s, at least 3 s) plus one beat.
                assert time.monotonic() - killed < 5.0
                assert status.message == "source gone"
            async with source(b, session) as src_b:  # the session is free again
                await send_frames(src_b, range(4, 6), fps=30.0)
                got, _ = await collect_deltas(v, 5)
                assert got[-1].number == 5
    finally:
        d.stop()


async def test_node_starts_and_serves_alone_when_redis_is_unreachable(
    weights_cache: Path, tmp_path: Path
) -> None:
    nowhere = RedisProcess(free_port(), tmp_path)  # never started
    lone = node(weights_cache, nowhere, "node-lone")
    try:
        state = await health(lone)
        assert state["redis"] == "down"
        assert state["status"] == "degraded"
        async with viewer(lone, "demo", Codec.Q16Z) as (v, _):
            assert isinstance(await recv_until(v, DeltaFrame), DeltaFrame)
        async with httpx.AsyncClient(base_url=lone.base, timeout=3.0) as http:
            metrics = (await http.get("/metrics")).text
        assert "facecast_redis_up 0.0" in metrics
    finally:
        lone.stop()


async def _stream(ws: ClientConnection, first: int, stop: asyncio.Event) -> int | None:
    """Send frames numbered from ``first`` at 30 fps until ``stop`` or the server closes the
    connection; the close code then (None while still open)."""
    n = first
    try:
        while not stop.is_set():
            await ws.send(encode(FapMessage(frame(n))))
            n += 1
            await asyncio.sleep(1 / 30)
    except ConnectionClosed as exc:
        return exc.rcvd.code if exc.rcvd is not None else None
    return None


@pytest.mark.timeout(120)
async def test_after_a_split_exactly_one_source_wins_and_viewers_never_mix_streams(
    cluster: tuple[ServerProcess, ...], redis: RedisProcess, weights_cache: Path
) -> None:
    # Redis dies; a second source connects to the same session on another node (granted
    # locally: it cannot know); Redis comes back. One claim stands, the other source is closed
    # with 1013, and a compact viewer on a third node sees one stream, then maybe the other:
    # never the two interleaved (it used to get both at 60 fps for 24 s).
    a, b = cluster
    c = node(weights_cache, redis, "node-c")
    session = "split-brain"
    stop = asyncio.Event()
    numbers: list[int] = []
    try:
        async with viewer(c, session, Codec.F32, compact=True) as (v, _), source(a, session) as sa:
            first = asyncio.create_task(_stream(sa, 1_000, stop))
            await asyncio.sleep(1.0)
            redis.kill()
            await wait_for(lambda: _redis_down(b), 5.0)
            async with source(b, session) as sb:
                second = asyncio.create_task(_stream(sb, 500_000, stop))
                await asyncio.sleep(1.0)
                redis.start()
                deadline = time.monotonic() + 6.0
                while time.monotonic() < deadline:
                    with contextlib.suppress(TimeoutError):
                        msg = await recv_message(v, 0.2)
                        if isinstance(msg, FapMessage) and msg.frame.number is not None:
                            numbers.append(msg.frame.number)
                stop.set()
                codes = await asyncio.gather(first, second)
    finally:
        c.stop()
    print(f"\nsplit: source codes {codes}; viewer got {len(numbers)} frames")
    assert sorted(code for code in codes if code is not None) == [1013], codes
    streams = [n >= 500_000 for n in numbers]
    switches = sum(1 for x, y in itertools.pairwise(streams) if x != y)
    assert numbers, "the viewer on node c got no frame after Redis came back"
    assert switches <= 1, f"the viewer saw the two streams interleaved ({switches} switches)"


async def _redis_down(server: ServerProcess) -> bool:
    return (await health(server)).get("redis") == "down"
